//! Offline evaluation on a dataset: how close the best of K sampled waypoint sequences comes
//! to the expert's, beside walking straight ahead, the goal masked and a still context (so a
//! planner that ignores its goal shows), and how far the predicted temporal distances are from
//! the true ones.

use candle_core::Tensor;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::data::Dataset;
use crate::plan::gaussian;
use crate::{Nomad, PlannerError};

#[derive(Clone, Debug, Default, Serialize)]
pub struct OfflineMetrics {
    /// `waypoints.best_of_k_m`, the headline figure.
    pub waypoint_error_m: f64,
    /// Over every sample with an action label.
    pub waypoints: WaypointErrors,
    /// Over those where the expert turns: walking straight ahead misses by over [`TURNING_M`].
    pub turning: WaypointErrors,
    /// Mean |predicted − true| temporal distance (frames) over goals of the same trajectory.
    pub distance_mae: f64,
    /// Mean predicted distance for goals from other trajectories (trained toward the maximum).
    pub negative_distance_mean: f64,
    /// Standard deviation of the predicted distances: near 0 when the head ignores its input
    /// (dead or collapsed features) and its error is the labels' spread.
    pub distance_prediction_std: f64,
    pub samples: usize,
}

/// Mean Euclidean waypoint errors over the horizon (m), averaged over samples.
#[derive(Clone, Debug, Default, Serialize)]
pub struct WaypointErrors {
    /// The best of K sampled sequences.
    pub best_of_k_m: f64,
    /// The mean of the K: how spread the samples are.
    pub mean_of_k_m: f64,
    /// The best of K with the goal masked (NoMaD's exploration mode): about `best_of_k_m` when
    /// the waypoints ignore the goal, which a route-following planner cannot afford.
    pub goal_masked_best_of_k_m: f64,
    /// The best of K with every context frame replaced by the current one (a robot that stood
    /// still, as at an episode's start): how much the waypoints lean on the motion the context
    /// shows.
    pub still_context_best_of_k_m: f64,
    /// Walking straight ahead one frame spacing per waypoint, no network: the bar to clear.
    pub straight_ahead_m: f64,
    pub samples: usize,
}

impl WaypointErrors {
    /// Adds one sample's figures (in the field order, samples aside).
    fn add(&mut self, figures: [f64; 5]) {
        self.best_of_k_m += figures[0];
        self.mean_of_k_m += figures[1];
        self.goal_masked_best_of_k_m += figures[2];
        self.still_context_best_of_k_m += figures[3];
        self.straight_ahead_m += figures[4];
        self.samples += 1;
    }

    /// The sums divided by the sample count (NaN without samples).
    fn averaged(mut self) -> Self {
        let n = self.samples as f64;
        for field in [
            &mut self.best_of_k_m,
            &mut self.mean_of_k_m,
            &mut self.goal_masked_best_of_k_m,
            &mut self.still_context_best_of_k_m,
            &mut self.straight_ahead_m,
        ] {
            *field = if self.samples > 0 { *field / n } else { f64::NAN };
        }
        self
    }
}

/// A sample turns when walking straight ahead misses the expert's waypoints by more than this
/// on average (m).
pub const TURNING_M: f64 = 0.1;

