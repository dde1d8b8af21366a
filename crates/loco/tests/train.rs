//! A training run end to end: train, interrupt, resume, export, evaluate, and refuse a policy
//! whose observation layout does not match.

use quadnav_env::{EnvConfig, VecEnv};
use quadnav_loco::eval::evaluate;
use quadnav_loco::task::layout;
use quadnav_loco::train::{CHECKPOINT, METRICS, TrainOptions, export_policy, train};
use quadnav_rl::Policy;

mod common;
use common::options;

#[test]
fn train_resume_export_and_evaluate() {
    let out = std::env::temp_dir().join(format!("quadnav-loco-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let log = train(&options(&out, 2, false)).unwrap().unwrap();
    assert_eq!(log.iteration, 2);
    assert!(out.join(CHECKPOINT).exists());
    let err = train(&options(&out, 2, false)).err().unwrap().to_string();
    assert!(err.contains("--resume"), "{err}");
    // An interrupted run may have logged iterations after its last checkpoint.
    let mut csv = std::fs::read_to_string(out.join(METRICS)).unwrap();
    csv += "3,stale row\n";
    std::fs::write(out.join(METRICS), csv).unwrap();
    let log = train(&options(&out, 3, true)).unwrap().unwrap();
    assert_eq!(log.iteration, 3, "resumed at 2, ran one more");
    let rows = std::fs::read_to_string(out.join(METRICS)).unwrap().lines().count();
    assert_eq!(rows, 1 + 3, "header and one row per iteration, across the resume");
    assert!(!std::fs::read_to_string(out.join(METRICS)).unwrap().contains("stale"));

    let tuned_out = out.join("tuned");
    let stage = out.join("stage.toml");
    std::fs::write(&stage, "[rewards]\nfall = -1000.0\n").unwrap();
    let tuned = TrainOptions {
        preset: "cpu-tune".into(),
        env_config: Some(stage),
        iterations: Some(1),
        out: tuned_out.clone(),
        init_from: Some(out.join(CHECKPOINT)),
        ..options(&out, 1, false)
    };
    let log = train(&tuned).unwrap().unwrap();
    let run: toml::Table = toml::from_str(&std::fs::read_to_string(tuned_out.join("run.toml")).unwrap()).unwrap();
    let recorded = EnvConfig::from_toml(&toml::to_string(&run["env"]).unwrap(), "run.toml").unwrap();
    assert_eq!(recorded.rewards.fall, -1000.0, "the stage file's change");
    assert_eq!(recorded.rewards.alive, 1.0, "the preset's settings under it");
    assert_eq!(recorded.num_envs, 4, "--envs over both");
    assert_eq!(log.iteration, 1, "a fine-tune counts its own iterations");
    assert!((log.update.action_std - 0.5).abs() < 0.01, "σ restarts at cpu-tune's 0.5: {}", log.update.action_std);
    assert!(Policy::load(&tuned_out.join(CHECKPOINT), None).unwrap().metadata["init_from"].ends_with(CHECKPOINT));

    let policy = out.join("policy.safetensors");
    export_policy(&out.join(CHECKPOINT), &policy).unwrap();
    let full = std::fs::metadata(out.join(CHECKPOINT)).unwrap().len();
    let exported = std::fs::metadata(&policy).unwrap().len();
    assert!(exported < full / 2, "the policy alone is smaller: {exported} vs {full}");
    let loaded = Policy::load(&policy, None).unwrap();
    assert!(loaded.metadata["git_commit"].len() >= 7);
    assert_eq!(loaded.metadata["seed"], "3");

    let result = evaluate(&policy, "go2", "flat", 2, 7).unwrap();
    assert_eq!(result.episodes, 2);
    assert!((0.0..=1.0).contains(&result.success_rate));
    assert!(result.vte.vx.is_finite());

    let other =
        VecEnv::new(EnvConfig { num_envs: 1, history: 3, robots: "go2".into(), ..EnvConfig::default() }).unwrap();
    let err = Policy::load(&policy, Some(&layout(&other))).err().unwrap().to_string();
    assert!(err.contains("another observation layout") && err.contains("history"), "{err}");
    std::fs::remove_dir_all(&out).ok();
}
