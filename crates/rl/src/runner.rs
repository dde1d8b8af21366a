//! The training loop: collect a rollout, update, log, checkpoint; and resuming from a
//! checkpoint exactly where the run stopped.

use std::collections::BTreeMap;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::networks::{ActorCritic, NetworkConfig};
use crate::normalizer::Normalizer;
use crate::ppo::{Ppo, PpoConfig, UpdateStats};
use crate::storage::Rollout;
use crate::{Environment, RlError};
use quadnav_training_tools::{Adam, Array, Checkpoint, CheckpointError};

/// Everything that defines a training run; saved in every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub iterations: usize,
    pub checkpoint_every: usize,
    pub seed: u64,
    pub ppo: PpoConfig,
    pub network: NetworkConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 1000,
            checkpoint_every: 50,
            seed: 1,
            ppo: PpoConfig::default(),
            network: NetworkConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Refuses settings no run can use, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.seed > i64::MAX as u64 {
            return Err(format!("seed must be at most {}, got {}", i64::MAX, self.seed));
        }
        let p = &self.ppo;
        let positive = [
            ("ppo.clip", p.clip),
            ("ppo.learning_rate", p.learning_rate),
            ("ppo.desired_kl", p.desired_kl),
            ("ppo.max_grad_norm", p.max_grad_norm),
            ("network.init_std", self.network.init_std),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, got {v}"));
            }
        }
        for (name, v) in [("ppo.entropy_coef", p.entropy_coef), ("ppo.value_coef", p.value_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a non-negative number, got {v}"));
            }
        }
        for (name, v) in [("ppo.gamma", p.gamma), ("ppo.lambda", p.lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} must be in [0, 1], got {v}"));
            }
        }
        let counts = [
            ("iterations", self.iterations, 100_000_000),
            ("checkpoint_every", self.checkpoint_every, 100_000_000),
            ("ppo.epochs", p.epochs, 1000),
            ("ppo.minibatches", p.minibatches, 100_000),
            ("ppo.steps_per_env", p.steps_per_env, 100_000),
        ];
        for (name, v, max) in counts {
            if !(1..=max).contains(&v) {
                return Err(format!("{name} must be between 1 and {max}, got {v}"));
            }
        }
        if !matches!(p.schedule.as_str(), "adaptive" | "fixed") {
            return Err(format!("ppo.schedule must be adaptive or fixed, got '{}'", p.schedule));
        }
        Ok(())
    }
}

/// One iteration's numbers, for the progress bar and the metrics CSV.
#[derive(Clone, Debug, Serialize)]
pub struct IterationLog {
    pub iteration: usize,
    pub samples: usize,
    pub samples_per_s: f64,
    pub collect_s: f64,
    pub update_s: f64,
    pub mean_reward: f64,
    pub update: UpdateStats,
    /// The environment's means over episodes that ended in this iteration.
    pub episodes: Vec<(String, f64)>,
}

pub struct Runner<E: Environment> {
    pub env: E,
    pub ppo: Ppo,
    pub actor_norm: Normalizer,
    pub critic_norm: Normalizer,
    pub config: TrainConfig,
    /// Iterations completed.
    pub iteration: usize,
    /// Extra metadata written into every checkpoint (the command, the git commit, …).
    pub metadata: BTreeMap<String, String>,
    rollout: Rollout,
}

/// A seeded generator for iteration `i`: resuming at `i` draws what the straight run drew.
fn iteration_rng(seed: u64, i: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ (i as u64 + 1).wrapping_mul(0xA076_1D64_78BD_642F))
}

impl<E: Environment> Runner<E> {
    /// A new run; refuses a config no run can use (every way in, a new run, a fine-tune or a
    /// resume, comes through here).
    pub fn new(env: E, config: TrainConfig) -> Result<Self, RlError> {
        config.validate().map_err(RlError::Config)?;
        let (a, c, k) = (env.actor_size(), env.critic_size(), env.action_size());
        let policy = ActorCritic::new(&config.network, a, c, k, config.seed);
        let rollout = Rollout::new(config.ppo.steps_per_env, env.num_envs(), a, c, k);
        Ok(Self {
            ppo: Ppo::new(config.ppo.clone(), policy),
            actor_norm: Normalizer::new(a),
            critic_norm: Normalizer::new(c),
            config,
            iteration: 0,
            metadata: BTreeMap::new(),
            rollout,
            env,
        })
    }

