//! NoMaD's training: the noise-prediction loss of the diffusion policy plus α × the temporal
//! distance loss, AdamW with warm-up and cosine decay, an EMA of the weights (what ships), and
//! checkpoints a run resumes from exactly.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{Linear, Module, VarBuilder, VarMap};
use quadnav_training_tools::{Adam, Array, Checkpoint, MetricsCsv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::data::{Batch, Dataset, SampleConfig};
use crate::init::{SeededVarMap, linear};
use crate::nomad::{CONFIG_KEY, GoalPositionProbe, PROBE_WIDTH, distance_output, read_weights};
use crate::{Nomad, NomadConfig, PlannerError};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub batch_size: usize,
    pub learning_rate: f64,
    /// AdamW's decoupled weight decay (PyTorch's default).
    pub weight_decay: f64,
    pub warmup_steps: usize,
    pub steps: usize,
    /// α: the distance loss's weight (NoMaD's 1e-4).
    pub distance_weight: f64,
    /// β: under NoMaD's objective, the weight of an auxiliary loss on where the goal was taken
    /// (the batches' `goal_position`), predicted from the context encoding by a training-only
    /// probe (`encoding_pose_probe.*`): the goal's direction where the diffusion policy reads
    /// it (docs/planner.md). 0, the default, is NoMaD's objective.
    #[serde(default)]
    pub goal_pose_weight: f64,
    /// diffusers' `EMAModel` power: decay = 1 − (1 + step)^−power, at most `ema_max_decay`.
    pub ema_power: f64,
    pub ema_max_decay: f64,
    pub seed: u64,
    pub sample: SampleConfig,
    #[serde(default)]
    pub objective: Objective,
    /// Name prefixes of parameters left at their initialization when loading `--init` weights:
    /// `noise_pred_net` retrains the diffusion policy over a loaded encoder, as one trained
    /// while the encoding did not carry the goal kept ignoring it once it did
    /// (docs/planner.md).
    #[serde(default)]
    pub fresh: Vec<String>,
}

/// What a run minimizes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// NoMaD's: noise prediction and the temporal distance through the whole model.
    #[default]
    Nomad,
    /// The temporal distance from the goal encoder's features alone (before its last GroupNorm),
    /// through a probe 128 wide that the model leaves out: a warm start for the goal encoder,
    /// which under NoMaD's objective from scratch learns the distance too slowly for 2 cores
    /// (docs/planner.md).
    GoalDistance,
    /// The same probe also predicting where the goal was taken, in the robot's frame: the
    /// goal's direction, which NoMaD's waypoints need and the distance alone does not teach
    /// (docs/planner.md).
    GoalPose,
}

impl std::str::FromStr for Objective {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "nomad" => Ok(Self::Nomad),
            "goal-distance" => Ok(Self::GoalDistance),
            "goal-pose" => Ok(Self::GoalPose),
            _ => Err(format!("unknown objective {s:?}: expected nomad, goal-distance or goal-pose")),
        }
    }
}

/// The probes' tensors (NoMaD's weights leave them out): `goal_distance_probe.*`,
/// `goal_pose_probe.*` or `encoding_pose_probe.*`.
const PROBE_SUFFIX: &str = "_probe.";

/// The goal encoder's pretraining head on its features before the last GroupNorm: a hidden
/// layer, the temporal distance and, for the goal-pose objective, the goal's position.
struct Probe {
    hidden: Linear,
    distance: Linear,
    position: Option<Linear>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            batch_size: 32,
            learning_rate: 1e-4,
            weight_decay: 0.01,
            warmup_steps: 200,
            steps: 10_000,
            distance_weight: 1e-4,
            goal_pose_weight: 0.0,
            ema_power: 0.75,
            ema_max_decay: 0.9999,
            seed: 0,
            sample: SampleConfig::default(),
            objective: Objective::Nomad,
            fresh: Vec::new(),
        }
    }
}

impl TrainConfig {
    /// Linear warm-up, then cosine decay to zero at `steps`.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.learning_rate * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let progress = (step - self.warmup_steps) as f64 / (self.steps - self.warmup_steps).max(1) as f64;
        0.5 * self.learning_rate * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
    }
}

/// The losses of one batch.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Losses {
    pub loss: f64,
    pub diffusion: f64,
    pub distance: f64,
}

pub struct Trainer {
    pub model_config: NomadConfig,
    pub config: TrainConfig,
    pub model: Nomad,
    /// The goal objectives' probe (absent under NoMaD's).
    probe: Option<Probe>,
    /// The goal-pose auxiliary probe on the context encoding (with `goal_pose_weight` > 0).
    encoding_probe: Option<GoalPositionProbe>,
    /// The trainable parameters by name, sorted.
    vars: Vec<(String, Var)>,
    ema: Vec<Tensor>,
    adam: Adam,
    pub step: usize,
}

