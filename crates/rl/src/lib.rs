//! Reinforcement learning as plain as rsl_rl, on plain buffers and faer's matrix products:
//! [`networks`] (actor, critic, Gaussian head), [`storage`] (rollouts, GAE), [`ppo`] (the
//! algorithm), [`runner`] (the training loop, checkpoints, exact resume) and [`Policy`]
//! (inference from a checkpoint). Adam and the checkpoint file format come from
//! `quadnav-training-tools`, which the planner's training shares.

pub mod networks;
pub mod normalizer;
pub mod ppo;
pub mod runner;
pub mod storage;

pub use networks::{ActorCritic, NetworkConfig};
pub use normalizer::Normalizer;
pub use ppo::{Ppo, PpoConfig, UpdateStats};
use quadnav_training_tools::{Checkpoint, CheckpointError};
pub use runner::{IterationLog, Runner, TrainConfig};

/// Written into every checkpoint; a file without it is not a quadnav policy.
pub const FORMAT: &str = "quadnav-policy-1";

#[derive(Debug, thiserror::Error)]
pub enum RlError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("environment: {0}")]
    Env(String),
    #[error("training config: {0}")]
    Config(String),
}

/// What the runner needs from a batch of environments.
pub trait Environment {
    fn num_envs(&self) -> usize;
    fn actor_size(&self) -> usize;
    fn critic_size(&self) -> usize;
    fn action_size(&self) -> usize;
    /// Current observations, `num_envs` rows each.
    fn actor_obs(&self) -> &[f32];
    fn critic_obs(&self) -> &[f32];
    /// Steps every environment; ended episodes restart by themselves.
    fn step(&mut self, actions: &[f32]) -> Result<(), String>;
    fn rewards(&self) -> &[f32];
    /// Episodes that ended in a way the value must not bootstrap over (a fall).
    fn terminated(&self) -> &[bool];
    /// Episodes cut short (time limit): their value is bootstrapped.
    fn truncated(&self) -> &[bool];
    /// (name, value, weight) for each quantity to log from the last step's ended episodes.
    fn take_episode_metrics(&mut self) -> Vec<(String, f64, f64)>;
    /// Everything a checkpoint must agree with to drive this environment, as JSON.
    fn layout(&self) -> serde_json::Value;
    /// The environments' complete state, for exact resume.
    fn snapshot(&self) -> Result<Vec<u8>, String>;
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String>;
}

/// Refuses a file that is not a quadnav policy checkpoint.
pub fn check_format(checkpoint: &Checkpoint) -> Result<(), CheckpointError> {
    if checkpoint.meta("format").ok() != Some(FORMAT) {
        return Err(CheckpointError::Mismatch(format!("not a quadnav policy checkpoint (no '{FORMAT}' format tag)")));
    }
    Ok(())
}

/// Refuses a checkpoint made for another observation or action layout.
pub fn check_layout(checkpoint: &Checkpoint, layout: &serde_json::Value) -> Result<(), CheckpointError> {
    check_format(checkpoint)?;
    let saved: serde_json::Value = serde_json::from_str(checkpoint.meta("layout")?)
        .map_err(|e| CheckpointError::Mismatch(format!("unreadable layout in checkpoint: {e}")))?;
    if &saved != layout {
        let differs: Vec<String> = match (saved.as_object(), layout.as_object()) {
            (Some(a), Some(b)) => a.keys().chain(b.keys()).filter(|k| a.get(*k) != b.get(*k)).cloned().collect(),
            _ => vec!["everything".into()],
        };
        let mut differs = differs;
        differs.dedup();
        return Err(CheckpointError::Mismatch(format!(
            "the checkpoint was trained for another observation layout ({} differ); refusing to run it",
            differs.join(", ")
        )));
    }
    Ok(())
}

/// The checkpoint's critic input size where `layout` differs from the checkpoint's only in a
/// larger critic input (new critic inputs appended after the old ones): a fine-tune that widens
/// the critic ([`Runner::init_from`]). `None` otherwise.
pub fn widened_critic(checkpoint: &Checkpoint, layout: &serde_json::Value) -> Option<usize> {
    let mut saved: serde_json::Value = serde_json::from_str(checkpoint.meta("layout").ok()?).ok()?;
    let (old, new) = (saved.get("critic_size")?.as_u64()?, layout.get("critic_size")?.as_u64()?);
    saved["critic_size"] = new.into();
    (old < new && &saved == layout).then_some(old as usize)
}

