//! PPO with rsl_rl's defaults.

use quadnav_training_tools::Adam;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use rayon::prelude::*;

use crate::networks::{Activations, ActorCritic, ROWS_PER_BLOCK, entropy};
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
    workspace: Workspace,
}

/// One minibatch of transitions, row for row. Advantages must already be normalized.
pub struct Minibatch<'a> {
    pub actor_obs: &'a [f32],
    pub critic_obs: &'a [f32],
    pub actions: &'a [f32],
    pub old_log_probs: &'a [f32],
    pub old_values: &'a [f32],
    pub advantages: &'a [f32],
    pub returns: &'a [f32],
    pub old_means: &'a [f32],
    /// σ while collecting (one row).
    pub old_std: &'a [f32],
}

/// The PPO loss on one minibatch, its parts, and the KL between the old and new policies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Loss {
    pub total: f64,
    pub surrogate: f64,
    pub value: f64,
    pub entropy: f64,
    pub kl: f64,
}

/// What a minibatch's passes reuse, so the update allocates only once.
#[derive(Default)]
struct Workspace {
    blocks: Vec<BlockWorkspace>,
    /// The minibatch's rows gathered from the rollout.
    rows: [Vec<f32>; 8],
}

/// One block of rows' activations, output gradients and parameter gradient.
#[derive(Default)]
struct BlockWorkspace {
    actor: Activations,
    critic: Activations,
    d_mean: Vec<f32>,
    d_value: Vec<f32>,
    grads: Option<ActorCritic>,
}

/// A block's sums over its rows: the surrogate, the value loss, the KL and the gradient with
/// respect to σ.
struct BlockSums {
    surrogate: f64,
    value: f64,
    kl: f64,
    d_std: Vec<f64>,
}

/// What every block's loss reads: the current and the collecting σ, and the loss's constants.
struct LossTerms {
    std: Vec<f64>,
    old_std: Vec<f64>,
    log_norm: f64,
    clip: f64,
    value_coef: f64,
    /// 1 / the minibatch's rows: every block's gradient is already a share of the mean.
    inv_rows: f64,
}

/// Elements per parallel task when the blocks' gradients are added up.
const SUM_CHUNK: usize = 16_384;

/// Copies rows `idx` (each `width` wide) of `data` into `out`.
fn gather(out: &mut Vec<f32>, data: &[f32], width: usize, idx: &[usize]) {
    out.clear();
    for &i in idx {
        out.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
}

impl<'a> Minibatch<'a> {
    fn rows(&self) -> usize {
        self.old_log_probs.len()
    }

    /// Rows `r` of every field.
    fn block(&self, r: std::ops::Range<usize>) -> Minibatch<'a> {
        let n = self.rows();
        let cut = |data: &'a [f32]| {
            let width = data.len() / n;
            &data[r.start * width..r.end * width]
        };
        Minibatch {
            actor_obs: cut(self.actor_obs),
            critic_obs: cut(self.critic_obs),
            actions: cut(self.actions),
            old_log_probs: cut(self.old_log_probs),
            old_values: cut(self.old_values),
            advantages: cut(self.advantages),
            returns: cut(self.returns),
            old_means: cut(self.old_means),
            old_std: self.old_std,
        }
    }
}