    /// Collects one rollout and runs one PPO update.
    pub fn iterate(&mut self) -> Result<IterationLog, RlError> {
        let started = Instant::now();
        let mut rng = iteration_rng(self.config.seed, self.iteration);
        let (n, k) = (self.env.num_envs(), self.env.action_size());
        let gamma = self.config.ppo.gamma;
        let std: Vec<f32> = self.ppo.policy.std();
        let log_std_sum: f64 = std.iter().map(|s| f64::from(*s).ln()).sum();
        let log_norm = 0.5 * k as f64 * (2.0 * std::f64::consts::PI).ln();
        self.rollout.clear();
        self.rollout.std.copy_from_slice(&std);
        let mut reward_sum = 0.0;
        let mut episodes: BTreeMap<String, (f64, f64)> = BTreeMap::new();
        while !self.rollout.is_full() {
            let mut actor = self.env.actor_obs().to_vec();
            let mut critic = self.env.critic_obs().to_vec();
            self.actor_norm.update(&actor);
            self.critic_norm.update(&critic);
            self.actor_norm.apply(&mut actor);
            self.critic_norm.apply(&mut critic);
            let mean = self.ppo.policy.action_mean(&actor, n);
            let values = self.ppo.policy.value(&critic, n);
            let mut actions = vec![0f32; n * k];
            let mut log_probs = vec![0f32; n];
            for i in 0..n {
                let mut quad = 0.0;
                for j in 0..k {
                    let eps: f64 = StandardNormal.sample(&mut rng);
                    actions[i * k + j] = mean[i * k + j] + std[j] * eps as f32;
                    quad += eps * eps;
                }
                log_probs[i] = (-0.5 * quad - log_std_sum - log_norm) as f32;
            }
            self.rollout.push_policy(&actor, &critic, &actions, &mean, &log_probs, &values);
            self.env.step(&actions).map_err(RlError::Env)?;
            reward_sum += self.env.rewards().iter().map(|r| f64::from(*r)).sum::<f64>();
            self.rollout.finish_step(self.env.rewards(), self.env.terminated(), self.env.truncated(), gamma);
            for (name, value, weight) in self.env.take_episode_metrics() {
                let e = episodes.entry(name).or_default();
                e.0 += value * weight;
                e.1 += weight;
            }
        }
        let mut critic = self.env.critic_obs().to_vec();
        self.critic_norm.apply(&mut critic);
        let last_values = self.ppo.policy.value(&critic, n);
        self.rollout.compute_returns(&last_values, gamma, self.config.ppo.lambda);
        let collect_s = started.elapsed().as_secs_f64();

        let update_started = Instant::now();
        let update = self.ppo.update(&self.rollout, &mut rng);
        let update_s = update_started.elapsed().as_secs_f64();
        self.iteration += 1;
        let samples = n * self.rollout.steps;
        Ok(IterationLog {
            iteration: self.iteration,
            samples,
            samples_per_s: samples as f64 / started.elapsed().as_secs_f64(),
            collect_s,
            update_s,
            mean_reward: reward_sum / samples as f64,
            update,
            episodes: episodes.into_iter().map(|(k, (s, w))| (k, s / w.max(1e-12))).collect(),
        })
    }

    /// The run's full state: parameters, optimizer moments, normalizers, the environment.
    pub fn checkpoint(&self) -> Result<Checkpoint, RlError> {
        let mut c = Checkpoint::default();
        for (k, (name, shape, data)) in self.ppo.policy.named_params().into_iter().enumerate() {
            c.arrays.insert(format!("policy.{name}"), Array::F32(shape.clone(), data.to_vec()));
            if let (Some(m), Some(v)) = (self.ppo.adam.m.get(k), self.ppo.adam.v.get(k)) {
                c.arrays.insert(format!("adam.m.{name}"), Array::F32(shape.clone(), m.clone()));
                c.arrays.insert(format!("adam.v.{name}"), Array::F32(shape, v.clone()));
            }
        }
        for (prefix, norm) in [("actor_norm", &self.actor_norm), ("critic_norm", &self.critic_norm)] {
            c.arrays.insert(format!("{prefix}.mean"), Array::F64(vec![norm.size()], norm.mean.clone()));
            c.arrays.insert(format!("{prefix}.var"), Array::F64(vec![norm.size()], norm.var.clone()));
            c.metadata.insert(format!("{prefix}.count"), norm.count.to_string());
        }
        c.arrays.insert("env.snapshot".into(), Array::Bytes(self.env.snapshot().map_err(RlError::Env)?));
        c.metadata.insert("format".into(), crate::FORMAT.into());
        c.metadata.insert("config".into(), serde_json::to_string(&self.config).expect("the config serializes"));
        c.metadata.insert("layout".into(), self.env.layout().to_string());
        c.metadata.insert("iteration".into(), self.iteration.to_string());
        c.metadata.insert("learning_rate".into(), format!("{:e}", self.ppo.learning_rate));
        c.metadata.insert("adam_step".into(), self.ppo.adam.step.to_string());
        for (k, v) in &self.metadata {
            c.metadata.insert(k.clone(), v.clone());
        }
        Ok(c)
    }