/// A bar over `len` steps of one measurement, drawn on a terminal only (indicatif hides it
/// elsewhere), so that pipes and tests see nothing.
fn progress_bar(len: usize, what: &str, unit: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    let template = format!("{{msg}} {{bar:30}} {{pos}}/{{len}} {unit} | {{elapsed}} elapsed, {{eta}} left");
    bar.set_style(indicatif::ProgressStyle::with_template(&template).expect("a valid template"));
    bar.set_message(what.to_string());
    bar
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
    let (mut all, mut turning) = (WaypointErrors::default(), WaypointErrors::default());
    let (mut abs_error, mut positives, mut negative_sum, mut negatives) = (0.0, 0usize, 0.0, 0usize);
    let mut predictions = Vec::new();
    // Walking straight ahead: waypoint k at (k, 0) frames.
    let horizon = model.config.horizon;
    let ahead: Vec<f32> = (1..=horizon).flat_map(|k| [k as f32, 0.0]).collect();
    let ahead = Tensor::from_vec(ahead, (1, horizon, 2), &candle_core::Device::Cpu)?;
    let bar = progress_bar(batches, "offline waypoints and distances", "batches");
    for _ in 0..batches {
        let batch = data.batch(batch_size, &mut rng)?;
        let visible = vec![false; batch_size];
        let encoding = model.encode(&batch.context, &batch.goal, &visible)?;
        let masked_encoding = model.encode(&batch.context, &batch.goal, &vec![true; batch_size])?;
        let frames = model.config.context + 1;
        let current = batch.context.narrow(1, 3 * (frames - 1), 3)?;
        let still = Tensor::cat(&vec![&current; frames], 1)?;
        let still_encoding = model.encode(&still, &batch.goal, &visible)?;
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
            let mut errors = |encoding: &Tensor| -> Result<Vec<f64>, PlannerError> {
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
            let off = ahead.sub(&expert.narrow(0, i, 1)?)?.sqr()?.sum(2)?.sqrt()?.mean_all()?;
            let straight = f64::from(off.to_scalar::<f32>()?) * data.spacing;
            let figures = [
                minimum(&goal_directed),
                goal_directed.iter().sum::<f64>() / k as f64,
                minimum(&errors(&masked_encoding)?),
                minimum(&errors(&still_encoding)?),
                straight,
            ];
            all.add(figures);
            if straight > TURNING_M {
                turning.add(figures);
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let ratio = |sum: f64, n: usize| if n > 0 { sum / n as f64 } else { f64::NAN };
    let mean_prediction = ratio(predictions.iter().sum(), predictions.len());
    let spread = ratio(predictions.iter().map(|p| (p - mean_prediction).powi(2)).sum(), predictions.len()).sqrt();
    let all = all.averaged();
    Ok(OfflineMetrics {
        waypoint_error_m: all.best_of_k_m,
        waypoints: all,
        turning: turning.averaged(),
        distance_mae: ratio(abs_error, positives),
        negative_distance_mean: ratio(negative_sum, negatives),
        distance_prediction_std: spread,
        samples: batches * batch_size,
    })
}

/// Localization along held-out walks, as the topological navigator localizes on a graph: a
/// node every `node_every` frames, the nodes within `radius` of the frame's own node searched,
/// and the one with the smallest predicted distance picked.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LocalizationMetrics {
    /// Mean |picked − true| (nodes); the true node is the last one at or behind the frame.
    pub mean_error_nodes: f64,
    /// Picked the true node or the next one: what the navigator plans toward from there.
    pub at_or_next_rate: f64,
    /// Picked a node behind the true one.
    pub behind_rate: f64,
    pub frames: usize,
}

/// Which graph [`localization`] localizes a held-out frame on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LocalizationGraph {
    /// The frame's own walk: the robot follows the recorded route exactly.
    OwnWalk,
    /// Another walk in the same building where it passes the frame (`Dataset::crossings`), as
    /// in deployment, where the graph was recorded on another walk than the robot's.
    OtherWalk,
}

/// [`LocalizationMetrics`] over `frames` frames drawn with `seed` (for `OtherWalk`, among the
/// frames another walk passes; none when there are none).
pub fn localization(
    model: &Nomad,
    data: &Dataset,
    graph: LocalizationGraph,
    node_every: usize,
    radius: usize,
    frames: usize,
    seed: u64,
) -> Result<LocalizationMetrics, PlannerError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let crossed: Vec<((usize, usize), (usize, usize))> = match graph {
        LocalizationGraph::OwnWalk => Vec::new(),
        LocalizationGraph::OtherWalk => data
            .index()
            .iter()
            .flat_map(|&(t, f)| data.crossings(t, f..=f).into_iter().map(move |(other, _)| ((t, f), other)))
            .collect(),
    };
    let mut draws = Vec::with_capacity(frames);
    for _ in 0..frames {
        draws.push(match graph {
            LocalizationGraph::OwnWalk => {
                let own = data.index()[rng.random_range(0..data.index().len())];
                (own, own)
            }
            LocalizationGraph::OtherWalk if crossed.is_empty() => break,
            LocalizationGraph::OtherWalk => crossed[rng.random_range(0..crossed.len())],
        });
    }
    let every = node_every.max(1);
    let (mut error, mut at_or_next, mut behind) = (0usize, 0usize, 0usize);
    let what = match graph {
        LocalizationGraph::OwnWalk => "localization on the frame's own walk",
        LocalizationGraph::OtherWalk => "localization on another walk",
    };
    let bar = progress_bar(draws.len(), what, "frames");
    for &((trajectory, frame), (walk, place)) in &draws {
        let last = data.frames_in(walk) - 1;
        // Nodes at frames 0, every, 2·every, … and always the last frame.
        let nodes = last.div_ceil(every) + 1;
        let node_frame = |n: usize| (n * every).min(last);
        let truth = place / every;
        let window: Vec<usize> = (truth.saturating_sub(radius)..=(truth + radius).min(nodes - 1)).collect();
        let context = crate::data::context_frames(frame, model.config.context)
            .map(|f| Ok(data.frame(trajectory, f)?.unsqueeze(0)?))
            .collect::<Result<Vec<_>, PlannerError>>()?;
        let goals =
            window.iter().map(|&n| data.frame(walk, node_frame(n))).collect::<Result<Vec<_>, PlannerError>>()?;
        let current = context.last().expect("a context").repeat((window.len(), 1, 1, 1))?;
        let (obs_tokens, goal_tokens) = model.tokens(&context, &current, &Tensor::stack(&goals, 0)?)?;
        let obs_tokens = Tensor::stack(&obs_tokens, 1)?.repeat((window.len(), 1, 1))?;
        let encoding = model.encode_tokens(&obs_tokens, &goal_tokens, &vec![false; window.len()])?;
        let distances = model.distance(&encoding)?.flatten_all()?.to_vec1::<f32>()?;
        let best = (0..distances.len()).min_by(|&a, &b| distances[a].total_cmp(&distances[b])).unwrap_or(0);
        let picked = window[best];
        error += picked.abs_diff(truth);
        at_or_next += usize::from(picked == truth || picked == truth + 1);
        behind += usize::from(picked < truth);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let n = draws.len().max(1) as f64;
    Ok(LocalizationMetrics {
        mean_error_nodes: error as f64 / n,
        at_or_next_rate: at_or_next as f64 / n,
        behind_rate: behind as f64 / n,
        frames: draws.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::SampleConfig;
    use crate::nomad::NomadConfig;

    #[test]
    fn waypoint_errors_average_each_figure_over_its_samples() {
        let mut e = WaypointErrors::default();
        e.add([1.0, 2.0, 3.0, 4.0, 5.0]);
        e.add([3.0, 6.0, 1.0, 0.0, 0.5]);
        let a = e.averaged();
        assert_eq!(a.samples, 2);
        let figures = [a.best_of_k_m, a.mean_of_k_m, a.goal_masked_best_of_k_m, a.still_context_best_of_k_m];
        assert_eq!(figures, [2.0, 4.0, 2.0, 2.0]);
        assert_eq!(a.straight_ahead_m, 2.75);
        assert!(WaypointErrors::default().averaged().best_of_k_m.is_nan(), "no samples: no figure");
    }

    #[test]
    fn walking_straight_ahead_matches_straight_trajectories() {
        let dir = std::env::temp_dir().join(format!("quadnav-offline-{}", std::process::id()));
        crate::data::tests::dataset(&dir);
        let config = NomadConfig {
            encoding: 32,
            feedforward: 64,
            layers: 1,
            image_size: 16,
            efficientnet: crate::efficientnet::EfficientNetConfig { width: 0.25, depth: 0.25, drop_connect: 0.0 },
            unet_down_dims: vec![16, 32],
            ..NomadConfig::default()
        };
        let vars = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&vars, candle_core::DType::F32, &candle_core::Device::Cpu);
        let model = Nomad::new(config.clone(), vb).unwrap();
        let data = Dataset::open(&[&dir], &["train"], &config, SampleConfig::default()).unwrap();
        let metrics = offline(&model, &data, 1, 16, 2, 3).unwrap();
        let w = &metrics.waypoints;
        assert!(w.samples > 0 && w.samples <= 16);
        // Positions repeat past a trajectory's end, so near it the expert stops short.
        assert!(w.straight_ahead_m < 0.1, "{w:?}");
        // An untrained planner's samples are noise, far from the expert's metre.
        assert!(w.best_of_k_m > w.straight_ahead_m && w.mean_of_k_m >= w.best_of_k_m, "{w:?}");
        assert_eq!(metrics.waypoint_error_m, w.best_of_k_m);
        assert!(metrics.turning.samples < w.samples);
        let local = localization(&model, &data, LocalizationGraph::OwnWalk, 4, 2, 12, 5).unwrap();
        assert_eq!(local.frames, 12);
        assert!(local.mean_error_nodes <= 2.0 && local.at_or_next_rate + local.behind_rate <= 1.0, "{local:?}");
        // With no node but the frame's own to search, localization cannot miss.
        let only_own = localization(&model, &data, LocalizationGraph::OwnWalk, 4, 0, 12, 5).unwrap();
        assert_eq!((only_own.mean_error_nodes, only_own.at_or_next_rate, only_own.behind_rate), (0.0, 1.0, 0.0));
        // The fixture's two walks face different ways and have no building: nothing crosses.
        let crossed = localization(&model, &data, LocalizationGraph::OtherWalk, 4, 2, 12, 5).unwrap();
        assert_eq!(crossed.frames, 0);
        std::fs::remove_dir_all(&dir).ok();
    }
}
