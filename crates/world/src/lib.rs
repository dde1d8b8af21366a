//! The indoor world the navigation stack runs in: a procedural hospital-like building, its
//! occupancy grid and map, and the robot's camera, depth scan and collision accounting in it;
//! or a user's own scene read into the same building.

pub mod decor;
pub mod layout;
pub mod map;
pub mod mjcf;
pub mod occupancy;
pub mod scene;
pub mod sensors;
pub mod user_scene;

pub use decor::Views;
pub use layout::{Building, BuildingConfig, Family};
pub use occupancy::OccupancyGrid;
pub use scene::{Scene, WorldError};
