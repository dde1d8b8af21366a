//! The cross-embodiment locomotion controller: the environment bound to the RL runner
//! ([`task`]), training runs and presets ([`train`]), evaluation ([`eval`]) and watching runs
//! ([`play`], [`video`]).

pub mod eval;
pub mod play;
pub mod plot;
pub mod task;
pub mod train;
pub mod video;

/// The files of a run folder: the resumable checkpoint, one metrics row per iteration, and the
/// configs the run started from.
pub const CHECKPOINT: &str = "checkpoint.safetensors";
pub const METRICS: &str = "metrics.csv";
pub const RUN_TOML: &str = "run.toml";

#[derive(Debug, thiserror::Error)]
pub enum LocoError {
    #[error(transparent)]
    Env(#[from] quadnav_env::EnvError),
    #[error(transparent)]
    EnvConfig(#[from] quadnav_env::config::ConfigError),
    #[error(transparent)]
    Rl(#[from] quadnav_rl::RlError),
    #[error(transparent)]
    Checkpoint(#[from] quadnav_training_tools::CheckpointError),
    #[error("cannot write {0}: {1}")]
    Io(String, String),
    #[error("{0}")]
    Invalid(String),
}
