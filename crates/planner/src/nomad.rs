//! NoMaD (Sridhar et al. 2023): the goal-masked vision encoder, the temporal-distance head and
//! the diffusion policy over waypoints, with the official state dict's names and shapes.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{Linear, Module, VarBuilder};

use crate::PlannerError;
use crate::efficientnet::{self, EfficientNet};
use crate::scheduler::Ddpm;
use crate::transformer::EncoderLayer;
use crate::unet::{ConditionalUnet1d, UnetConfig};

/// The configuration of the authors' `nomad.yaml`.
#[derive(Clone, Debug)]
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
        }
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
}

/// Every tensor of a weight file, widened to f32: a safetensors file, or a PyTorch `torch.save`
/// of the state dict (`.pth`, `.pt`, `.bin`).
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
    tensors.into_iter().map(|(name, t)| Ok((name, t.to_dtype(DType::F32).map_err(bad)?))).collect()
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
    /// Loads a weight file (see `read_weights`); a missing or misshapen tensor is refused with
    /// its name. Tensors the forward pass never uses (the EfficientNet classifiers, the
    /// template `sa_layer`) are ignored.
    pub fn load(path: &Path) -> std::result::Result<Self, PlannerError> {
        let tensors = read_weights(path)?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        Self::new(NomadConfig::default(), vb).map_err(|e| weights_error(path, e))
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
        let unet = UnetConfig { global_cond_dim: e, ..UnetConfig::default() };
        Ok(Self {
            obs_encoder: EfficientNet::b0(3, vision.pp("obs_encoder"))?,
            goal_encoder: EfficientNet::b0(6, vision.pp("goal_encoder"))?,
            compress_obs: candle_nn::linear(efficientnet::FEATURES, e, vision.pp("compress_obs_enc"))?,
            compress_goal: candle_nn::linear(efficientnet::FEATURES, e, vision.pp("compress_goal_enc"))?,
            positional: vision.get((1, config.context + 2, e), "positional_encoding.pos_enc")?,
            layers,
            distance_head: [
                candle_nn::linear(e, e / 4, dist.pp("0"))?,
                candle_nn::linear(e / 4, e / 16, dist.pp("2"))?,
                candle_nn::linear(e / 16, 1, dist.pp("4"))?,
            ],
            noise_net: ConditionalUnet1d::new(&unet, vb.pp("noise_pred_net"))?,
            scheduler: Ddpm::squared_cosine(config.diffusion_steps),
            config,
        })
    }

    /// The context encoding (B × encoding) of `context` (B × 3(context+1) × H × W, oldest frame
    /// first, ImageNet-normalized) and `goal` (B × 3 × H × W). Where `goal_masked[b]`, the goal
    /// token is hidden from attention and left out of the mean (exploration).
    pub fn encode(&self, context: &Tensor, goal: &Tensor, goal_masked: &[bool]) -> Result<Tensor> {
        let (b, channels, _, _) = context.dims4()?;
        let frames = self.config.context + 1;
        if channels != 3 * frames || goal_masked.len() != b {
            candle_core::bail!("encode: expected B×{}×H×W context and {b} masks, got {channels} channels", 3 * frames);
        }
        let current = context.narrow(1, 3 * self.config.context, 3)?;
        // One job per frame and one for the goal, spread over the cores.
        let frame_images = (0..frames).map(|f| context.narrow(1, 3 * f, 3)).collect::<Result<Vec<_>>>()?;
        let (obs_tokens, goal_token) = self.tokens(&frame_images, &current, goal)?;
        self.encode_tokens(&Tensor::stack(&obs_tokens, 1)?, &goal_token, goal_masked)
    }

    /// Observation tokens (B × encoding each) of `frames` (B × 3 × H × W each) and the goal token
    /// of `current` stacked with `goal`, computed in parallel (one job per image batch).
    pub fn tokens(&self, frames: &[Tensor], current: &Tensor, goal: &Tensor) -> Result<(Vec<Tensor>, Tensor)> {
        type Job<'a> = Box<dyn FnOnce() -> Result<Tensor> + Send + 'a>;
        let obs_goal = Tensor::cat(&[current, goal], 1)?;
        let mut jobs: Vec<Job> = frames
            .iter()
            .map(|frame| Box::new(move || self.compress_obs.forward(&self.obs_encoder.forward(frame)?)) as Job)
            .collect();
        jobs.push(Box::new(|| self.compress_goal.forward(&self.goal_encoder.forward(&obs_goal)?)));
        let mut tokens = crate::plan::spread(jobs)?;
        let goal_token = tokens.pop().expect("the goal job");
        Ok((tokens, goal_token))
    }

    /// The transformer over observation tokens (B × frames × encoding, oldest first) and the goal
    /// token (B × encoding), with goal masking, to the context encoding (B × encoding).
    pub fn encode_tokens(&self, obs_tokens: &Tensor, goal_token: &Tensor, goal_masked: &[bool]) -> Result<Tensor> {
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
            x = layer.forward(&x, any_masked.then_some(&key_bias))?;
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
