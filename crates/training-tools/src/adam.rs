//! The Adam step both learners use: PPO's plain Adam with gradient clipping, and the planner's
//! AdamW.

use candle_core::{Device, Result, Tensor, Var};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Adam (AdamW with [`Adam::step_decayed`]), written as one pass per parameter over plain
/// slices: the moments are ours to save, so a resumed run continues exactly (candle's AdamW
/// keeps them private), and the update is one fused loop instead of a dozen tensor ops per
/// parameter.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    pub step: u64,
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;
/// Elements per parallel task in the update.
const CHUNK: usize = 16_384;

impl Adam {
    /// Clips the gradients to a global norm of `max_norm`, then applies one Adam step.
    /// Returns the norm before clipping.
    pub fn step(
        &mut self,
        vars: &[(String, Var)],
        grads: &candle_core::backprop::GradStore,
        lr: f64,
        max_norm: f64,
    ) -> Result<f64> {
        self.step_decayed(vars, grads, lr, max_norm, 0.0)
    }

    /// `step` with AdamW's decoupled weight decay: θ ← θ (1 − lr · decay) before the update.
    pub fn step_decayed(
        &mut self,
        vars: &[(String, Var)],
        grads: &candle_core::backprop::GradStore,
        lr: f64,
        max_norm: f64,
        weight_decay: f64,
    ) -> Result<f64> {
        let mut thetas = Vec::with_capacity(vars.len());
        let mut flat = Vec::with_capacity(vars.len());
        for (_, var) in vars {
            thetas.push(var.as_tensor().flatten_all()?.to_vec1::<f32>()?);
            flat.push(match grads.get(var.as_tensor()) {
                Some(g) => Some(g.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            });
        }
        let mut params: Vec<&mut [f32]> = thetas.iter_mut().map(|t| t.as_mut_slice()).collect();
        let grads: Vec<Option<&[f32]>> = flat.iter().map(|g| g.as_deref()).collect();
        let norm = self.step_slices(&mut params, &grads, lr, max_norm, weight_decay);
        for ((_, var), theta) in vars.iter().zip(thetas) {
            var.set(&Tensor::from_vec(theta, var.shape(), &Device::Cpu)?)?;
        }
        Ok(norm)
    }

    /// The step itself on plain slices, one per parameter in a fixed order (a parameter with no
    /// gradient is left as it is). Clips the gradients to a global norm of `max_norm` first and
    /// returns the norm before clipping.
    pub fn step_slices(
        &mut self,
        params: &mut [&mut [f32]],
        grads: &[Option<&[f32]>],
        lr: f64,
        max_norm: f64,
        weight_decay: f64,
    ) -> f64 {
        let sq: f64 = grads.iter().flatten().map(|g| g.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>()).sum();
        let norm = sq.sqrt();
        let scale = if norm > max_norm { (max_norm / (norm + 1e-6)) as f32 } else { 1.0 };
        if self.m.len() != params.len() {
            self.m = params.iter().map(|p| vec![0.0; p.len()]).collect();
            self.v = self.m.clone();
        }
        self.step += 1;
        let bias1 = 1.0 - BETA1.powi(self.step as i32);
        let bias2 = 1.0 - BETA2.powi(self.step as i32);
        let step_size = (lr / bias1) as f32;
        let inv_bias2 = (1.0 / bias2) as f32;
        let (b1, b2, eps) = (BETA1 as f32, BETA2 as f32, EPS as f32);
        let shrink = (1.0 - lr * weight_decay) as f32;
        for (k, (theta, g)) in params.iter_mut().zip(grads).enumerate() {
            let Some(g) = g else { continue };
            let (m, v) = (&mut self.m[k], &mut self.v[k]);
            // Element by element, so splitting across cores changes no result.
            theta
                .par_chunks_mut(CHUNK)
                .zip(m.par_chunks_mut(CHUNK))
                .zip(v.par_chunks_mut(CHUNK))
                .zip(g.par_chunks(CHUNK))
                .for_each(|(((theta, m), v), g)| {
                    for i in 0..theta.len() {
                        let gi = g[i] * scale;
                        m[i] = b1 * m[i] + (1.0 - b1) * gi;
                        v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                        theta[i] = theta[i] * shrink - step_size * m[i] / ((v[i] * inv_bias2).sqrt() + eps);
                    }
                });
        }
        norm
    }
}