fn named_vars(varmap: &VarMap) -> Vec<(String, Var)> {
    let mut vars: Vec<(String, Var)> =
        varmap.data().lock().expect("not poisoned").iter().map(|(n, v)| (n.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// candle's errors as the planner's.
fn c<T>(r: candle_core::Result<T>) -> Result<T, PlannerError> {
    r.map_err(PlannerError::from)
}

impl Trainer {
    /// A fresh model (initialized as PyTorch would, from `config.seed`), or one starting from
    /// `init` weights (ours or the authors' `nomad.pth`, which must match `model_config`).
    pub fn new(model_config: NomadConfig, config: TrainConfig, init: Option<&Path>) -> Result<Self, PlannerError> {
        // The model creates (and initializes) exactly the parameters it uses; loaded weights
        // then overwrite them, and tensors it never asks for (classifiers, buffers) stay out.
        let varmap = VarMap::new();
        let vb = VarBuilder::from_backend(Box::new(SeededVarMap::new(&varmap, config.seed)), DType::F32, Device::Cpu);
        let model = c(Nomad::new(model_config.clone(), vb.clone()))?;
        let features = model_config.efficientnet.features();
        let probe = match config.objective {
            Objective::Nomad => None,
            Objective::GoalDistance => {
                let vb = vb.pp("goal_distance_probe");
                let hidden = c(linear(features, PROBE_WIDTH, vb.pp("0")))?;
                Some(Probe { hidden, distance: c(distance_output(PROBE_WIDTH, vb.pp("1")))?, position: None })
            }
            Objective::GoalPose => {
                let vb = vb.pp("goal_pose_probe");
                let hidden = c(linear(features, PROBE_WIDTH, vb.pp("0")))?;
                let distance = c(distance_output(PROBE_WIDTH, vb.pp("1")))?;
                Some(Probe { hidden, distance, position: Some(c(linear(PROBE_WIDTH, 2, vb.pp("2")))?) })
            }
        };
        let encoding_probe = if config.objective == Objective::Nomad && config.goal_pose_weight > 0.0 {
            Some(c(GoalPositionProbe::new(model_config.encoding, vb.pp(GoalPositionProbe::PREFIX)))?)
        } else {
            None
        };
        let vars = named_vars(&varmap);
        // A prefix that keeps nothing out of loaded weights is a mistake, not a no-op.
        if let Some(prefix) =
            config.fresh.iter().find(|p| init.is_none() || !vars.iter().any(|(name, _)| name.starts_with(p.as_str())))
        {
            let why = if init.is_none() { "there are no --init weights" } else { "no parameter's name starts with it" };
            return Err(PlannerError::Weights(format!("--fresh {prefix}: {why}")));
        }
        if let Some(path) = init {
            let bad = |e: String| PlannerError::Weights(format!("{}: {e}", path.display()));
            let mut loaded = read_weights(path)?;
            for (name, var) in &vars {
                // A pretraining run may start from weights without its probe: it starts fresh.
                if name.contains(PROBE_SUFFIX) && !loaded.contains_key(name)
                    || config.fresh.iter().any(|prefix| name.starts_with(prefix.as_str()))
                {
                    continue;
                }
                let tensor = loaded.remove(name).ok_or_else(|| bad(format!("no tensor {name}")))?;
                if tensor.dims() != var.dims() {
                    return Err(bad(format!("{name} is {:?}, the model wants {:?}", tensor.dims(), var.dims())));
                }
                c(var.set(&tensor))?;
            }
        }
        let ema = vars.iter().map(|(_, v)| c(v.as_tensor().copy()).map(|t| t.detach())).collect::<Result<_, _>>()?;
        Ok(Self { model_config, config, model, probe, encoding_probe, vars, ema, adam: Adam::default(), step: 0 })
    }

    pub fn parameters(&self) -> usize {
        self.vars.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// NoMaD's objective on one batch: (1 − α) × the noise-prediction MSE over samples with an
    /// action label + α × the distance MSE over samples whose goal is visible (+ β × the
    /// goal position's, with `goal_pose_weight` β > 0; only `loss` includes it).
    /// Under the goal objectives, the distance MSE over every sample, plus (goal-pose) the
    /// position's over the goals of the same trajectory; `loss − distance` is the position's.
    pub fn losses(&self, batch: &Batch, train: bool, rng: &mut impl Rng) -> Result<(Tensor, Losses), PlannerError> {
        if let Some(probe) = &self.probe {
            let current = c(batch.context.narrow(1, 3 * self.model_config.context, 3))?;
            let features = c(self.model.pretraining_goal_features(&current, &batch.goal, train))?;
            let hidden = c(probe.hidden.forward(&features)?.relu())?;
            let distance_loss = c(c(probe.distance.forward(&hidden)?.sub(&batch.distance))?.sqr()?.mean_all())?;
            let distance = f64::from(c(distance_loss.to_scalar::<f32>())?);
            let Some(position) = &probe.position else {
                return Ok((distance_loss, Losses { loss: distance, diffusion: 0.0, distance }));
            };
            // The probe reads the goal whether or not NoMaD's transformer would mask it.
            let loss = c(distance_loss + goal_position_loss(&position.forward(&hidden)?, batch, false)?)?;
            let total = f64::from(c(loss.to_scalar::<f32>())?);
            return Ok((loss, Losses { loss: total, diffusion: 0.0, distance }));
        }
        let model = &self.model;
        let b = batch.goal_masked.len();
        let encoding = c(model.encode_t(&batch.context, &batch.goal, &batch.goal_masked, train))?;
        let visible: Vec<f32> = batch.goal_masked.iter().map(|&m| if m { 0.0 } else { 1.0 }).collect();
        let visible = c(Tensor::from_vec(visible, b, &Device::Cpu))?;
        let distance_error = c(c(model.distance(&encoding))?.sub(&batch.distance))?;
        let distance_loss = masked_mean(&c(distance_error.sqr()?.flatten_all())?, &visible)?;

        let steps = model.scheduler.steps();
        let timesteps: Vec<u32> = (0..b).map(|_| rng.random_range(0..steps as u32)).collect();
        let shape = batch.actions.dims().to_vec();
        let noise: Vec<f32> = (0..batch.actions.elem_count()).map(|_| rng.sample(StandardNormal)).collect();
        let noise = c(Tensor::from_vec(noise, shape.as_slice(), &Device::Cpu))?;
        let (signal, spread): (Vec<f32>, Vec<f32>) = timesteps
            .iter()
            .map(|&t| {
                let alpha = model.scheduler.alphas_cumprod[t as usize];
                (alpha.sqrt(), (1.0 - alpha).sqrt())
            })
            .unzip();
        let column = |v: Vec<f32>| Tensor::from_vec(v, (b, 1, 1), &Device::Cpu);
        let noisy = c(batch.actions.broadcast_mul(&c(column(signal))?)? + noise.broadcast_mul(&c(column(spread))?)?)?;
        let timesteps = c(Tensor::from_vec(timesteps, b, &Device::Cpu))?;
        let predicted = c(model.predict_noise(&noisy, &timesteps, &encoding))?;
        let per_sample = c(c(predicted.sub(&noise))?.sqr()?.mean((1, 2)))?;
        let diffusion_loss = masked_mean(&per_sample, &batch.action_mask)?;

        let alpha = self.config.distance_weight;
        let mut loss = c((&diffusion_loss * (1.0 - alpha))? + (&distance_loss * alpha)?)?;
        if let Some(probe) = &self.encoding_probe {
            let predicted = c(probe.forward(&encoding))?;
            loss = c(loss + (goal_position_loss(&predicted, batch, true)? * self.config.goal_pose_weight)?)?;
        }
        let scalar = |t: &Tensor| -> Result<f64, PlannerError> { Ok(f64::from(c(t.to_scalar::<f32>())?)) };
        let losses =
            Losses { loss: scalar(&loss)?, diffusion: scalar(&diffusion_loss)?, distance: scalar(&distance_loss)? };
        Ok((loss, losses))
    }

    /// One optimizer step on `batch`, then the EMA update.
    pub fn step(&mut self, batch: &Batch) -> Result<Losses, PlannerError> {
        let mut rng = step_rng(self.config.seed, self.step, 1);
        let (loss, losses) = self.losses(batch, true, &mut rng)?;
        let grads = c(loss.backward())?;
        let lr = self.config.learning_rate_at(self.step);
        c(self.adam.step_decayed(&self.vars, &grads, lr, f64::INFINITY, self.config.weight_decay))?;
        self.step += 1;
        let decay = (1.0 - (1.0 + self.step as f64).powf(-self.config.ema_power)).clamp(0.0, self.config.ema_max_decay);
        // Detached: an average computed from the variables would record its operations, and
        // each step's EMA would keep every earlier step's alive (15 MB a step).
        for (ema, (_, var)) in self.ema.iter_mut().zip(&self.vars) {
            *ema = c((&*ema * decay)? + (var.as_tensor() * (1.0 - decay))?)?.detach();
        }
        Ok(losses)
    }

    /// Mean losses over `batches` test batches drawn with `seed`, without dropout.
    pub fn evaluate(&self, data: &Dataset, batches: usize, seed: u64) -> Result<Losses, PlannerError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut sum = Losses::default();
        for _ in 0..batches {
            let batch = data.batch(self.config.batch_size, &mut rng)?;
            let (_, l) = self.losses(&batch, false, &mut rng)?;
            sum.loss += l.loss / batches as f64;
            sum.diffusion += l.diffusion / batches as f64;
            sum.distance += l.distance / batches as f64;
        }
        Ok(sum)
    }

    /// Parameters, EMA, optimizer moments and configs.
    pub fn checkpoint(&self) -> Result<Checkpoint, PlannerError> {
        let mut arrays = BTreeMap::new();
        let flat = |t: &Tensor| -> Result<Array, PlannerError> {
            Ok(Array::F32(t.dims().to_vec(), c(c(t.flatten_all())?.to_vec1::<f32>())?))
        };
        for (k, (name, var)) in self.vars.iter().enumerate() {
            arrays.insert(format!("param.{name}"), flat(var.as_tensor())?);
            arrays.insert(format!("ema.{name}"), flat(&self.ema[k])?);
            if let (Some(m), Some(v)) = (self.adam.m.get(k), self.adam.v.get(k)) {
                arrays.insert(format!("adam.m.{name}"), Array::F32(vec![m.len()], m.clone()));
                arrays.insert(format!("adam.v.{name}"), Array::F32(vec![v.len()], v.clone()));
            }
        }
        let mut metadata = BTreeMap::new();
        metadata.insert(CONFIG_KEY.to_string(), serde_json::to_string(&self.model_config).expect("JSON"));
        metadata.insert("train_config".to_string(), serde_json::to_string(&self.config).expect("JSON"));
        metadata.insert("step".to_string(), self.step.to_string());
        metadata.insert("adam_step".to_string(), self.adam.step.to_string());
        Ok(Checkpoint { arrays, metadata })
    }

    /// Continues from a checkpoint (with its configs).
    pub fn resume(checkpoint: &Checkpoint) -> Result<Self, PlannerError> {
        let bad = |e: String| PlannerError::Weights(format!("checkpoint: {e}"));
        let json = |key: &str| checkpoint.meta(key).map(str::to_string).map_err(|e| bad(e.to_string()));
        let model_config: NomadConfig = serde_json::from_str(&json(CONFIG_KEY)?).map_err(|e| bad(e.to_string()))?;
        let config: TrainConfig = serde_json::from_str(&json("train_config")?).map_err(|e| bad(e.to_string()))?;
        let mut trainer = Self::new(model_config, config, None)?;
        let parse = |key: &str| json(key)?.parse::<u64>().map_err(|e| bad(e.to_string()));
        trainer.step = parse("step")? as usize;
        trainer.adam.step = parse("adam_step")?;
        let mut moments = (Vec::new(), Vec::new());
        for (k, (name, var)) in trainer.vars.iter().enumerate() {
            let read = |key: String| checkpoint.f32(&key).map(<[f32]>::to_vec).map_err(|e| bad(e.to_string()));
            let shape = var.shape().clone();
            c(var.set(&c(Tensor::from_vec(read(format!("param.{name}"))?, shape.clone(), &Device::Cpu))?))?;
            trainer.ema[k] = c(Tensor::from_vec(read(format!("ema.{name}"))?, shape, &Device::Cpu))?;
            if trainer.adam.step > 0 {
                moments.0.push(read(format!("adam.m.{name}"))?);
                moments.1.push(read(format!("adam.v.{name}"))?);
            }
        }
        (trainer.adam.m, trainer.adam.v) = moments;
        Ok(trainer)
    }

    /// The EMA weights with the model's configuration in the metadata (what inference loads)
    /// and `provenance` beside it.
    pub fn export(&self, provenance: BTreeMap<String, String>) -> Result<Checkpoint, PlannerError> {
        let mut arrays = BTreeMap::new();
        for (k, (name, _)) in self.vars.iter().enumerate() {
            let t = &self.ema[k];
            arrays.insert(name.clone(), Array::F32(t.dims().to_vec(), c(c(t.flatten_all())?.to_vec1::<f32>())?));
        }
        let mut metadata = provenance;
        metadata.insert(CONFIG_KEY.to_string(), serde_json::to_string(&self.model_config).expect("JSON"));
        metadata.insert("step".to_string(), self.step.to_string());
        Ok(Checkpoint { arrays, metadata })
    }
}

/// The random stream of one training step (and purpose): a resumed run draws what the
/// uninterrupted one would have.
pub fn step_rng(seed: u64, step: usize, purpose: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ purpose.rotate_left(48))
}

/// Σ values · mask / (Σ mask + 1e-2 · B), NoMaD's masked mean (mean(v · m) / (mean(m) + 1e-2)).
fn masked_mean(values: &Tensor, mask: &Tensor) -> Result<Tensor, PlannerError> {
    let b = values.dim(0)? as f64;
    let total = c(values.mul(mask)?.sum_all())?;
    let count = c(mask.sum_all()?.affine(1.0, 1e-2 * b))?;
    c(total.div(&count))
}

/// The mean squared coordinate error of `predicted` (B × 2) against the goals' positions, over
/// goals ahead on the same trajectory and, with `visible_only`, whose goal the model saw.
/// Negatives have no position; goals behind have one but are left out, as the waypoints only
/// ever head for goals ahead: with them in, the goal-pose stage never learned the position
/// (test loss 44, against 15 without them; docs/planner.md).
fn goal_position_loss(predicted: &Tensor, batch: &Batch, visible_only: bool) -> Result<Tensor, PlannerError> {
    let known: Vec<f32> = (0..batch.negative.len())
        .map(|i| f32::from(u8::from(!(batch.negative[i] || batch.behind[i] || visible_only && batch.goal_masked[i]))))
        .collect();
    let known = c(Tensor::from_vec(known, batch.negative.len(), &Device::Cpu))?;
    let error = c(c(predicted.sub(&batch.goal_position))?.sqr()?.mean(1))?;
    masked_mean(&error, &known)
}

/// A training run's folder and its schedule.
pub struct RunOptions {
    /// Dataset folders, read together.
    pub data: Vec<std::path::PathBuf>,
    pub out: std::path::PathBuf,
    pub init: Option<std::path::PathBuf>,
    pub resume: bool,
    pub epochs: f64,
    /// Stop (with a checkpoint) after this step: the end of one stage of a staged run.
    pub until_step: Option<usize>,
    pub checkpoint_every: usize,
    /// Test batches evaluated at each checkpoint.
    pub test_batches: usize,
    pub progress: bool,
    /// Provenance written into the exported weights (command, commit).
    pub provenance: BTreeMap<String, String>,
}

pub const CHECKPOINT: &str = "checkpoint.safetensors";
/// The EMA weights exported at every checkpoint: what `planner eval` and the navigator load.
pub const WEIGHTS: &str = "nomad.safetensors";
pub const METRICS: &str = "metrics.csv";
const COLUMNS: &str = "step,epoch,samples,learning_rate,loss,diffusion_loss,distance_loss,samples_per_s,\
test_loss,test_diffusion_loss,test_distance_loss";

/// Trains (or resumes) a run in `options.out`: metrics.csv, checkpoint.safetensors and the
/// exported nomad.safetensors, with `on_checkpoint(out)` after each checkpoint (the CLI draws
/// the curves there). Returns the trainer at the end.
pub fn run(
    model_config: NomadConfig,
    config: TrainConfig,
    options: &RunOptions,
    mut on_checkpoint: impl FnMut(&Path),
) -> Result<Trainer, PlannerError> {
    let io = |path: &Path, e: std::io::Error| PlannerError::Data(format!("{}: {e}", path.display()));
    let checkpoint_path = options.out.join(CHECKPOINT);
    let metrics_path = options.out.join(METRICS);
    let resumed = options.resume && checkpoint_path.exists();
    let resumed_trainer = if resumed {
        let checkpoint = Checkpoint::load(&checkpoint_path).map_err(|e| PlannerError::Weights(e.to_string()))?;
        let mut trainer = Trainer::resume(&checkpoint)?;
        // The loss weighting may change between stages of a run; the schedule and seed may not.
        trainer.config.distance_weight = config.distance_weight;
        Some(trainer)
    } else if options.out.join(METRICS).exists() && !options.resume {
        return Err(PlannerError::Data(format!(
            "{} already holds a run: pass --resume to continue it, or another --out",
            options.out.display()
        )));
    } else {
        None
    };
    let data_config = resumed_trainer.as_ref().map_or(&model_config, |t| &t.model_config).clone();
    let train_data = Dataset::open(&options.data, &["train"], &data_config, config.sample.clone())?;
    let test_data = Dataset::open(&options.data, &["test"], &data_config, config.sample.clone())?;
    let steps = ((options.epochs * train_data.len() as f64) / config.batch_size as f64).ceil() as usize;
    let mut trainer = match resumed_trainer {
        Some(trainer) => trainer,
        None => Trainer::new(model_config, config, options.init.as_deref())?,
    };
    trainer.config.steps = steps;
    std::fs::create_dir_all(&options.out).map_err(|e| io(&options.out, e))?;
    let resumed_at = options.resume.then_some(trainer.step);
    let mut metrics = MetricsCsv::open(&metrics_path, COLUMNS, resumed_at).map_err(|e| io(&metrics_path, e))?;
    let steps = trainer.config.steps;
    let bar =
        if options.progress { indicatif::ProgressBar::new(steps as u64) } else { indicatif::ProgressBar::hidden() };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps | {msg} | {elapsed} elapsed, {eta} left")
            .expect("a valid template"),
    );
    bar.set_position(trainer.step as u64);
    let batch_size = trainer.config.batch_size;
    let last_step = options.until_step.map_or(steps, |u| u.min(steps));
    while trainer.step < last_step {
        let started = std::time::Instant::now();
        let batch = train_data.batch(batch_size, &mut step_rng(trainer.config.seed, trainer.step, 0))?;
        let lr = trainer.config.learning_rate_at(trainer.step);
        let losses = trainer.step(&batch)?;
        if !losses.loss.is_finite() {
            return Err(PlannerError::Data(format!(
                "the loss became {} at step {}; the last checkpoint is kept",
                losses.loss, trainer.step
            )));
        }
        let rate = batch_size as f64 / started.elapsed().as_secs_f64();
        let checkpoint = trainer.step % options.checkpoint_every.max(1) == 0 || trainer.step == last_step;
        let test = if checkpoint { Some(trainer.evaluate(&test_data, options.test_batches, 7)?) } else { None };
        let t = |f: fn(&Losses) -> f64| test.as_ref().map(|l| format!("{:.5}", f(l))).unwrap_or_default();
        let row = format!(
            "{},{:.4},{},{:.3e},{:.5},{:.5},{:.4},{:.2},{},{},{}",
            trainer.step,
            (trainer.step * batch_size) as f64 / train_data.len() as f64,
            trainer.step * batch_size,
            lr,
            losses.loss,
            losses.diffusion,
            losses.distance,
            rate,
            t(|l| l.loss),
            t(|l| l.diffusion),
            t(|l| l.distance)
        );
        metrics.row(&row).map_err(|e| io(&metrics_path, e))?;
        bar.set_message(format!(
            "{rate:.1} samples/s | noise loss {:.4} | distance loss {:.2}",
            losses.diffusion, losses.distance
        ));
        bar.set_position(trainer.step as u64);
        if checkpoint {
            metrics.flush().map_err(|e| io(&metrics_path, e))?;
            trainer.checkpoint()?.save_atomic(&checkpoint_path).map_err(|e| io(&checkpoint_path, e))?;
            let mut provenance = options.provenance.clone();
            provenance.insert("train_config".into(), serde_json::to_string(&trainer.config).expect("JSON"));
            let data: Vec<String> = options.data.iter().map(|d| d.display().to_string()).collect();
            provenance.insert("data".into(), data.join(","));
            provenance.insert("train_trajectories".into(), train_data.trajectories().to_string());
            provenance.insert("train_samples_per_epoch".into(), train_data.len().to_string());
            provenance.insert(
                "epochs".into(),
                format!("{:.3}", (trainer.step * batch_size) as f64 / train_data.len() as f64),
            );
            let weights = options.out.join(WEIGHTS);
            trainer.export(provenance)?.save_atomic(&weights).map_err(|e| io(&weights, e))?;
            on_checkpoint(&options.out);
        }
    }
    bar.finish();
    Ok(trainer)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::efficientnet::EfficientNetConfig;

    pub(super) fn tiny_for_checks() -> NomadConfig {
        tiny()
    }

    /// A network small enough for a test: the same architecture at a quarter of B0's width.
    fn tiny() -> NomadConfig {
        NomadConfig {
            encoding: 32,
            feedforward: 64,
            layers: 2,
            image_size: 32,
            efficientnet: EfficientNetConfig { width: 0.25, depth: 0.25, drop_connect: 0.2 },
            unet_down_dims: vec![16, 32, 64],
            ..NomadConfig::default()
        }
    }

    /// 80 steps on one batch of random images (no dropout): the first and last five steps'
    /// mean losses, the trainer and the batch. The encoding is the CPU configuration's 128: the
    /// distance head narrows it 16-fold, and tiny()'s 32 leaves two hidden units, which die
    /// in about half the runs and leave the distance flat.
    fn fit_fixed_batch() -> (Trainer, Batch, Losses, Losses) {
        let config = NomadConfig {
            dropout: 0.0,
            encoding: 128,
            efficientnet: EfficientNetConfig { drop_connect: 0.0, ..tiny().efficientnet },
            ..tiny()
        };
        let train = TrainConfig {
            batch_size: 8,
            learning_rate: 1e-3,
            warmup_steps: 5,
            steps: 100,
            distance_weight: 0.01,
            ..Default::default()
        };
        let mut trainer = Trainer::new(config.clone(), train, None).unwrap();
        let data = Batch::random(&config, 8, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let mean = |steps: usize, trainer: &mut Trainer| {
            let l: Vec<Losses> = (0..steps).map(|_| trainer.step(&data).unwrap()).collect();
            let n = l.len() as f64;
            Losses {
                loss: l.iter().map(|l| l.loss).sum::<f64>() / n,
                diffusion: l.iter().map(|l| l.diffusion).sum::<f64>() / n,
                distance: l.iter().map(|l| l.distance).sum::<f64>() / n,
            }
        };
        let first = mean(5, &mut trainer);
        mean(70, &mut trainer);
        let last = mean(5, &mut trainer);
        (trainer, data, first, last)
    }

    #[test]
    fn training_fits_a_fixed_batch_and_resumes_exactly() {
        let (trainer, data, first, last) = fit_fixed_batch();
        let (d0, d1) = (first.diffusion, last.diffusion);
        assert!(d1 < 0.85 * d0, "noise-prediction loss {d0} → {d1}");
        let (g0, g1) = (first.distance, last.distance);
        assert!(g1 < 0.5 * g0, "distance loss {g0} → {g1}");
        // A checkpoint restores parameters, EMA and moments: evaluated without dropout and with
        // the same draws, the losses agree.
        let mut trainer = trainer;
        let checkpoint = trainer.checkpoint().unwrap();
        let mut resumed = Trainer::resume(&checkpoint).unwrap();
        assert_eq!(resumed.step, trainer.step);
        let eval = |t: &Trainer| t.losses(&data, false, &mut ChaCha8Rng::seed_from_u64(3)).unwrap().1.loss;
        assert!((eval(&trainer) - eval(&resumed)).abs() < 1e-5, "{} vs {}", eval(&trainer), eval(&resumed));
        // And it goes on as the uninterrupted run does, step for step.
        for _ in 0..3 {
            let (a, b) = (trainer.step(&data).unwrap(), resumed.step(&data).unwrap());
            assert_eq!(a.loss.to_bits(), b.loss.to_bits(), "{} vs {}", a.loss, b.loss);
        }
        assert_eq!(eval(&trainer).to_bits(), eval(&resumed).to_bits());
        let export = trainer.export(BTreeMap::new()).unwrap();
        assert_eq!(export.meta(CONFIG_KEY).unwrap(), serde_json::to_string(&trainer.model_config).unwrap());
    }

    /// The goal objectives fit the distances (and positions) of a fixed batch and change
    /// nothing but the goal encoder (up to its last GroupNorm) and their probe; their export
    /// starts a NoMaD run.
    #[test]
    fn goal_pretraining_trains_the_goal_encoder_alone() {
        for objective in [Objective::GoalDistance, Objective::GoalPose] {
            pretrain_goal_encoder(objective);
        }
    }

    /// The goal-pose auxiliary loss adds only to `loss`, exists only when weighted, leaves goals
    /// behind out, and its probe fits a fixed batch's goal positions.
    #[test]
    fn the_goal_pose_auxiliary_loss_trains_its_probe_only_when_weighted() {
        let config = NomadConfig {
            dropout: 0.0,
            efficientnet: EfficientNetConfig { drop_connect: 0.0, ..tiny().efficientnet },
            ..tiny()
        };
        let data = Batch::random(&config, 8, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let plain = Trainer::new(config.clone(), TrainConfig::default(), None).unwrap();
        assert!(plain.encoding_probe.is_none() && plain.vars.iter().all(|(n, _)| !n.contains(PROBE_SUFFIX)));
        let train = TrainConfig { goal_pose_weight: 1.0, learning_rate: 1e-3, warmup_steps: 5, ..Default::default() };
        let mut trainer = Trainer::new(config, train, None).unwrap();
        let (_, with) = trainer.losses(&data, false, &mut step_rng(0, 0, 1)).unwrap();
        let (_, without) = plain.losses(&data, false, &mut step_rng(0, 0, 1)).unwrap();
        assert_eq!((with.diffusion, with.distance), (without.diffusion, without.distance));
        let alpha = trainer.config.distance_weight;
        let auxiliary = |l: &Losses| l.loss - (1.0 - alpha) * l.diffusion - alpha * l.distance;
        let first = auxiliary(&with);
        assert!(first > 10.0, "positions of 1–19 frames from an untrained probe: {first}");
        let mut behind = Batch::random(&trainer.model_config, 8, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        behind.behind = vec![true; 8];
        let (_, behind) = trainer.losses(&behind, false, &mut step_rng(0, 0, 1)).unwrap();
        assert!(auxiliary(&behind).abs() < 1e-6, "goals behind teach no position: {}", auxiliary(&behind));
        for _ in 0..60 {
            trainer.step(&data).unwrap();
        }
        let (_, after) = trainer.losses(&data, false, &mut step_rng(0, 0, 1)).unwrap();
        assert!(auxiliary(&after) < 0.2 * first, "{first} → {}", auxiliary(&after));
        // Inference loads the probe where the weight file has it, for choosing samples.
        let dir = std::env::temp_dir().join(format!("quadnav-pose-probe-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (trainer, probed) in [(&trainer, true), (&plain, false)] {
            let weights = dir.join(format!("probed-{probed}.safetensors"));
            trainer.export(BTreeMap::new()).unwrap().save_atomic(&weights).unwrap();
            let model = Nomad::load(&weights).unwrap();
            assert_eq!(model.goal_position_probe.is_some(), probed);
            if let Some(probe) = &model.goal_position_probe {
                let encoding = Tensor::zeros((3, trainer.model_config.encoding), DType::F32, &Device::Cpu).unwrap();
                assert_eq!(probe.forward(&encoding).unwrap().dims(), &[3, 2]);
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    fn pretrain_goal_encoder(objective: Objective) {
        let config = NomadConfig {
            dropout: 0.0,
            efficientnet: EfficientNetConfig { drop_connect: 0.0, ..tiny().efficientnet },
            ..tiny()
        };
        let train = TrainConfig { learning_rate: 1e-3, warmup_steps: 5, objective, ..Default::default() };
        let mut trainer = Trainer::new(config.clone(), train, None).unwrap();
        let before: Vec<Vec<f32>> =
            trainer.vars.iter().map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()).collect();
        let data = Batch::random(&config, 8, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let losses: Vec<f64> = (0..40).map(|_| trainer.step(&data).unwrap().loss).collect();
        assert!(losses[35..].iter().sum::<f64>() < 0.2 * losses[..5].iter().sum::<f64>(), "{objective:?}: {losses:?}");
        for ((name, var), before) in trainer.vars.iter().zip(&before) {
            let after: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            let goal_encoder = name.starts_with("vision_encoder.goal_encoder")
                && !name.starts_with("vision_encoder.goal_encoder._bn1.");
            let trained = goal_encoder || name.contains(PROBE_SUFFIX);
            // Weight decay alone moves a parameter by lr × 0.01 × itself: far below an update.
            let moved = after.iter().zip(before).any(|(a, b)| (a - b).abs() > 1e-4);
            assert_eq!(moved, trained, "{objective:?}: {name}");
        }
        let dir = std::env::temp_dir().join(format!("quadnav-pretrain-{objective:?}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let weights = dir.join("pretrained.safetensors");
        let export = trainer.export(BTreeMap::new()).unwrap();
        export.save_atomic(&weights).unwrap();
        let nomad = Trainer::new(config.clone(), TrainConfig::default(), Some(&weights)).unwrap();
        assert!(nomad.probe.is_none() && nomad.vars.iter().all(|(name, _)| !name.contains(PROBE_SUFFIX)));
        for (name, var) in &nomad.vars {
            let values: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            assert_eq!(values.as_slice(), export.f32(name).unwrap(), "{name}");
        }
        // Parameters asked for fresh keep their seeded initialization; the rest load.
        let fresh = TrainConfig { fresh: vec!["vision_encoder.goal_encoder".into()], ..Default::default() };
        let partly = Trainer::new(config.clone(), fresh, Some(&weights)).unwrap();
        let initial: BTreeMap<&String, &Vec<f32>> = trainer.vars.iter().map(|(n, _)| n).zip(&before).collect();
        for (name, var) in &partly.vars {
            let values: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            let expected = if name.starts_with("vision_encoder.goal_encoder") {
                initial[name].as_slice()
            } else {
                export.f32(name).unwrap()
            };
            assert_eq!(values.as_slice(), expected, "{name}");
        }
        let typo = TrainConfig { fresh: vec!["noise_pred".into(), "no_such_net".into()], ..Default::default() };
        assert!(
            matches!(Trainer::new(config.clone(), typo, Some(&weights)), Err(PlannerError::Weights(e)) if e.contains("no_such_net"))
        );
        let nothing_to_load = TrainConfig { fresh: vec!["noise_pred_net".into()], ..Default::default() };
        assert!(
            matches!(Trainer::new(config, nothing_to_load, None), Err(PlannerError::Weights(e)) if e.contains("--init"))
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[cfg(test)]
mod gradient_check {
    use super::*;

    /// Every parameter of the vision encoder (EfficientNets, compressions, transformer) against
    /// finite differences, through the distance head, one value per tensor.
    #[test]
    fn encoder_gradients_match_finite_differences() {
        let mut config = tests::tiny_for_checks();
        config.dropout = 0.0;
        config.efficientnet.drop_connect = 0.0;
        let trainer = Trainer::new(config.clone(), TrainConfig::default(), None).unwrap();
        let batch = Batch::random(&config, 2, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let loss = |t: &Trainer| {
            let enc = t.model.encode_t(&batch.context, &batch.goal, &[false, true], true).unwrap();
            t.model.distance(&enc).unwrap().sum_all().unwrap()
        };
        let grads = loss(&trainer).backward().unwrap();
        let mut report = Vec::new();
        for (name, var) in &trainer.vars {
            // The U-Net has its own check; the distance head is candle's Linear and ReLU, whose
            // kinks a finite difference can straddle.
            if !name.starts_with("vision_encoder") {
                continue;
            }
            let g = grads.get(var.as_tensor()).map(|g| g.flatten_all().unwrap().to_vec1::<f32>().unwrap());
            let original = var.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let i = original.len() / 2;
            let at = |delta: f32| {
                let mut v = original.clone();
                v[i] += delta;
                var.set(&Tensor::from_vec(v, var.shape(), &Device::Cpu).unwrap()).unwrap();
                f64::from(loss(&trainer).to_scalar::<f32>().unwrap())
            };
            let numeric = (at(1e-2) - at(-1e-2)) / 2e-2;
            var.set(&Tensor::from_vec(original.clone(), var.shape(), &Device::Cpu).unwrap()).unwrap();
            let analytic = g.map_or(0.0, |g| f64::from(g[i]));
            if (numeric - analytic).abs() > 0.05 * numeric.abs().max(analytic.abs()) + 2e-3 {
                report.push(format!("{name}[{i}]: backward {analytic:.5}, finite difference {numeric:.5}"));
            }
        }
        assert!(report.is_empty(), "{} mismatches:\n{}", report.len(), report.join("\n"));
    }
}
