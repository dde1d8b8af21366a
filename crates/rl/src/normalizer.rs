//! Empirical observation normalization (rsl_rl's): running mean and variance over everything
//! seen in training, saved with the checkpoint and applied unchanged at inference.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

/// Normalized values are clipped to ± this, so a never-seen input cannot blow up the network.
const CLIP: f64 = 10.0;

impl Normalizer {
    pub fn new(size: usize) -> Self {
        Self { mean: vec![0.0; size], var: vec![1.0; size], count: 0.0 }
    }

    pub fn size(&self) -> usize {
        self.mean.len()
    }

    /// Merges a batch of rows (row-major, `size` columns) into the running statistics
    /// (Chan et al.'s parallel update).
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.size();
        let n = (rows.len() / d) as f64;
        if n == 0.0 {
            return;
        }
        let mut batch_mean = vec![0.0; d];
        for row in rows.chunks(d) {
            for (m, &x) in batch_mean.iter_mut().zip(row) {
                *m += f64::from(x);
            }
        }
        batch_mean.iter_mut().for_each(|m| *m /= n);
        let mut batch_var = vec![0.0; d];
        for row in rows.chunks(d) {
            for ((v, &x), m) in batch_var.iter_mut().zip(row).zip(&batch_mean) {
                *v += (f64::from(x) - m).powi(2);
            }
        }
        batch_var.iter_mut().for_each(|v| *v /= n);
        let total = self.count + n;
        for i in 0..d {
            let delta = batch_mean[i] - self.mean[i];
            let m2 = self.var[i] * self.count + batch_var[i] * n + delta * delta * self.count * n / total;
            self.mean[i] += delta * n / total;
            self.var[i] = m2 / total;
        }
        self.count = total;
    }

    /// Normalizes rows in place.
    pub fn apply(&self, rows: &mut [f32]) {
        let d = self.size();
        let inv_std: Vec<f64> = self.var.iter().map(|v| 1.0 / (v.sqrt() + 1e-2)).collect();
        for row in rows.chunks_mut(d) {
            for i in 0..d {
                row[i] = ((f64::from(row[i]) - self.mean[i]) * inv_std[i]).clamp(-CLIP, CLIP) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_statistics_match_the_whole_batch() {
        let rows: Vec<f32> = (0..200).map(|i| (i as f32 * 0.37).sin() * 3.0 + (i % 2) as f32).collect();
        let mut incremental = Normalizer::new(2);
        for chunk in rows.chunks(20) {
            incremental.update(chunk);
        }
        let mut whole = Normalizer::new(2);
        whole.update(&rows);
        for i in 0..2 {
            assert!((incremental.mean[i] - whole.mean[i]).abs() < 1e-9);
            assert!((incremental.var[i] - whole.var[i]).abs() < 1e-9);
        }
        let mut x = rows.clone();
        whole.apply(&mut x);
        let mut check = Normalizer::new(2);
        check.update(&x);
        assert!(check.mean.iter().all(|m| m.abs() < 1e-3) && check.var.iter().all(|v| (v - 1.0).abs() < 0.02));
    }
}
