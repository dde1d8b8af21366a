//! One generator per layout family. `corridor` builds its plan directly (it is kept exactly as
//! the shipped planner saw it); the others describe a plan that `plan::realize` builds.

pub mod branching;
pub mod corridor;
pub mod hall;
pub mod ring;
pub mod wings;