    /// Continues the run saved in `checkpoint` on `env`, whose layout must match; the
    /// environment's state is restored too, so the run goes on exactly as if never stopped.
    pub fn resume(env: E, checkpoint: &Checkpoint) -> Result<Self, RlError> {
        crate::check_layout(checkpoint, &env.layout())?;
        let config: TrainConfig = serde_json::from_str(checkpoint.meta("config")?)
            .map_err(|e| CheckpointError::Mismatch(format!("bad config in checkpoint: {e}")))?;
        let mut runner = Self::new(env, config)?;
        crate::load_policy_params(&mut runner.ppo.policy, checkpoint, None)?;
        let names: Vec<String> = runner.ppo.policy.named_params().into_iter().map(|(name, _, _)| name).collect();
        let moments = |kind: &str| -> Result<Vec<Vec<f32>>, CheckpointError> {
            names.iter().map(|name| checkpoint.f32(&format!("adam.{kind}.{name}")).map(<[f32]>::to_vec)).collect()
        };
        let parse = |key: &str| -> Result<f64, CheckpointError> {
            checkpoint.meta(key)?.parse::<f64>().map_err(|e| CheckpointError::Mismatch(format!("bad {key}: {e}")))
        };
        runner.ppo.adam = Adam { step: parse("adam_step")? as u64, m: moments("m")?, v: moments("v")? };
        runner.ppo.learning_rate = parse("learning_rate")?;
        runner.iteration = parse("iteration")? as usize;
        runner.load_normalizers(checkpoint, None)?;
        let snapshot = checkpoint
            .bytes("env.snapshot")
            .ok_or_else(|| CheckpointError::Mismatch("the checkpoint has no environment state".into()))?;
        runner.env.restore(snapshot).map_err(RlError::Env)?;
        Ok(runner)
    }

    /// Starts a new run on `env` from the policy and normalizers of another run's checkpoint (a
    /// fine-tune): fresh optimizer, environments and iteration count, and σ reset to the
    /// config's `init_std`, so a policy that learned to lean on its exploration noise has to
    /// produce the motion with its mean. Where `env`'s critic sees more than the checkpoint's
    /// (inputs appended, [`crate::widened_critic`]), the critic is widened: the new inputs' first
    /// layer weights start at zero and their normalizer at mean 0, variance 1, so the values
    /// start where the checkpoint's were.
    pub fn init_from(env: E, config: TrainConfig, checkpoint: &Checkpoint) -> Result<Self, RlError> {
        let widened = crate::widened_critic(checkpoint, &env.layout());
        match widened {
            None => crate::check_layout(checkpoint, &env.layout())?,
            Some(_) => crate::check_format(checkpoint)?,
        }
        let mut runner = Self::new(env, config)?;
        crate::load_policy_params(&mut runner.ppo.policy, checkpoint, widened)?;
        runner.ppo.policy.set_std(runner.config.network.init_std);
        runner.load_normalizers(checkpoint, widened)?;
        Ok(runner)
    }

    fn load_normalizers(
        &mut self,
        checkpoint: &Checkpoint,
        critic_input_was: Option<usize>,
    ) -> Result<(), CheckpointError> {
        let sizes = [self.env.actor_size(), self.env.critic_size()];
        for ((prefix, norm), size) in
            [("actor_norm", &mut self.actor_norm), ("critic_norm", &mut self.critic_norm)].into_iter().zip(sizes)
        {
            norm.mean = checkpoint.f64(&format!("{prefix}.mean"))?.to_vec();
            norm.var = checkpoint.f64(&format!("{prefix}.var"))?.to_vec();
            if prefix == "critic_norm" && critic_input_was == Some(norm.mean.len()) {
                norm.mean.resize(size, 0.0);
                norm.var.resize(size, 1.0);
            }
            let count = checkpoint.meta(&format!("{prefix}.count"))?;
            norm.count = count.parse().map_err(|e| CheckpointError::Mismatch(format!("bad {prefix}.count: {e}")))?;
            crate::check_normalizer(prefix, norm, size)?;
        }
        Ok(())
    }
}