/// One block's forward pass, loss sums and backward pass, on this core.
fn block_loss(policy: &ActorCritic, t: &LossTerms, mb: &Minibatch<'_>, ws: &mut BlockWorkspace) -> BlockSums {
    let (k, b) = (policy.actions(), mb.rows());
    let mean = policy.actor.forward_into(mb.actor_obs, b, &mut ws.actor);
    let values = policy.critic.forward_into(mb.critic_obs, b, &mut ws.critic);
    ws.d_mean.resize(b * k, 0.0);
    ws.d_value.resize(b, 0.0);
    let mut sums = BlockSums { surrogate: 0.0, value: 0.0, kl: 0.0, d_std: vec![0.0; k] };
    let std = &t.std;
    // The standardized action of the current row, one buffer for the block's rows.
    let mut z = vec![0.0f64; k];
    // Every row reads six arrays and writes two: an index is the plain way to walk them.
    #[allow(clippy::needless_range_loop)]
    for i in 0..b {
        let row = i * k..(i + 1) * k;
        let (a, mu, mu_old) = (&mb.actions[row.clone()], &mean[row.clone()], &mb.old_means[row]);
        for j in 0..k {
            z[j] = f64::from(a[j] - mu[j]) / std[j];
        }
        let log_prob = -0.5 * z.iter().map(|z| z * z).sum::<f64>() - t.log_norm;
        let ratio = (log_prob - f64::from(mb.old_log_probs[i])).exp();
        let adv = f64::from(mb.advantages[i]);
        let (unclipped, clipped) = (-adv * ratio, -adv * ratio.clamp(1.0 - t.clip, 1.0 + t.clip));
        sums.surrogate += unclipped.max(clipped);
        // Where the clipped term wins, the ratio lies outside the band and has no gradient.
        let d_log_prob = if unclipped >= clipped { -adv * ratio * t.inv_rows } else { 0.0 };
        for j in 0..k {
            ws.d_mean[i * k + j] = (d_log_prob * z[j] / std[j]) as f32;
            sums.d_std[j] += d_log_prob * (z[j] * z[j] - 1.0) / std[j];
        }

        let (v, v_old, ret) = (f64::from(values[i]), f64::from(mb.old_values[i]), f64::from(mb.returns[i]));
        let v_clipped = v_old + (v - v_old).clamp(-t.clip, t.clip);
        let (plain, clipped) = ((v - ret).powi(2), (v_clipped - ret).powi(2));
        sums.value += plain.max(clipped);
        let d_value = if plain >= clipped {
            2.0 * (v - ret)
        } else if (v - v_old).abs() < t.clip {
            2.0 * (v_clipped - ret)
        } else {
            0.0
        };
        ws.d_value[i] = (t.value_coef * d_value * t.inv_rows) as f32;

        // KL(old ‖ new) of diagonal Gaussians (no gradient).
        sums.kl += (0..k)
            .map(|j| {
                let d = f64::from(mu_old[j] - mu[j]);
                (std[j] / t.old_std[j]).ln() + (t.old_std[j].powi(2) + d * d) / (2.0 * std[j] * std[j]) - 0.5
            })
            .sum::<f64>();
    }
    let grads = ws.grads.get_or_insert_with(|| policy.zeros_like());
    policy.actor.backward(mb.actor_obs, &mut ws.actor, &ws.d_mean, &mut grads.actor);
    policy.critic.backward(mb.critic_obs, &mut ws.critic, &ws.d_value, &mut grads.critic);
    sums
}

impl Ppo {
    pub fn new(config: PpoConfig, policy: ActorCritic) -> Self {
        let learning_rate = config.learning_rate;
        Self { config, policy, adam: Adam::default(), learning_rate, workspace: Workspace::default() }
    }

    /// The loss on one minibatch and its gradient with respect to every parameter, written into
    /// `grads` (shaped by [`ActorCritic::zeros_like`]). Blocks of rows run in parallel; their
    /// sums are added in block order, so the result does not depend on the core count.
    pub fn loss_and_gradient(&mut self, mb: &Minibatch<'_>, grads: &mut ActorCritic) -> Loss {
        let Self { config: c, policy, workspace: ws, .. } = self;
        let (k, b) = (policy.actions(), mb.rows());
        let std_f32 = policy.std();
        let std: Vec<f64> = std_f32.iter().map(|s| f64::from(*s)).collect();
        let log_norm = std.iter().map(|s| s.ln()).sum::<f64>() + 0.5 * k as f64 * (2.0 * std::f64::consts::PI).ln();
        let terms = LossTerms {
            old_std: mb.old_std.iter().map(|s| f64::from(*s)).collect(),
            std,
            log_norm,
            clip: c.clip,
            value_coef: c.value_coef,
            inv_rows: 1.0 / b as f64,
        };
        ws.blocks.resize_with(b.div_ceil(ROWS_PER_BLOCK), BlockWorkspace::default);
        let policy: &ActorCritic = policy;
        let sums: Vec<BlockSums> = ws
            .blocks
            .par_iter_mut()
            .enumerate()
            .map(|(i, block)| {
                let rows = i * ROWS_PER_BLOCK..((i + 1) * ROWS_PER_BLOCK).min(b);
                block_loss(policy, &terms, &mb.block(rows), block)
            })
            .collect();
        let parts: Vec<_> =
            ws.blocks.iter().map(|b| b.grads.as_ref().expect("every block ran").named_params()).collect();
        for (k, (_, total)) in grads.named_params_mut().into_iter().enumerate() {
            total.par_chunks_mut(SUM_CHUNK).enumerate().for_each(|(c, total)| {
                total.iter_mut().for_each(|g| *g = 0.0);
                for part in &parts {
                    let part = &part[k].2[c * SUM_CHUNK..c * SUM_CHUNK + total.len()];
                    total.iter_mut().zip(part).for_each(|(g, p)| *g += p);
                }
            });
        }
        let ent = entropy(&std_f32);
        let slope = policy.std_slope();
        for (j, (grad, slope)) in grads.std_param.iter_mut().zip(slope).enumerate() {
            let d_std: f64 = sums.iter().map(|s| s.d_std[j]).sum();
            *grad = ((d_std - c.entropy_coef / terms.std[j]) * f64::from(slope)) as f32;
        }
        let mean_of = |f: fn(&BlockSums) -> f64| sums.iter().map(f).sum::<f64>() * terms.inv_rows;
        let (surrogate, value, kl) = (mean_of(|s| s.surrogate), mean_of(|s| s.value), mean_of(|s| s.kl));
        Loss { total: surrogate + c.value_coef * value - c.entropy_coef * ent, surrogate, value, entropy: ent, kl }
    }

