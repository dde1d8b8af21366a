//! The embodiment-agnostic visual planner: NoMaD in Rust, compatible with the authors' weights.

pub mod data;
pub mod depthwise;
pub mod efficientnet;
pub mod evaluate;
pub mod images;
pub mod init;
pub mod nomad;
pub mod norm;
pub mod plan;
pub mod scheduler;
pub mod train;
pub mod traj_data;
pub mod transformer;
pub mod unet;
pub mod verify;

pub use nomad::{Nomad, NomadConfig};

#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error("weights: {0}")]
    Weights(String),
    #[error("image: {0}")]
    Image(String),
    #[error("data: {0}")]
    Data(String),
    #[error("reference: {0}")]
    Reference(String),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
