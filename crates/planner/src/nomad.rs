//! NoMaD (Sridhar et al. 2023): the goal-masked vision encoder, the temporal-distance head and
//! the diffusion policy over waypoints, with the official state dict's names and shapes.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{Linear, Module, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::PlannerError;
use crate::efficientnet::{EfficientNet, EfficientNetConfig};
use crate::scheduler::Ddpm;
use crate::transformer::EncoderLayer;
use crate::unet::{ConditionalUnet1d, UnetConfig};

/// The safetensors metadata key under which our weight files keep their configuration.
pub const CONFIG_KEY: &str = "nomad_config";

/// The architecture's sizes: `default()` is the authors' `nomad.yaml`, `cpu()` the narrower
/// network of the same architecture that we train on a 2-core CPU.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NomadConfig {
    /// Past frames before the current one.
    pub context: usize,
    pub encoding: usize,
    pub heads: usize,
    pub layers: usize,
    pub feedforward: usize,
    /// Waypoints per plan.
    pub horizon: usize,
    pub diffusion_steps: usize,
    /// The range that normalized waypoint deltas in [−1, 1] map back to (x, y), in units of
    /// the robot's per-frame travel.
    pub delta_min: [f32; 2],
    pub delta_max: [f32; 2],
    pub image_size: usize,
    pub efficientnet: EfficientNetConfig,
    pub unet_down_dims: Vec<usize>,
    /// The transformer's training-only dropout (PyTorch's default, which NoMaD keeps).
    pub dropout: f64,
}

impl Default for NomadConfig {
    fn default() -> Self {
        Self {
            context: 3,
            encoding: 256,
            heads: 4,
            layers: 4,
            feedforward: 1024,
            horizon: 8,
            diffusion_steps: 10,
            delta_min: [-2.5, -4.0],
            delta_max: [5.0, 4.0],
            image_size: 96,
            efficientnet: EfficientNetConfig::b0(),
            unet_down_dims: vec![64, 128, 256],
            dropout: 0.1,
        }
    }
}

impl NomadConfig {
    /// Half of B0's width and depth, 64 × 64 images, a 128-d encoding and half the U-Net's
    /// channels: the full model's training runs at a tenth of the speed (docs/planner.md).
    pub fn cpu() -> Self {
        Self {
            encoding: 128,
            feedforward: 512,
            efficientnet: EfficientNetConfig { width: 0.5, depth: 0.5, drop_connect: 0.2 },
            unet_down_dims: vec![32, 64, 128],
            image_size: 64,
            ..Self::default()
        }
    }
}

/// The distance head's output layer; from scratch its bias starts at the middle of NoMaD's
/// 0–20 frame labels: with the distance loss weighted 1e-4, an output starting at 0 takes
/// thousands of steps just to reach the labels' mean.
pub(crate) fn distance_output(inputs: usize, vb: VarBuilder) -> Result<Linear> {
    let bound = 1.0 / (inputs as f64).sqrt();
    let weight = vb.get_with_hints((1, inputs), "weight", candle_nn::Init::Uniform { lo: -bound, up: bound })?;
    let bias = vb.get_with_hints(1, "bias", candle_nn::Init::Const(10.0))?;
    Ok(Linear::new(weight, Some(bias)))
}

/// NoMaD keeps its positional encoding as a buffer in the state dict: a weight file's own copy
/// is used where it has one (the reference file's, rounded to float16 like its outputs, agrees
/// to 1.6e-6 instead of 9e-5), the sinusoids computed here otherwise (training from scratch).
fn positional_encoding(vision: &VarBuilder, tokens: usize, width: usize) -> Result<Tensor> {
    const NAME: &str = "positional_encoding.pos_enc";
    if vision.contains_tensor(NAME) {
        vision.get((1, tokens, width), NAME)
    } else {
        sinusoidal_positions(tokens, width)
    }
}

/// PyTorch-style sinusoidal positions (1 × tokens × width) as NoMaD's `PositionalEncoding`
/// computes its buffer: sine on even features, cosine on odd ones.
fn sinusoidal_positions(tokens: usize, width: usize) -> Result<Tensor> {
    let mut data = vec![0f32; tokens * width];
    for t in 0..tokens {
        for i in (0..width).step_by(2) {
            let angle = t as f64 * (-(10000f64).ln() * i as f64 / width as f64).exp();
            data[t * width + i] = angle.sin() as f32;
            if i + 1 < width {
                data[t * width + i + 1] = angle.cos() as f32;
            }
        }
    }
    Tensor::from_vec(data, (1, tokens, width), &Device::Cpu)
}

