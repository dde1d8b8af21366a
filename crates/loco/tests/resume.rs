//! Exact resume of the real training loop, environment included: a run interrupted anywhere and
//! continued with `--resume` ends bit for bit where the uninterrupted run ends.

use std::path::Path;

mod common;

use quadnav_loco::train::{CHECKPOINT, METRICS, TrainOptions, train};
use quadnav_training_tools::{Array, Checkpoint};

const ITERATIONS: usize = 25;

fn options(out: &Path, env_config: &Path, iterations: usize, resume: bool) -> TrainOptions {
    TrainOptions {
        env_config: Some(env_config.to_path_buf()),
        envs: Some(8),
        seed: Some(11),
        ..common::options(out, iterations, resume)
    }
}

/// Everything learned or carried by the run: parameters, Adam's moments, normalizers, the
/// environments' state, the learning rate and Adam's step.
fn state(dir: &Path) -> (Vec<(String, Array)>, Vec<String>) {
    let c = Checkpoint::load(&dir.join(CHECKPOINT)).unwrap();
    let meta = ["iteration", "learning_rate", "adam_step", "actor_norm.count", "critic_norm.count"]
        .iter()
        .map(|k| format!("{k}={}", c.meta(k).unwrap()))
        .collect();
    (c.arrays.into_iter().collect(), meta)
}

/// The metrics rows without the timing columns (samples per second, collection and update time).
fn metrics(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join(METRICS))
        .unwrap()
        .lines()
        .map(|row| row.split(',').enumerate().filter(|(i, _)| !(2..=4).contains(i)).map(|(_, f)| f).collect())
        .collect()
}

#[test]
fn a_run_interrupted_anywhere_resumes_bit_for_bit() {
    let root = std::env::temp_dir().join(format!("quadnav-exact-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).unwrap();
    // A small body pool keeps the run cheap; every other setting is the cpu preset's.
    let env_config = root.join("env.toml");
    std::fs::write(&env_config, "body_pool = 16\n").unwrap();

    let straight = root.join("straight");
    train(&options(&straight, &env_config, ITERATIONS, false)).unwrap();
    let expected = state(&straight);
    let expected_metrics = metrics(&straight);
    assert_eq!(expected_metrics.len(), 1 + ITERATIONS);

    // One run stopped at several points (after the first iteration, between checkpoints, on a
    // checkpoint, one before the end) and resumed each time.
    let dir = root.join("interrupted");
    train(&options(&dir, &env_config, 1, false)).unwrap();
    for stop in [7, 10, 24, ITERATIONS] {
        // A process killed while saving leaves its temporary file beside the checkpoint.
        std::fs::write(dir.join(format!("{CHECKPOINT}.tmp")), b"half a checkpoint").unwrap();
        let log = train(&options(&dir, &env_config, stop, true)).unwrap().unwrap();
        assert_eq!(log.iteration, stop);
    }
    let resumed = state(&dir);
    assert_eq!(resumed.1, expected.1, "learning rate, counters");
    assert_eq!(resumed.0.len(), expected.0.len());
    for ((name, a), (_, b)) in resumed.0.iter().zip(&expected.0) {
        assert!(a == b, "{name} differs from the uninterrupted run");
    }
    assert_eq!(metrics(&dir), expected_metrics, "the logged iterations");

    // Stopped before its first checkpoint: the run starts again from its run.toml.
    let early = root.join("early");
    train(&options(&early, &env_config, 1, false)).unwrap();
    std::fs::remove_file(early.join(CHECKPOINT)).unwrap();
    train(&options(&early, &env_config, ITERATIONS, true)).unwrap();
    assert_eq!(state(&early).1, expected.1);
    assert_eq!(metrics(&early), expected_metrics);
    std::fs::remove_dir_all(&root).ok();
}