    /// Epochs × minibatches of PPO on a filled rollout (advantages computed), shuffled by `rng`.
    pub fn update(&mut self, rollout: &Rollout, rng: &mut ChaCha8Rng) -> UpdateStats {
        let c = self.config.clone();
        let n = rollout.steps * rollout.envs;
        let mut advantages = rollout.advantages.clone();
        let mean = advantages.iter().map(|&a| f64::from(a)).sum::<f64>() / n as f64;
        let std =
            (advantages.iter().map(|&a| (f64::from(a) - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0).max(1.0)).sqrt();
        advantages.iter_mut().for_each(|a| *a = ((f64::from(*a) - mean) / (std + 1e-8)) as f32);
        let batch = n / c.minibatches.max(1);
        let mut indices: Vec<usize> = (0..n).collect();
        let mut grads = self.policy.zeros_like();
        let mut rows = std::mem::take(&mut self.workspace.rows);
        let mut stats = UpdateStats::default();
        let mut count = 0.0;
        for _ in 0..c.epochs {
            indices.shuffle(rng);
            for mb in indices.chunks(batch).filter(|mb| mb.len() == batch) {
                let (a, cr, k) = (rollout.actor_size, rollout.critic_size, rollout.action_size);
                let sources: [(&[f32], usize); 8] = [
                    (&rollout.actor_obs, a),
                    (&rollout.critic_obs, cr),
                    (&rollout.actions, k),
                    (&rollout.log_probs, 1),
                    (&rollout.values, 1),
                    (&advantages, 1),
                    (&rollout.returns, 1),
                    (&rollout.means, k),
                ];
                for (out, (data, width)) in rows.iter_mut().zip(sources) {
                    gather(out, data, width, mb);
                }
                let [actor_obs, critic_obs, actions, old_log_probs, old_values, advantages, returns, old_means] = &rows;
                let minibatch = Minibatch {
                    actor_obs,
                    critic_obs,
                    actions,
                    old_log_probs,
                    old_values,
                    advantages,
                    returns,
                    old_means,
                    old_std: &rollout.std,
                };
                let loss = self.loss_and_gradient(&minibatch, &mut grads);
                if c.schedule == "adaptive" && c.desired_kl > 0.0 {
                    if loss.kl > 2.0 * c.desired_kl {
                        self.learning_rate = (self.learning_rate / 1.5).max(1e-5);
                    } else if loss.kl < 0.5 * c.desired_kl && loss.kl > 0.0 {
                        self.learning_rate = (self.learning_rate * 1.5).min(1e-2);
                    }
                }
                let grad_slices: Vec<Option<&[f32]>> =
                    grads.named_params().into_iter().map(|(_, _, g)| Some(g)).collect();
                let mut params: Vec<&mut [f32]> = self.policy.named_params_mut().into_iter().map(|(_, p)| p).collect();
                let norm = self.adam.step_slices(&mut params, &grad_slices, self.learning_rate, c.max_grad_norm, 0.0);
                stats.surrogate_loss += loss.surrogate;
                stats.value_loss += loss.value;
                stats.entropy += loss.entropy;
                stats.kl += loss.kl;
                stats.grad_norm += norm;
                count += 1.0;
            }
        }
        self.workspace.rows = rows;
        let count: f64 = f64::max(count, 1.0);
        stats.surrogate_loss /= count;
        stats.value_loss /= count;
        stats.entropy /= count;
        stats.kl /= count;
        stats.grad_norm /= count;
        stats.learning_rate = self.learning_rate;
        let std = self.policy.std();
        stats.action_std = std.iter().map(|s| f64::from(*s)).sum::<f64>() / std.len() as f64;
        stats
    }
}