/// The training-only probes' hidden width: features → 128 → outputs learned where NoMaD's narrow
/// head behind the compression did not (docs/results/planner.md).
pub(crate) const PROBE_WIDTH: usize = 128;

/// Where the goal was taken, in the robot's frame in frames of travel, read off a context
/// encoding: the probe of the goal-pose auxiliary loss (`encoding_pose_probe.*`). Our weight
/// files keep it and the authors' lack it; a plan reports its estimate (`Plan::goal_position`).
pub struct GoalPositionProbe {
    hidden: Linear,
    output: Linear,
}

impl GoalPositionProbe {
    pub const PREFIX: &str = "encoding_pose_probe";

    pub fn new(encoding: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            hidden: crate::init::linear(encoding, PROBE_WIDTH, vb.pp("0"))?,
            output: crate::init::linear(PROBE_WIDTH, 2, vb.pp("1"))?,
        })
    }

    /// B × 2 positions from B × encoding encodings.
    pub fn forward(&self, encoding: &Tensor) -> Result<Tensor> {
        self.output.forward(&self.hidden.forward(encoding)?.relu()?)
    }
}

pub struct Nomad {
    pub config: NomadConfig,
    obs_encoder: EfficientNet,
    goal_encoder: EfficientNet,
    compress_obs: Linear,
    compress_goal: Linear,
    positional: Tensor,
    layers: Vec<EncoderLayer>,
    distance_head: [Linear; 3],
    noise_net: ConditionalUnet1d,
    pub scheduler: Ddpm,
    /// Present where the weight file has one.
    pub goal_position_probe: Option<GoalPositionProbe>,
}

/// Every tensor of a weight file, widened to f32: a safetensors file, or a PyTorch `torch.save`
/// of the state dict (`.pth`, `.pt`, `.bin`). A file holding a NaN or infinite value is refused.
pub fn read_weights(path: &Path) -> std::result::Result<HashMap<String, Tensor>, PlannerError> {
    let bad = |e| weights_error(path, e);
    if !path.exists() {
        return Err(PlannerError::Weights(format!("{}: no such file", path.display())));
    }
    let pytorch = matches!(path.extension().and_then(|e| e.to_str()), Some("pth" | "pt" | "bin"));
    let tensors: Vec<(String, Tensor)> = if pytorch {
        candle_core::pickle::read_all(path).map_err(bad)?
    } else {
        candle_core::safetensors::load(path, &Device::Cpu).map_err(bad)?.into_iter().collect()
    };
    // A non-finite weight is refused here: it need not show in every output (a ReLU turns a NaN
    // into 0), so a plan can look sound while parts of the network are broken.
    tensors
        .into_iter()
        .map(|(name, t)| {
            let t = t.to_dtype(DType::F32).map_err(bad)?;
            if t.flatten_all().and_then(|v| v.to_vec1::<f32>()).map_err(bad)?.iter().any(|x| !x.is_finite()) {
                return Err(PlannerError::Weights(format!("{}: {name} holds a non-finite value", path.display())));
            }
            Ok((name, t))
        })
        .collect()
}

/// A safetensors file's metadata (empty for PyTorch files and files without any).
pub fn weights_metadata(path: &Path) -> std::result::Result<HashMap<String, String>, PlannerError> {
    if path.extension().and_then(|e| e.to_str()) != Some("safetensors") || !path.exists() {
        return Ok(HashMap::new());
    }
    let bytes = std::fs::read(path).map_err(|e| file_error(path, e))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| file_error(path, e))?;
    Ok(header.metadata().clone().unwrap_or_default())
}

/// Writes `tensors` as f32 or (`half`) f16 with `metadata`, which keeps a narrower
/// configuration loadable and the training provenance with the weights.
pub fn write_weights(
    path: &Path,
    tensors: &HashMap<String, Tensor>,
    half: bool,
    metadata: HashMap<String, String>,
) -> std::result::Result<(), PlannerError> {
    let bad = |e| weights_error(path, e);
    let mut encoded = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let flat = t.flatten_all().map_err(bad)?;
        let (dtype, bytes): (safetensors::Dtype, Vec<u8>) = if half {
            let values = flat.to_dtype(DType::F16).and_then(|t| t.to_vec1::<half::f16>()).map_err(bad)?;
            (safetensors::Dtype::F16, values.iter().flat_map(|v| v.to_le_bytes()).collect())
        } else {
            let values = flat.to_dtype(DType::F32).and_then(|t| t.to_vec1::<f32>()).map_err(bad)?;
            (safetensors::Dtype::F32, values.iter().flat_map(|v| v.to_le_bytes()).collect())
        };
        encoded.push((name.clone(), dtype, t.dims().to_vec(), bytes));
    }
    let views = encoded
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            safetensors::tensor::TensorView::new(*dtype, shape.clone(), bytes).map(|v| (name.clone(), v))
        })
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| file_error(path, e))?;
    safetensors::serialize_to_file(views, Some(metadata), path).map_err(|e| file_error(path, e))
}

