//! Planning from camera frames in memory: what the navigation stack and `quadnav planner run` call.

use std::collections::VecDeque;

use candle_core::{Device, Tensor};
use image::RgbImage;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

use crate::{Nomad, PlannerError, images};

#[derive(Clone, Debug, Serialize)]
pub struct Plan {
    /// Sampled waypoint sequences, each `horizon` (x forward, y left) points in units of the
    /// robot's per-frame travel; multiply by speed / frame rate for metres.
    pub waypoints: Vec<Vec<[f32; 2]>>,
    /// Predicted temporal distance to the goal (frames); `None` when exploring.
    pub distance: Option<f32>,
    /// Where the goal lies (x forward, y left, frames of travel) by the weights' goal-position
    /// probe; `None` when exploring or where the weights have no probe.
    pub goal_position: Option<[f32; 2]>,
}

pub(crate) fn gaussian(shape: (usize, usize, usize), rng: &mut impl Rng) -> candle_core::Result<Tensor> {
    let data: Vec<f32> = (0..shape.0 * shape.1 * shape.2).map(|_| rng.sample(StandardNormal)).collect();
    Tensor::from_vec(data, shape, &Device::Cpu)
}

/// Planning over a stream of camera frames, as the navigation loop plans: each frame goes
/// through the observation encoder once, at the first plan after it arrived, instead of once
/// per plan for each of the four context frames.
pub struct StreamingPlanner<'a> {
    model: &'a Nomad,
    /// Oldest first: the normalized frame (1 × 3 × H × W) and its token once computed.
    frames: VecDeque<(Tensor, Option<Tensor>)>,
}

impl<'a> StreamingPlanner<'a> {
    pub fn new(model: &'a Nomad) -> Self {
        Self { model, frames: VecDeque::new() }
    }

    /// Adds the newest camera frame (any size; resized to the model's input).
    pub fn push(&mut self, frame: &RgbImage) -> Result<(), PlannerError> {
        let tensor = images::to_tensor(frame, self.model.config.image_size)?.unsqueeze(0)?;
        self.frames.push_back((tensor, None));
        while self.frames.len() > self.model.config.context + 1 {
            self.frames.pop_front();
        }
        Ok(())
    }

    /// Forgets the frames (a new episode).
    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// `samples` waypoint sequences toward `goal`, or exploring when there is none (goal
    /// masked). Fewer frames than the model's context are padded by repeating the oldest.
    pub fn plan(&mut self, goal: Option<&RgbImage>, samples: usize, rng: &mut impl Rng) -> Result<Plan, PlannerError> {
        match goal {
            Some(goal) => Ok(self.plan_among(std::slice::from_ref(goal), |_| 0, samples, rng)?.1),
            None => {
                let (context, goal_token) = self.context_and_goal_tokens(&[])?;
                let encoding = self.model.encode_tokens(&context, &goal_token, &[true])?;
                Ok(Plan { waypoints: self.diffuse(&encoding, samples, rng)?, distance: None, goal_position: None })
            }
        }
    }

    /// The predicted distance to each of `goals`, and a plan toward the one `pick` chooses
    /// from those distances (NoMaD's topological navigation: localize, then head for the next
    /// node). Returns the distances and the plan.
    pub fn plan_among(
        &mut self,
        goals: &[RgbImage],
        pick: impl FnOnce(&[f32]) -> usize,
        samples: usize,
        rng: &mut impl Rng,
    ) -> Result<(Vec<f32>, Plan), PlannerError> {
        if goals.is_empty() {
            return Err(PlannerError::Image("planning toward goals needs at least one goal image".into()));
        }
        let (context, goal_tokens) = self.context_and_goal_tokens(goals)?;
        let n = goals.len();
        let encoding = self.model.encode_tokens(&context.repeat((n, 1, 1))?, &goal_tokens, &vec![false; n])?;
        let distances = self.model.distance(&encoding)?.flatten_all()?.to_vec1::<f32>()?;
        let chosen = pick(&distances).min(n - 1);
        let encoding = encoding.narrow(0, chosen, 1)?;
        let waypoints = self.diffuse(&encoding, samples, rng)?;
        let distance = Some(distances[chosen]);
        let goal_position = match &self.model.goal_position_probe {
            Some(probe) => {
                let p = probe.forward(&encoding)?.flatten_all()?.to_vec1::<f32>()?;
                Some([p[0], p[1]])
            }
            None => None,
        };
        Ok((distances, Plan { waypoints, distance, goal_position }))
    }