/// Loads the policy's parameters; with `critic_input_was`, the checkpoint's critic had that many
/// inputs, fewer than this one's, and the first layer's weights for the new inputs start at
/// zero, so that the widened critic computes the same values as the checkpoint's.
fn load_policy_params(
    policy: &mut ActorCritic,
    checkpoint: &Checkpoint,
    critic_input_was: Option<usize>,
) -> Result<(), CheckpointError> {
    let critic_input = policy.critic_input();
    for (name, param) in policy.named_params_mut() {
        let data = checkpoint.f32(&format!("policy.{name}"))?;
        if let Some(bad) = data.iter().find(|x| !x.is_finite()) {
            return Err(CheckpointError::Mismatch(format!(
                "policy.{name} holds a non-finite value ({bad}); refusing it"
            )));
        }
        if let (Some(old), "critic.0.weight") = (critic_input_was, name.as_str())
            && data.len() * critic_input == param.len() * old
        {
            for (row, saved) in param.chunks_mut(critic_input).zip(data.chunks(old)) {
                row[..old].copy_from_slice(saved);
                row[old..].fill(0.0);
            }
            continue;
        }
        if data.len() != param.len() {
            return Err(CheckpointError::Mismatch(format!(
                "policy.{name} has {} values, the network {}",
                data.len(),
                param.len()
            )));
        }
        param.copy_from_slice(data);
    }
    Ok(())
}

/// Refuses a normalizer of the wrong size, with a non-finite mean or a variance that is negative
/// or not finite.
fn check_normalizer(name: &str, norm: &Normalizer, size: usize) -> Result<(), CheckpointError> {
    if norm.mean.len() != size || norm.var.len() != size {
        return Err(CheckpointError::Mismatch(format!(
            "{name} has {} values, the network {size} inputs",
            norm.var.len()
        )));
    }
    if norm.mean.iter().any(|m| !m.is_finite()) || norm.var.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
        return Err(CheckpointError::Mismatch(format!(
            "{name} holds a non-finite mean or a negative or non-finite variance; refusing it"
        )));
    }
    Ok(())
}

/// A trained policy for inference: the actor and its observation normalizer, acting with the
/// mean action (no sampling).
pub struct Policy {
    pub network: ActorCritic,
    pub actor_norm: Normalizer,
    pub layout: serde_json::Value,
    pub metadata: std::collections::BTreeMap<String, String>,
}

impl Policy {
    /// Loads a checkpoint; with `expected_layout`, refuses one trained for another layout.
    pub fn load(path: &std::path::Path, expected_layout: Option<&serde_json::Value>) -> Result<Self, RlError> {
        let checkpoint = Checkpoint::load(path)?;
        if let Some(layout) = expected_layout {
            check_layout(&checkpoint, layout)?;
        } else if checkpoint.meta("format").ok() != Some(FORMAT) {
            return Err(
                CheckpointError::Format(path.display().to_string(), "no quadnav policy format tag".into()).into()
            );
        }
        let config: TrainConfig = serde_json::from_str(checkpoint.meta("config")?)
            .map_err(|e| CheckpointError::Mismatch(format!("bad config in checkpoint: {e}")))?;
        let layout: serde_json::Value = serde_json::from_str(checkpoint.meta("layout")?)
            .map_err(|e| CheckpointError::Mismatch(format!("unreadable layout: {e}")))?;
        let size = |key: &str| {
            layout[key]
                .as_u64()
                .map(|v| v as usize)
                .ok_or_else(|| CheckpointError::Mismatch(format!("layout has no {key}")))
        };
        let mut network = ActorCritic::new(
            &config.network,
            size("actor_size")?,
            size("critic_size")?,
            size("action_size")?,
            config.seed,
        );
        load_policy_params(&mut network, &checkpoint, None)?;
        let mut actor_norm = Normalizer::new(network.actor_input());
        actor_norm.mean = checkpoint.f64("actor_norm.mean")?.to_vec();
        actor_norm.var = checkpoint.f64("actor_norm.var")?.to_vec();
        check_normalizer("actor_norm", &actor_norm, network.actor_input())?;
        Ok(Self { network, actor_norm, layout, metadata: checkpoint.metadata })
    }

    /// Mean actions for a batch of raw actor observations (rows of `actor_input`).
    pub fn act(&self, actor_obs: &[f32]) -> Vec<f32> {
        let mut obs = actor_obs.to_vec();
        self.actor_norm.apply(&mut obs);
        let rows = obs.len() / self.network.actor_input();
        self.network.action_mean(&obs, rows)
    }
}
