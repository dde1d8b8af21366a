//! PPO with rsl_rl's defaults.

use candle_core::{Device, Result, Tensor};
use quadnav_training_tools::Adam;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::networks::{ActorCritic, entropy, log_prob};
use crate::storage::Rollout;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    pub clip: f64,
    pub entropy_coef: f64,
    pub value_coef: f64,
    pub epochs: usize,
    pub minibatches: usize,
    pub learning_rate: f64,
    /// `adaptive` (rsl_rl's KL schedule) or `fixed`.
    pub schedule: String,
    pub desired_kl: f64,
    pub gamma: f64,
    pub lambda: f64,
    pub max_grad_norm: f64,
    pub steps_per_env: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            clip: 0.2,
            entropy_coef: 0.01,
            value_coef: 1.0,
            epochs: 5,
            minibatches: 4,
            learning_rate: 1e-3,
            schedule: "adaptive".into(),
            desired_kl: 0.01,
            gamma: 0.99,
            lambda: 0.95,
            max_grad_norm: 1.0,
            steps_per_env: 24,
        }
    }
}

/// Means over one update.
#[derive(Clone, Debug, Default, Serialize)]
pub struct UpdateStats {
    pub value_loss: f64,
    pub surrogate_loss: f64,
    pub entropy: f64,
    pub kl: f64,
    pub learning_rate: f64,
    pub grad_norm: f64,
    pub action_std: f64,
}

pub struct Ppo {
    pub config: PpoConfig,
    pub policy: ActorCritic,
    pub adam: Adam,
    pub learning_rate: f64,
}

fn rows(data: &[f32], width: usize, idx: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        out.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
    out
}

/// A rows × cols CPU tensor.
pub(crate) fn matrix(data: Vec<f32>, rows: usize, cols: usize) -> Result<Tensor> {
    Tensor::from_vec(data, (rows, cols), &Device::Cpu)
}

fn vector(data: Vec<f32>) -> Result<Tensor> {
    let n = data.len();
    Tensor::from_vec(data, n, &Device::Cpu)
}

impl Ppo {
    pub fn new(config: PpoConfig, policy: ActorCritic) -> Self {
        let learning_rate = config.learning_rate;
        Self { config, policy, adam: Adam::default(), learning_rate }
    }

    /// The PPO loss on one minibatch, and the KL between the old and new policies on it.
    /// Advantages must already be normalized.
    #[allow(clippy::too_many_arguments)]
    pub fn minibatch_loss(
        &self,
        actor_obs: &Tensor,
        critic_obs: &Tensor,
        actions: &Tensor,
        old_log_probs: &Tensor,
        old_values: &Tensor,
        advantages: &Tensor,
        returns: &Tensor,
        old_means: &Tensor,
        old_std: &Tensor,
    ) -> Result<(Tensor, [f64; 4])> {
        let c = &self.config;
        let mean = self.policy.action_mean(actor_obs)?;
        let std = self.policy.std()?;
        let new_log_probs = log_prob(actions, &mean, &std)?;
        let ratio = (new_log_probs - old_log_probs)?.exp()?;
        let surrogate = (advantages.neg()? * &ratio)?;
        let clipped = (advantages.neg()? * ratio.clamp(1.0 - c.clip, 1.0 + c.clip)?)?;
        let surrogate_loss = surrogate.maximum(&clipped)?.mean_all()?;

        let values = self.policy.value(critic_obs)?;
        let clipped_values = (old_values + (&values - old_values)?.clamp(-c.clip, c.clip)?)?;
        let value_losses = (&values - returns)?.sqr()?;
        let clipped_losses = (clipped_values - returns)?.sqr()?;
        let value_loss = value_losses.maximum(&clipped_losses)?.mean_all()?;

        let ent = entropy(&std)?;
        let loss = ((&surrogate_loss + (&value_loss * c.value_coef)?)? - (&ent * c.entropy_coef)?)?;

        // KL(old ‖ new) of diagonal Gaussians, averaged over the minibatch (no gradient).
        let (mean, std) = (mean.detach(), std.detach());
        let ratio_std = std.broadcast_div(old_std)?;
        let kl_terms = (ratio_std.log()?.broadcast_add(
            &(old_std.sqr()?.broadcast_add(&(old_means - &mean)?.sqr()?)?.broadcast_div(&(std.sqr()? * 2.0)?)?),
        )? - 0.5)?;
        let kl = kl_terms.sum(1)?.mean_all()?.to_scalar::<f32>()? as f64;
        let stats = [
            surrogate_loss.to_scalar::<f32>()? as f64,
            value_loss.to_scalar::<f32>()? as f64,
            ent.to_scalar::<f32>()? as f64,
            kl,
        ];
        Ok((loss, stats))
    }

