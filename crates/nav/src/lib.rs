//! The navigation stack around the planner.

pub mod controller;
pub mod dataset;
pub mod episode;
pub mod evaluate;
pub mod expert;
pub mod journal;
pub mod point_robot;
pub mod recorded;
pub mod topological;
pub mod walker;

#[derive(Debug, thiserror::Error)]
pub enum NavError {
    #[error(transparent)]
    World(#[from] quadnav_world::WorldError),
    #[error(transparent)]
    Robot(#[from] quadnav_robots::RobotError),
    #[error(transparent)]
    Physics(#[from] quadnav_physics::PhysicsError),
    #[error(transparent)]
    Loco(#[from] quadnav_loco::LocoError),
    #[error(transparent)]
    Env(#[from] quadnav_env::EnvError),
    #[error(transparent)]
    Rl(#[from] quadnav_rl::RlError),
    #[error("{0}")]
    Io(String),
    #[error("{0}")]
    Invalid(String),
}

/// A square grid of `cells` × `cells` at 0.1 m with a wall in column `wall` over `rows` (tests).
#[cfg(test)]
pub(crate) fn walled_grid(cells: usize, wall: usize, rows: std::ops::Range<usize>) -> quadnav_world::OccupancyGrid {
    let mut grid = quadnav_world::OccupancyGrid {
        resolution: 0.1,
        origin: [0.0, 0.0],
        cols: cells,
        rows: cells,
        occupied: vec![false; cells * cells],
    };
    for r in rows {
        grid.occupied[r * cells + wall] = true;
    }
    grid
}
