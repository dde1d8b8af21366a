//! Reproducing a reference file of inputs and outputs computed by the official implementation
//! (the format of ../shared/reference/nomad/README.md).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, IndexOp, Tensor};
use serde::Serialize;

use crate::{Nomad, PlannerError};

#[derive(Clone, Debug, Serialize)]
pub struct Verification {
    /// The largest of the per-output errors; NaN (null in JSON) when any is.
    pub max_rel_error: f64,
    /// Per output: max |ours − reference| / max |reference|, NaN where either holds a
    /// non-finite value (nothing was compared there).
    pub outputs: BTreeMap<String, f64>,
}

impl Verification {
    /// The output farthest from its reference, one with a NaN error before any other.
    pub fn worst(&self) -> Option<(&str, f64)> {
        let rank = |e: f64| if e.is_nan() { f64::INFINITY } else { e };
        self.outputs.iter().map(|(name, &e)| (name.as_str(), e)).max_by(|a, b| rank(a.1).total_cmp(&rank(b.1)))
    }
}

fn relative_error(ours: &Tensor, reference: &Tensor) -> Result<f64, PlannerError> {
    if ours.dims() != reference.dims() {
        return Err(PlannerError::Reference(format!(
            "shape {:?} against the reference's {:?}",
            ours.dims(),
            reference.dims()
        )));
    }
    // Elementwise, so that a non-finite value on either side makes the error NaN whatever
    // candle's max reduction does with one (f32::max, for one, passes over a NaN).
    let ours = ours.flatten_all()?.to_vec1::<f32>()?;
    let reference = reference.flatten_all()?.to_vec1::<f32>()?;
    let (mut diff, mut scale) = (0f32, 0f32);
    for (a, b) in ours.iter().zip(&reference) {
        if !a.is_finite() || !b.is_finite() {
            return Ok(f64::NAN);
        }
        diff = diff.max((a - b).abs());
        scale = scale.max(b.abs());
    }
    Ok(f64::from(diff / scale.max(1e-12)))
}

/// Runs every output the reference file holds and compares.
pub fn verify(model: &Nomad, reference: &Path) -> Result<Verification, PlannerError> {
    let tensors: HashMap<String, Tensor> = candle_core::safetensors::load(reference, &Device::Cpu)
        .map_err(|e| PlannerError::Reference(format!("{}: {e}", reference.display())))?;
    let get = |name: &str| -> Result<Tensor, PlannerError> {
        let t = tensors
            .get(name)
            .ok_or_else(|| PlannerError::Reference(format!("{} has no tensor {name}", reference.display())))?;
        Ok(t.to_dtype(DType::F32)?)
    };
    let mut outputs = BTreeMap::new();
    let mut check = |name: &str, ours: &Tensor| -> Result<(), PlannerError> {
        let error = relative_error(ours, &get(name)?).map_err(|e| PlannerError::Reference(format!("{name}: {e}")))?;
        outputs.insert(name.to_string(), error);
        Ok(())
    };

    let (obs, goal) = (get("obs_img")?, get("goal_img")?);
    let masks: Vec<bool> = get("goal_mask")?.to_vec1::<f32>()?.iter().map(|&m| m > 0.5).collect();
    let encoding = model.encode(&obs, &goal, &masks)?;
    check("vision_encoding", &encoding)?;
    let unmasked = model.encode(&obs, &goal, &vec![false; masks.len()])?;
    check("vision_encoding_no_mask", &unmasked)?;
    check("distance", &model.distance(&unmasked)?)?;
    check("betas", &Tensor::new(model.scheduler.betas.as_slice(), &Device::Cpu)?)?;
    check("alphas_cumprod", &Tensor::new(model.scheduler.alphas_cumprod.as_slice(), &Device::Cpu)?)?;

    let sample = get("unet_sample")?;
    let batch = sample.dim(0)?;
    for t in [0u32, 4, 9] {
        let steps = Tensor::full(t, batch, &Device::Cpu)?;
        check(&format!("unet_noise_pred_t{t}"), &model.predict_noise(&sample, &steps, &encoding)?)?;
    }

    let draws = get("denoise_variance_noise")?;
    let mut after = Vec::new();
    let cond = encoding.i(0..1)?;
    let deltas = model.denoise(&cond, &get("denoise_init")?, |i| draws.i(i), |x| after.push(x.clone()))?;
    for (i, x) in after.iter().enumerate() {
        check(&format!("denoise_after_step{i}"), x)?;
    }
    check("denoise_final", &deltas)?;
    check("actions", &model.waypoints(&deltas)?)?;
    // f64::max would pass over a NaN error and report the others' maximum.
    let max_rel_error =
        outputs.values().fold(0.0, |m: f64, &e| if m.is_nan() || e.is_nan() { f64::NAN } else { m.max(e) });
    Ok(Verification { max_rel_error, outputs })
}
