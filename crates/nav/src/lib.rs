//! The navigation stack around the planner.

pub mod dataset;
pub mod expert;
pub mod pickle;

#[derive(Debug, thiserror::Error)]
pub enum NavError {
    #[error(transparent)]
    World(#[from] quadnav_world::WorldError),
    #[error(transparent)]
    Robot(#[from] quadnav_robots::RobotError),
    #[error(transparent)]
    Physics(#[from] quadnav_physics::PhysicsError),
    #[error("{0}")]
    Io(String),
    #[error("{0}")]
    Invalid(String),
}
