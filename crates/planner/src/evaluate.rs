//! Offline evaluation on a dataset: how close the best of K sampled waypoint sequences comes
//! to the expert's, and how far the predicted temporal distances are from the true ones.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::data::Dataset;
use crate::plan::gaussian;
use crate::{Nomad, PlannerError};

#[derive(Clone, Debug, Default, Serialize)]
pub struct OfflineMetrics {
    /// Mean over samples with an action label of the best of K sequences' mean waypoint error (m).
    pub waypoint_error_m: f64,
    /// The same for the mean of the K sequences: how spread the samples are.
    pub mean_sample_waypoint_error_m: f64,
    /// The best of K with the goal masked (NoMaD's exploration mode): about `waypoint_error_m`
    /// when the waypoints ignore the goal, which a route-following planner cannot afford.
    pub goal_masked_waypoint_error_m: f64,
    /// Mean |predicted − true| temporal distance (frames) over goals of the same trajectory.
    pub distance_mae: f64,
    /// Mean predicted distance for goals from other trajectories (trained toward the maximum).
    pub negative_distance_mean: f64,
    /// Standard deviation of the predicted distances: near 0 when the head ignores its input
    /// (dead or collapsed features) and its error is the labels' spread.
    pub distance_prediction_std: f64,
    pub samples: usize,
}

/// Evaluates `batches` batches of `batch_size` drawn with `seed`, every goal visible, with
/// `k` sampled sequences per sample.
pub fn offline(
    model: &Nomad,
    data: &Dataset,
    batches: usize,
    batch_size: usize,
    k: usize,
    seed: u64,
) -> Result<OfflineMetrics, PlannerError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut best, mut mean, mut masked_best, mut labelled) = (0.0, 0.0, 0.0, 0usize);
    let (mut abs_error, mut positives, mut negative_sum, mut negatives) = (0.0, 0usize, 0.0, 0usize);
    let mut predictions = Vec::new();
    for _ in 0..batches {
        let batch = data.batch(batch_size, &mut rng)?;
        let visible = vec![false; batch_size];
        let encoding = model.encode(&batch.context, &batch.goal, &visible)?;
        let masked_encoding = model.encode(&batch.context, &batch.goal, &vec![true; batch_size])?;
        let predicted = model.distance(&encoding)?.flatten_all()?.to_vec1::<f32>()?;
        let truth = batch.distance.flatten_all()?.to_vec1::<f32>()?;
        predictions.extend(predicted.iter().map(|&p| f64::from(p)));
        for i in 0..batch_size {
            if batch.negative[i] {
                negative_sum += f64::from(predicted[i]);
                negatives += 1;
            } else {
                abs_error += f64::from((predicted[i] - truth[i]).abs());
                positives += 1;
            }
        }
        let mask = batch.action_mask.to_vec1::<f32>()?;
        let expert = model.waypoints(&batch.actions)?;
        for i in (0..batch_size).filter(|&i| mask[i] > 0.5) {
            // Mean Euclidean error over the horizon of each of K sequences, in metres.
            let mut errors = |encoding: &candle_core::Tensor| -> Result<Vec<f64>, PlannerError> {
                let shape = (k, model.config.horizon, 2);
                let initial = gaussian(shape, &mut rng)?;
                let draws = (1..model.scheduler.steps())
                    .map(|_| gaussian(shape, &mut rng))
                    .collect::<candle_core::Result<Vec<_>>>()?;
                let deltas = model.denoise_in_parallel(&encoding.narrow(0, i, 1)?, &initial, &draws)?;
                let sampled = model.waypoints(&deltas)?;
                let errors = sampled
                    .broadcast_sub(&expert.narrow(0, i, 1)?)?
                    .sqr()?
                    .sum(2)?
                    .sqrt()?
                    .mean(1)?
                    .to_vec1::<f32>()?;
                Ok(errors.iter().map(|&e| f64::from(e) * data.spacing).collect())
            };
            let minimum = |e: &[f64]| e.iter().copied().fold(f64::INFINITY, f64::min);
            let goal_directed = errors(&encoding)?;
            best += minimum(&goal_directed);
            mean += goal_directed.iter().sum::<f64>() / k as f64;
            masked_best += minimum(&errors(&masked_encoding)?);
            labelled += 1;
        }
    }
    let ratio = |sum: f64, n: usize| if n > 0 { sum / n as f64 } else { f64::NAN };
    let mean_prediction = ratio(predictions.iter().sum(), predictions.len());
    let spread = ratio(predictions.iter().map(|p| (p - mean_prediction).powi(2)).sum(), predictions.len()).sqrt();
    Ok(OfflineMetrics {
        waypoint_error_m: ratio(best, labelled),
        mean_sample_waypoint_error_m: ratio(mean, labelled),
        goal_masked_waypoint_error_m: ratio(masked_best, labelled),
        distance_mae: ratio(abs_error, positives),
        negative_distance_mean: ratio(negative_sum, negatives),
        distance_prediction_std: spread,
        samples: batches * batch_size,
    })
}