    /// The context tokens (1 × frames × encoding), encoding the frames not yet encoded, and the
    /// goal tokens (one row per goal) of the current frame with each goal, or with itself
    /// where there are none (exploring).
    fn context_and_goal_tokens(&mut self, goals: &[RgbImage]) -> Result<(Tensor, Tensor), PlannerError> {
        let model = self.model;
        let Some((current, _)) = self.frames.back() else {
            return Err(PlannerError::Image("planning needs at least one context frame".into()));
        };
        let current = current.clone();
        let goal_images = if goals.is_empty() {
            current.clone()
        } else {
            let tensors =
                goals.iter().map(|g| images::to_tensor(g, model.config.image_size)).collect::<Result<Vec<_>, _>>()?;
            Tensor::stack(&tensors, 0)?
        };
        let currents = current.repeat((goal_images.dim(0)?, 1, 1, 1))?;
        let missing: Vec<usize> = (0..self.frames.len()).filter(|&i| self.frames[i].1.is_none()).collect();
        let images: Vec<Tensor> = missing.iter().map(|&i| self.frames[i].0.clone()).collect();
        let (tokens, goal_tokens) = model.tokens(&images, &currents, &goal_images)?;
        for (i, token) in missing.into_iter().zip(tokens) {
            self.frames[i].1 = Some(token);
        }
        let known: Vec<Tensor> = self.frames.iter().filter_map(|(_, t)| t.clone()).collect();
        let mut context = vec![known[0].clone(); model.config.context + 1 - known.len()];
        context.extend(known);
        Ok((Tensor::stack(&context, 1)?, goal_tokens))
    }

    /// `samples` waypoint sequences from one context encoding (1 × encoding).
    fn diffuse(
        &self,
        encoding: &Tensor,
        samples: usize,
        rng: &mut impl Rng,
    ) -> Result<Vec<Vec<[f32; 2]>>, PlannerError> {
        let model = self.model;
        let horizon = model.config.horizon;
        let initial = gaussian((samples, horizon, 2), rng)?;
        let draws = (1..model.scheduler.steps())
            .map(|_| gaussian((samples, horizon, 2), rng))
            .collect::<Result<Vec<_>, _>>()?;
        let deltas = model.denoise_in_parallel(encoding, &initial, &draws)?;
        let points: Vec<Vec<Vec<f32>>> = model.waypoints(&deltas)?.to_vec3()?;
        Ok(points.iter().map(|s| s.iter().map(|p| [p[0], p[1]]).collect()).collect())
    }
}

impl Nomad {
    /// One plan from the context frames (oldest first) toward `goal`, or exploring without
    /// one; see `StreamingPlanner::plan`.
    pub fn plan(
        &self,
        context: &[RgbImage],
        goal: Option<&RgbImage>,
        samples: usize,
        rng: &mut impl Rng,
    ) -> Result<Plan, PlannerError> {
        let mut planner = StreamingPlanner::new(self);
        for frame in context {
            planner.push(frame)?;
        }
        planner.plan(goal, samples, rng)
    }

    /// `denoise` with the samples split over the cores (see `spread`); `draws` holds the noise
    /// of each step with t > 0.
    pub fn denoise_in_parallel(
        &self,
        cond: &Tensor,
        initial: &Tensor,
        draws: &[Tensor],
    ) -> candle_core::Result<Tensor> {
        let samples = initial.dim(0)?;
        let share = samples.div_ceil(cores().min(samples).max(1));
        let jobs: Vec<_> = (0..samples.div_ceil(share))
            .map(|i| {
                let (start, len) = (i * share, share.min(samples - i * share));
                move || {
                    self.denoise(
                        cond,
                        &initial.narrow(0, start, len)?,
                        |step| draws[step].narrow(0, start, len),
                        |_| {},
                    )
                }
            })
            .collect();
        Tensor::cat(&spread(jobs)?, 0)
    }
}

pub(crate) fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Runs `jobs` over the cores, each core's share (jobs i, i + cores, …) in order on its own
/// thread with its own one-thread pool, and returns the results in job order. NoMaD's tensors
/// at 96 × 96 are small: splitting each operation over two threads costs more in wake-ups and
/// barriers than it saves (a denoising step of 8 samples: 5.0 ms on one thread, 6.8 on two),
/// while independent jobs never wait for each other (a plan: 155 → 96 ms from the denoising
/// alone).
pub(crate) fn spread<T: Send, F: FnOnce() -> candle_core::Result<T> + Send>(
    jobs: Vec<F>,
) -> candle_core::Result<Vec<T>> {
    let threads = cores().min(jobs.len()).max(1);
    let mut shares: Vec<Vec<(usize, F)>> = (0..threads).map(|_| Vec::new()).collect();
    for (i, job) in jobs.into_iter().enumerate() {
        shares[i % threads].push((i, job));
    }
    let mut results: Vec<(usize, T)> = std::thread::scope(|scope| {
        let handles: Vec<_> = shares
            .into_iter()
            .map(|share| {
                scope.spawn(move || {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(1)
                        .build()
                        .map_err(|e| candle_core::Error::Msg(format!("thread pool: {e}")))?;
                    pool.install(|| {
                        share.into_iter().map(|(i, job)| Ok((i, job()?))).collect::<candle_core::Result<Vec<_>>>()
                    })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a planner thread panicked"))
            .collect::<candle_core::Result<Vec<_>>>()
            .map(|v| v.into_iter().flatten().collect())
    })?;
    results.sort_by_key(|(i, _)| *i);
    Ok(results.into_iter().map(|(_, t)| t).collect())
}