/// The configuration in a safetensors file's metadata; the authors' for PyTorch files and
/// files without one.
pub fn weights_config(path: &Path) -> std::result::Result<NomadConfig, PlannerError> {
    match weights_metadata(path)?.get(CONFIG_KEY) {
        Some(json) => serde_json::from_str(json)
            .map_err(|e| PlannerError::Weights(format!("{}: its {CONFIG_KEY} metadata: {e}", path.display()))),
        None => Ok(NomadConfig::default()),
    }
}

/// An error reading or writing the weight file at `path`, named with it.
fn file_error(path: &Path, error: impl std::fmt::Display) -> PlannerError {
    PlannerError::Weights(format!("{}: {error}", path.display()))
}

/// A weight file's error for people: the message (which names the tensor), without the
/// backtrace candle attaches when RUST_BACKTRACE is set.
fn weights_error(path: &Path, error: candle_core::Error) -> PlannerError {
    let error = match error {
        candle_core::Error::WithBacktrace { inner, .. } => *inner,
        e => e,
    };
    PlannerError::Weights(format!("{}: {error}", path.display()))
}

impl Nomad {
    /// Loads a weight file (see `read_weights`) in the configuration its metadata names (the
    /// authors' without one); a missing or misshapen tensor is refused with its name. Tensors
    /// the forward pass never uses (the EfficientNet classifiers, the template `sa_layer`, the
    /// fixed positional encoding) are ignored.
    pub fn load(path: &Path) -> std::result::Result<Self, PlannerError> {
        let config = weights_config(path)?;
        let tensors = read_weights(path)?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        Self::new(config, vb).map_err(|e| weights_error(path, e))
    }