    /// Epochs × minibatches of PPO on a filled rollout (advantages computed), shuffled by `rng`.
    pub fn update(&mut self, rollout: &Rollout, rng: &mut ChaCha8Rng) -> Result<UpdateStats> {
        let c = self.config.clone();
        let n = rollout.steps * rollout.envs;
        let mut advantages = rollout.advantages.clone();
        let mean = advantages.iter().map(|&a| f64::from(a)).sum::<f64>() / n as f64;
        let std =
            (advantages.iter().map(|&a| (f64::from(a) - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0).max(1.0)).sqrt();
        advantages.iter_mut().for_each(|a| *a = ((f64::from(*a) - mean) / (std + 1e-8)) as f32);
        let old_std = Tensor::from_vec(rollout.std.clone(), rollout.action_size, &Device::Cpu)?;
        let vars = self.policy.named_vars();
        let batch = n / c.minibatches.max(1);
        let mut indices: Vec<usize> = (0..n).collect();
        let mut stats = UpdateStats::default();
        let mut count = 0.0;
        for _ in 0..c.epochs {
            indices.shuffle(rng);
            for mb in indices.chunks(batch).filter(|mb| mb.len() == batch) {
                let (a, cr, k) = (rollout.actor_size, rollout.critic_size, rollout.action_size);
                let (loss, [surrogate, value, ent, kl]) = self.minibatch_loss(
                    &matrix(rows(&rollout.actor_obs, a, mb), batch, a)?,
                    &matrix(rows(&rollout.critic_obs, cr, mb), batch, cr)?,
                    &matrix(rows(&rollout.actions, k, mb), batch, k)?,
                    &vector(rows(&rollout.log_probs, 1, mb))?,
                    &vector(rows(&rollout.values, 1, mb))?,
                    &vector(rows(&advantages, 1, mb))?,
                    &vector(rows(&rollout.returns, 1, mb))?,
                    &matrix(rows(&rollout.means, k, mb), batch, k)?,
                    &old_std,
                )?;
                if c.schedule == "adaptive" && c.desired_kl > 0.0 {
                    if kl > 2.0 * c.desired_kl {
                        self.learning_rate = (self.learning_rate / 1.5).max(1e-5);
                    } else if kl < 0.5 * c.desired_kl && kl > 0.0 {
                        self.learning_rate = (self.learning_rate * 1.5).min(1e-2);
                    }
                }
                let grads = loss.backward()?;
                let norm = self.adam.step(&vars, &grads, self.learning_rate, c.max_grad_norm)?;
                stats.surrogate_loss += surrogate;
                stats.value_loss += value;
                stats.entropy += ent;
                stats.kl += kl;
                stats.grad_norm += norm;
                count += 1.0;
            }
        }
        let count: f64 = f64::max(count, 1.0);
        stats.surrogate_loss /= count;
        stats.value_loss /= count;
        stats.entropy /= count;
        stats.kl /= count;
        stats.grad_norm /= count;
        stats.learning_rate = self.learning_rate;
        stats.action_std = self.policy.std()?.mean_all()?.to_scalar::<f32>()? as f64;
        Ok(stats)
    }
}
