//! What both learners' training loops share, so that neither depends on the other: the
//! [`Adam`] step with moments a run saves ([`adam`]), [`Checkpoint`] files ([`checkpoint`]), a
//! run folder's metrics CSV and provenance ([`metrics`]) and a vectorizing exponential
//! ([`fast_math`]).

pub mod adam;
pub mod checkpoint;
pub mod fast_math;
pub mod metrics;

pub use adam::Adam;
pub use checkpoint::{Array, Checkpoint, CheckpointError};
pub use metrics::{MetricsCsv, git_commit};