    pub fn new(config: NomadConfig, vb: VarBuilder) -> Result<Self> {
        let vision = vb.pp("vision_encoder");
        let e = config.encoding;
        let layers = (0..config.layers)
            .map(|i| {
                EncoderLayer::new(e, config.heads, config.feedforward, vision.pp(format!("sa_encoder.layers.{i}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let dist = vb.pp("dist_pred_net.network");
        let unet = UnetConfig { global_cond_dim: e, down_dims: config.unet_down_dims.clone(), ..UnetConfig::default() };
        let features = config.efficientnet.features();
        Ok(Self {
            obs_encoder: EfficientNet::new(3, &config.efficientnet, vision.pp("obs_encoder"))?,
            goal_encoder: EfficientNet::new(6, &config.efficientnet, vision.pp("goal_encoder"))?,
            compress_obs: crate::init::linear(features, e, vision.pp("compress_obs_enc"))?,
            compress_goal: crate::init::linear(features, e, vision.pp("compress_goal_enc"))?,
            positional: positional_encoding(&vision, config.context + 2, e)?,
            layers,
            distance_head: [
                crate::init::linear(e, e / 4, dist.pp("0"))?,
                crate::init::linear(e / 4, e / 16, dist.pp("2"))?,
                distance_output(e / 16, dist.pp("4"))?,
            ],
            noise_net: ConditionalUnet1d::new(&unet, vb.pp("noise_pred_net"))?,
            scheduler: Ddpm::squared_cosine(config.diffusion_steps),
            goal_position_probe: if vb.contains_tensor(&format!("{}.0.weight", GoalPositionProbe::PREFIX)) {
                Some(GoalPositionProbe::new(e, vb.pp(GoalPositionProbe::PREFIX))?)
            } else {
                None
            },
            config,
        })
    }

    /// The context encoding (B × encoding) of `context` (B × 3(context+1) × H × W, oldest frame
    /// first, ImageNet-normalized) and `goal` (B × 3 × H × W). Where `goal_masked[b]`, the goal
    /// token is hidden from attention and left out of the mean (exploration).
    pub fn encode(&self, context: &Tensor, goal: &Tensor, goal_masked: &[bool]) -> Result<Tensor> {
        self.encode_t(context, goal, goal_masked, false)
    }

    /// Floating-point operations of the encoders in one [`Nomad::encode`] of one sample: the
    /// observation encoder on each context frame and the goal encoder on the current frame
    /// stacked with the goal ([`EfficientNet::flops`]).
    pub fn encoder_flops(&self) -> f64 {
        let size = self.config.image_size;
        (self.config.context + 1) as f64 * self.obs_encoder.flops(size, size) + self.goal_encoder.flops(size, size)
    }

    /// `encode` with the training-only dropouts where `train`.
    pub fn encode_t(&self, context: &Tensor, goal: &Tensor, goal_masked: &[bool], train: bool) -> Result<Tensor> {
        let (b, channels, _, _) = context.dims4()?;
        let frames = self.config.context + 1;
        if channels != 3 * frames || goal_masked.len() != b {
            candle_core::bail!("encode: expected B×{}×H×W context and {b} masks, got {channels} channels", 3 * frames);
        }
        let current = context.narrow(1, 3 * self.config.context, 3)?;
        // One job per frame and one for the goal, spread over the cores.
        let frame_images = (0..frames).map(|f| context.narrow(1, 3 * f, 3)).collect::<Result<Vec<_>>>()?;
        let (obs_tokens, goal_token) = self.tokens_t(&frame_images, &current, goal, train)?;
        self.encode_tokens_t(&Tensor::stack(&obs_tokens, 1)?, &goal_token, goal_masked, train)
    }

    /// Observation tokens (B × encoding each) of `frames` (B × 3 × H × W each) and the goal token
    /// of `current` stacked with `goal`, computed in parallel (one job per image batch).
    pub fn tokens(&self, frames: &[Tensor], current: &Tensor, goal: &Tensor) -> Result<(Vec<Tensor>, Tensor)> {
        self.tokens_t(frames, current, goal, false)
    }

    fn tokens_t(
        &self,
        frames: &[Tensor],
        current: &Tensor,
        goal: &Tensor,
        train: bool,
    ) -> Result<(Vec<Tensor>, Tensor)> {
        type Job<'a> = Box<dyn FnOnce() -> Result<Tensor> + Send + 'a>;
        let obs_goal = Tensor::cat(&[current, goal], 1)?;
        let mut jobs: Vec<Job> = frames
            .iter()
            .map(|frame| Box::new(move || self.compress_obs.forward(&self.obs_encoder.forward_t(frame, train)?)) as Job)
            .collect();
        jobs.push(Box::new(move || self.compress_goal.forward(&self.goal_encoder.forward_t(&obs_goal, train)?)));
        let mut tokens = crate::plan::spread(jobs)?;
        let goal_token = tokens.pop().expect("the goal job");
        Ok((tokens, goal_token))
    }

    /// The goal encoder's features (B × features) of `current` stacked with `goal` as the
    /// goal-distance pretraining reads them: before the encoder's last GroupNorm.
    pub fn pretraining_goal_features(&self, current: &Tensor, goal: &Tensor, train: bool) -> Result<Tensor> {
        self.goal_encoder.forward_before_head_norm(&Tensor::cat(&[current, goal], 1)?, train)
    }

    /// The transformer over observation tokens (B × frames × encoding, oldest first) and the goal
    /// token (B × encoding), with goal masking, to the context encoding (B × encoding).
    pub fn encode_tokens(&self, obs_tokens: &Tensor, goal_token: &Tensor, goal_masked: &[bool]) -> Result<Tensor> {
        self.encode_tokens_t(obs_tokens, goal_token, goal_masked, false)
    }

    fn encode_tokens_t(
        &self,
        obs_tokens: &Tensor,
        goal_token: &Tensor,
        goal_masked: &[bool],
        train: bool,
    ) -> Result<Tensor> {
        let (b, frames, _) = obs_tokens.dims3()?;
        let tokens = Tensor::cat(&[obs_tokens, &goal_token.unsqueeze(1)?], 1)?.broadcast_add(&self.positional)?;
        let tokens_count = frames + 1;
        let mut key_bias = vec![0f32; b * tokens_count];
        let mut mean_weights = vec![1f32; b * tokens_count];
        for (row, &masked) in goal_masked.iter().enumerate() {
            if masked {
                key_bias[row * tokens_count + frames] = f32::NEG_INFINITY;
                for t in 0..tokens_count {
                    mean_weights[row * tokens_count + t] =
                        if t == frames { 0.0 } else { tokens_count as f32 / frames as f32 };
                }
            }
        }
        let any_masked = goal_masked.iter().any(|&m| m);
        let key_bias = Tensor::from_vec(key_bias, (b, tokens_count), obs_tokens.device())?;
        let mut x = tokens.contiguous()?;
        for layer in &self.layers {
            let dropout = if train { self.config.dropout } else { 0.0 };
            x = layer.forward(&x, any_masked.then_some(&key_bias), dropout)?;
        }
        let weights = Tensor::from_vec(mean_weights, (b, tokens_count, 1), obs_tokens.device())?;
        x.broadcast_mul(&weights)?.mean(1)
    }

    /// Predicted temporal distance (B × 1) from context encodings computed with the goal visible.
    pub fn distance(&self, encoding: &Tensor) -> Result<Tensor> {
        let [l1, l2, l3] = &self.distance_head;
        l3.forward(&l2.forward(&l1.forward(encoding)?.relu()?)?.relu()?)
    }

    /// The noise-prediction network: `sample` B × horizon × 2 at diffusion steps `steps` (B, u32),
    /// conditioned on encodings `cond` (B × encoding); `steps` and `cond` may have one row for all.
    pub fn predict_noise(&self, sample: &Tensor, steps: &Tensor, cond: &Tensor) -> Result<Tensor> {
        self.noise_net.forward(sample, steps, cond)
    }

    /// A full reverse diffusion from `initial` (K × horizon × 2) conditioned on one encoding
    /// (1 × encoding), drawing the per-step noise from `noise(step_index)`. Returns the
    /// normalized deltas and, if asked, the sample after every step.
    pub fn denoise(
        &self,
        cond: &Tensor,
        initial: &Tensor,
        mut noise: impl FnMut(usize) -> Result<Tensor>,
        mut after_step: impl FnMut(&Tensor),
    ) -> Result<Tensor> {
        let mut x = initial.clone();
        for (i, t) in self.scheduler.timesteps().enumerate() {
            // One row of step and condition for all samples: the conditioning runs once.
            let steps = Tensor::full(t as u32, 1, x.device())?;
            let predicted = self.predict_noise(&x, &steps, cond)?;
            let draw = if t > 0 { Some(noise(i)?) } else { None };
            x = self.scheduler.step(&predicted, t, &x, draw.as_ref())?;
            after_step(&x);
        }
        Ok(x)
    }

    /// Normalized deltas (K × horizon × 2) to waypoints: mapped from [−1, 1] to the delta range,
    /// then summed along the horizon. In units of the robot's per-frame travel.
    pub fn waypoints(&self, deltas: &Tensor) -> Result<Tensor> {
        let dev = deltas.device();
        let min = Tensor::new(&self.config.delta_min, dev)?;
        let span = (Tensor::new(&self.config.delta_max, dev)? - &min)?;
        let unnormalized = ((deltas + 1.0)? / 2.0)?.broadcast_mul(&span)?.broadcast_add(&min)?;
        unnormalized.cumsum(1)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn half_precision_weights_keep_their_metadata_and_values() {
        use candle_core::{Device, Tensor};
        let path = std::env::temp_dir().join(format!("quadnav-weights-{}.safetensors", std::process::id()));
        let values = [0.1f32, -2.5, 1e-3, 300.0, 0.0, 7.25];
        let tensors = std::collections::HashMap::from([(
            "layer.weight".to_string(),
            Tensor::from_slice(&values, (2, 3), &Device::Cpu).unwrap(),
        )]);
        let metadata = std::collections::HashMap::from([(super::CONFIG_KEY.to_string(), "{}".to_string())]);
        super::write_weights(&path, &tensors, true, metadata.clone()).unwrap();
        assert_eq!(super::weights_metadata(&path).unwrap(), metadata);
        let bytes = std::fs::read(&path).unwrap();
        let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(file.tensor("layer.weight").unwrap().dtype(), safetensors::Dtype::F16);
        let back = super::read_weights(&path).unwrap()["layer.weight"].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (a, b) in values.iter().zip(&back) {
            assert!((a - b).abs() <= 1e-3 * a.abs().max(1.0), "{a} became {b}");
        }
        std::fs::remove_file(&path).ok();
    }

    /// The sinusoids a model trained from scratch uses are the authors' buffer (to the float16
    /// rounding of the reference file).
    #[test]
    fn computed_positions_match_the_reference_buffer() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/nomad_weights_f16.safetensors");
        let weights = super::read_weights(&path).unwrap();
        let reference = &weights["vision_encoder.positional_encoding.pos_enc"];
        let (_, tokens, width) = reference.dims3().unwrap();
        let ours = super::sinusoidal_positions(tokens, width).unwrap();
        let diff = (ours - reference).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-3, "{diff}");
    }
}
