//! Planning from camera frames in memory: what the navigation stack and `quadnav planner run` call.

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
}

fn gaussian(shape: (usize, usize, usize), rng: &mut impl Rng) -> candle_core::Result<Tensor> {
    let data: Vec<f32> = (0..shape.0 * shape.1 * shape.2).map(|_| rng.sample(StandardNormal)).collect();
    Tensor::from_vec(data, shape, &Device::Cpu)
}

impl Nomad {
    /// `samples` waypoint sequences from the context frames (oldest first; fewer than the
    /// model's context are padded by repeating the oldest, as at the start of a run) toward
    /// `goal`, or exploring when there is none (goal masked).
    pub fn plan(
        &self,
        context: &[RgbImage],
        goal: Option<&RgbImage>,
        samples: usize,
        rng: &mut impl Rng,
    ) -> Result<Plan, PlannerError> {
        let frames = self.config.context + 1;
        let Some(oldest) = context.first() else {
            return Err(PlannerError::Image("planning needs at least one context frame".into()));
        };
        let skip = context.len().saturating_sub(frames);
        let mut padded: Vec<RgbImage> = vec![oldest.clone(); frames.saturating_sub(context.len())];
        padded.extend(context[skip..].iter().cloned());
        let size = self.config.image_size;
        let obs = images::stack(&padded, size)?.unsqueeze(0)?;
        let goal_image = images::to_tensor(goal.unwrap_or(&padded[frames - 1]), size)?.unsqueeze(0)?;
        let encoding = self.encode(&obs, &goal_image, &[goal.is_none()])?;
        let distance = match goal {
            Some(_) => Some(self.distance(&encoding)?.flatten_all()?.to_vec1::<f32>()?[0]),
            None => None,
        };
        let horizon = self.config.horizon;
        let initial = gaussian((samples, horizon, 2), rng)?;
        let deltas = self.denoise(&encoding, &initial, |_| gaussian((samples, horizon, 2), rng), |_| {})?;
        let points: Vec<Vec<Vec<f32>>> = self.waypoints(&deltas)?.to_vec3()?;
        let waypoints = points.iter().map(|s| s.iter().map(|p| [p[0], p[1]]).collect()).collect();
        Ok(Plan { waypoints, distance })
    }
}
