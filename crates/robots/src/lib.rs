//! Quadrupeds for quadnav.
//!
//! - [`Morphology`]: paper Table 1a's parameters, sampled from a seed and validated;
//! - [`builder`]: a morphology as MJCF text;
//! - [`presets`]: the Unitree Go2 and A1 as morphologies;
//! - [`external`]: any 12-joint quadruped from an MJCF or URDF file;
//! - [`Robot`]: what all of them have in common, read from the compiled model, in the
//!   canonical joint order (FL, FR, RL, RR × hip, thigh, calf);
//! - [`RobotSim`]: a robot in a world, driven by quadnav's own PD.

pub mod builder;
pub mod canonical;
pub mod external;
pub mod morphology;
pub mod presets;
pub mod robot;
pub mod sim;
pub mod twin;

pub use canonical::{JointMap, KneeBend, PoseSource, canonical_joint};
pub use morphology::{Morphology, MorphologyError, RANGES};
pub use robot::{FLAT_GROUND, Foot, Origin, Robot, RobotError};
pub use sim::{RobotSim, StandReport, stand_test};
