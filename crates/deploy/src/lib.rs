//! Taking the locomotion policy to a robot, the way a robot-side program would run it:
//!
//! - [`export`]: the policy as ONNX (normalizer and actor, [`onnx`]) with `deploy.json`
//!   ([`description`]): joints in the policy's order with the file's names, directions,
//!   default pose, gains, limits, rates, the observation layout and the command ranges;
//! - [`Controller`]: the 50 Hz loop, readings and a command in, joint targets out, built from
//!   those two files alone;
//! - [`sim2sim`]: the controller driving the robot's file in MuJoCo, without the training
//!   environment (`quadnav loco deploy`).
//!
//! docs/deploy.md describes the files and their use.

pub mod controller;
pub mod description;
pub mod export;
pub mod onnx;
pub mod sim2sim;

pub use controller::{Controller, Imu};
pub use description::DeployDescription;
pub use onnx::OnnxPolicy;

#[derive(Debug, thiserror::Error)]
pub enum DeployError {
    #[error("cannot read or write {0}: {1}")]
    Io(String, String),
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Rl(#[from] quadnav_rl::RlError),
    #[error(transparent)]
    Loco(#[from] quadnav_loco::LocoError),
    #[error(transparent)]
    Robot(#[from] quadnav_robots::RobotError),
    #[error(transparent)]
    Physics(#[from] quadnav_physics::PhysicsError),
}
