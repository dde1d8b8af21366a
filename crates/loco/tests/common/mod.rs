//! What the training tests share.

use quadnav_loco::train::TrainOptions;

/// A small `cpu` run of `iterations` in `out`: 4 environments, seed 3, no progress bar.
pub fn options(out: &std::path::Path, iterations: usize, resume: bool) -> TrainOptions {
    TrainOptions {
        preset: "cpu".into(),
        env_config: None,
        envs: Some(4),
        iterations: Some(iterations),
        seed: Some(3),
        out: out.to_path_buf(),
        resume,
        init_from: None,
        action_std: None,
        progress: false,
        command: "test".into(),
    }
}
