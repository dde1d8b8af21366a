//! Training runs: presets, the loop with its progress bar, metrics CSV and checkpoints, and
//! resuming an interrupted run.

use std::path::{Path, PathBuf};

use quadnav_env::EnvConfig;
use quadnav_env::rewards::TERM_NAMES;
use quadnav_rl::{IterationLog, Runner, TrainConfig};
use quadnav_training_tools::{Checkpoint, MetricsCsv};

use crate::LocoError;
use crate::task::LocoTask;

/// A named pair of environment and training configs.
pub struct Preset {
    pub env: EnvConfig,
    pub train: TrainConfig,
}

/// `paper`: 4096 environments and 10,000 iterations with the paper's reward weights, for a
/// machine with many cores. `cpu`: what a 2-core machine can train in about two hours; see
/// docs/training.md for the choices and why.
pub fn preset(name: &str) -> Result<Preset, LocoError> {
    match name {
        "paper" => {
            let mut env = EnvConfig { num_envs: 4096, ..EnvConfig::default() };
            // Real joints are damped and rub (docs/robots.md: the Menagerie Go2 falls without).
            env.domain.joint_damping = [0.0, 1.5];
            env.domain.joint_friction = [0.0, 0.015];
            let train = TrainConfig { iterations: 10_000, checkpoint_every: 50, ..TrainConfig::default() };
            Ok(Preset { env, train })
        }
        "cpu" => {
            let mut env = EnvConfig { num_envs: 192, ..EnvConfig::default() };
            // docs/design.md §4's trap: standing must not pay, and an early fall must not pay either.
            // With the paper's weights a random policy pays 45 per second in penalties against
            // at most 4.5 for tracking, so falling at once is its best return; clipping negative
            // totals to zero (legged_gym) removes that, but then every total clips and only
            // "do not fall" is learned (two runs of 200 iterations: tracking never rose). So:
            // legged_gym's regularizers, no clipping, and an alive bonus that makes living
            // worth more than the fall penalty saves. The gait-clock terms stay available for
            // fine-tuning a walking policy.
            let r = &mut env.rewards;
            r.alive = 1.0;
            r.collision = -1.0;
            r.torques = -1e-5;
            r.action_rate = -0.01;
            r.action_smoothness = 0.0;
            r.swing_foot_force = 0.0;
            r.stance_foot_velocity = 0.0;
            r.feet_slide = 0.0;
            r.joint_deviation = -0.1;
            r.feet_air_time = 1.0;
            r.orientation = -1.0;
            let train = TrainConfig { iterations: 1500, checkpoint_every: 10, ..TrainConfig::default() };
            Ok(Preset { env, train })
        }
        "cpu-tune" => {
            // The second stage after `cpu`, started with --init-from: σ reset from ~1.05 to 0.5
            // and a smaller entropy bonus, so the mean action has to walk by itself (the
            // first stage's mean stood where its noise walked), and a learning rate that
            // starts where the adaptive schedule had settled instead of at 1e-3, which would
            // throw the pretrained policy away in the first steps.
            let Preset { env, mut train } = preset("cpu")?;
            train.iterations = 600;
            train.network.init_std = 0.5;
            train.ppo.entropy_coef = 0.0025;
            train.ppo.learning_rate = 1e-4;
            Ok(Preset { env, train })
        }
        other => Err(LocoError::Invalid(format!("unknown preset '{other}': expected cpu, cpu-tune or paper"))),
    }
}

pub struct TrainOptions {
    pub preset: String,
    pub env_config: Option<PathBuf>,
    pub envs: Option<usize>,
    pub iterations: Option<usize>,
    pub seed: Option<u64>,
    pub out: PathBuf,
    pub resume: bool,
    /// Start a new run from this checkpoint's policy and normalizers (see `Runner::init_from`).
    pub init_from: Option<PathBuf>,
    /// The initial action σ instead of the preset's (with `init_from`: the σ it restarts with).
    pub action_std: Option<f64>,
    pub progress: bool,
    /// The command line, recorded in every checkpoint.
    pub command: String,
}

pub use crate::{CHECKPOINT, METRICS, RUN_TOML};

fn episode_columns() -> Vec<String> {
    let mut c: Vec<String> =
        ["episode_return", "episode_seconds", "fell", "terrain_level", "vte_vx", "vte_vy", "vte_wz"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    c.extend(TERM_NAMES.iter().map(|t| format!("reward_{t}")));
    c
}

const UPDATE_COLUMNS: [&str; 13] = [
    "iteration",
    "samples",
    "samples_per_s",
    "collect_s",
    "update_s",
    "mean_reward",
    "value_loss",
    "surrogate_loss",
    "entropy",
    "kl",
    "learning_rate",
    "action_std",
    "grad_norm",
];

fn csv_row(log: &IterationLog, total_samples: usize) -> String {
    let u = &log.update;
    let mut fields: Vec<String> = vec![
        log.iteration.to_string(),
        total_samples.to_string(),
        format!("{:.1}", log.samples_per_s),
        format!("{:.3}", log.collect_s),
        format!("{:.3}", log.update_s),
        format!("{:.5}", log.mean_reward),
        format!("{:.5}", u.value_loss),
        format!("{:.5}", u.surrogate_loss),
        format!("{:.4}", u.entropy),
        format!("{:.5}", u.kl),
        format!("{:.3e}", u.learning_rate),
        format!("{:.4}", u.action_std),
        format!("{:.4}", u.grad_norm),
    ];
    for column in episode_columns() {
        fields
            .push(log.episodes.iter().find(|(k, _)| *k == column).map(|(_, v)| format!("{v:.5}")).unwrap_or_default());
    }
    fields.join(",")
}

/// The configs a new run starts from: the preset, the `--env-config` file over it, the flags
/// over both. Building the runner validates them, before anything is written.
fn new_run_configs(opts: &TrainOptions) -> Result<(EnvConfig, TrainConfig), LocoError> {
    let preset = preset(&opts.preset)?;
    let mut env = match &opts.env_config {
        Some(path) => EnvConfig::load_over(path, &preset.env)?,
        None => preset.env,
    };
    let mut train = preset.train;
    if let Some(n) = opts.envs {
        env.num_envs = n;
    }
    if let Some(n) = opts.iterations {
        train.iterations = n;
    }
    if let Some(seed) = opts.seed {
        env.seed = seed;
        train.seed = seed;
    }
    if let Some(std) = opts.action_std {
        if !(std > 0.0 && std.is_finite()) {
            return Err(LocoError::Invalid(format!("--action-std must be positive, got {std}")));
        }
        train.network.init_std = std;
    }
    Ok((env, train))
}

/// One document with [env], [env.rewards], …, [train], [train.ppo], … (and the checkpoint a
/// fine-tune starts from): what a run that stops before its first checkpoint resumes from.
fn run_toml(env: &EnvConfig, train: &TrainConfig, init_from: Option<&Path>) -> String {
    let mut run = toml::Table::new();
    if let Some(path) = init_from {
        run.insert("init_from".into(), path.display().to_string().into());
    }
    run.insert("env".into(), toml::Value::try_from(env).expect("the env config serializes"));
    run.insert("train".into(), toml::Value::try_from(train).expect("the train config serializes"));
    format!("# quadnav loco train\n{}", toml::to_string_pretty(&run).expect("tables serialize"))
}

fn read_run_toml(path: &Path) -> Result<(EnvConfig, TrainConfig, Option<PathBuf>), LocoError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| LocoError::Io(shown.clone(), e.to_string()))?;
    let bad = |e: String| LocoError::Invalid(format!("{shown}: {e}"));
    let run: toml::Table = toml::from_str(&text).map_err(|e| bad(e.message().to_string()))?;
    let section = |name: &str| run.get(name).ok_or_else(|| bad(format!("no [{name}] section")));
    let env = EnvConfig::from_toml(&toml::to_string(section("env")?).map_err(|e| bad(e.to_string()))?, &shown)?;
    let train: TrainConfig = section("train")?.clone().try_into().map_err(|e: toml::de::Error| bad(e.to_string()))?;
    let init_from = run.get("init_from").and_then(|v| v.as_str()).map(PathBuf::from);
    Ok((env, train, init_from))
}

/// A runner for a run starting at iteration 0 (a new run, or one resumed before its first checkpoint).
fn fresh_runner(env: EnvConfig, train: TrainConfig, init_from: Option<&Path>) -> Result<Runner<LocoTask>, LocoError> {
    // The checkpoint first: a bad one is refused before the body pool is built.
    let init = init_from.map(|path| Checkpoint::load(path).map(|c| (path, c))).transpose()?;
    let task = LocoTask::new(env.clone())?;
    task.env.warm_body_pool()?;
    let mut runner = match init {
        Some((path, checkpoint)) => {
            let mut runner = Runner::init_from(task, train, &checkpoint)?;
            runner.metadata.insert("init_from".into(), path.display().to_string());
            runner
        }
        None => Runner::new(task, train)?,
    };
    runner.metadata.insert("env_config".into(), env.to_toml());
    Ok(runner)
}

/// Runs (or resumes) training until the configured number of iterations, checkpointing every
/// `checkpoint_every` iterations and at the end. Returns the last iteration's log.
pub fn train(opts: &TrainOptions) -> Result<Option<IterationLog>, LocoError> {
    let checkpoint_path = opts.out.join(CHECKPOINT);
    let run_path = opts.out.join(RUN_TOML);
    let mut runner = if opts.resume {
        if opts.iterations == Some(0) {
            return Err(LocoError::Invalid("--iterations must be at least 1".into()));
        }
        let mut runner = if checkpoint_path.exists() {
            let checkpoint = Checkpoint::load(&checkpoint_path)?;
            let env_config = EnvConfig::from_toml(checkpoint.meta("env_config")?, "the checkpoint's env_config")?;
            let mut runner = Runner::resume(LocoTask::new(env_config.clone())?, &checkpoint)?;
            runner.metadata.insert("env_config".into(), env_config.to_toml());
            runner
        } else if run_path.exists() {
            // Stopped before its first checkpoint: the run starts again from its recorded
            // configs, which is exact, since every draw comes from the seed.
            let (env, train, init_from) = read_run_toml(&run_path)?;
            fresh_runner(env, train, init_from.as_deref())?
        } else {
            return Err(LocoError::Invalid(format!(
                "{} holds no run to resume (no {CHECKPOINT} nor {RUN_TOML})",
                opts.out.display()
            )));
        };
        if let Some(iterations) = opts.iterations {
            runner.config.iterations = iterations;
        }
        runner
    } else {
        if checkpoint_path.exists() || run_path.exists() {
            return Err(LocoError::Invalid(format!(
                "{} already holds a run; pass --resume to continue it or choose another --out",
                opts.out.display()
            )));
        }
        let (env, train) = new_run_configs(opts)?;
        let init_from = opts.init_from.as_deref();
        let runner = fresh_runner(env.clone(), train.clone(), init_from)?;
        std::fs::create_dir_all(&opts.out).map_err(|e| LocoError::Io(opts.out.display().to_string(), e.to_string()))?;
        std::fs::write(&run_path, run_toml(&env, &train, init_from))
            .map_err(|e| LocoError::Io(run_path.display().to_string(), e.to_string()))?;
        runner
    };
    runner.metadata.insert("command".into(), opts.command.clone());
    runner.metadata.insert("git_commit".into(), quadnav_training_tools::git_commit());
    runner.metadata.insert("seed".into(), runner.config.seed.to_string());

    let metrics_path = opts.out.join(METRICS);
    let mut header: Vec<String> = UPDATE_COLUMNS.iter().map(|s| s.to_string()).collect();
    header.extend(episode_columns());
    let metrics_error = |e: std::io::Error| LocoError::Io(metrics_path.display().to_string(), e.to_string());
    let mut metrics = MetricsCsv::open(&metrics_path, &header.join(","), opts.resume.then_some(runner.iteration))
        .map_err(metrics_error)?;

    let total = runner.config.iterations;
    let bar = if opts.progress { indicatif::ProgressBar::new(total as u64) } else { indicatif::ProgressBar::hidden() };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} it | {msg} | {elapsed} elapsed, {eta} left")
            .expect("a valid template"),
    );
    bar.set_position(runner.iteration as u64);
    let samples_per_iteration = runner.env.env.num_envs() * runner.config.ppo.steps_per_env;
    let mut last = None;
    while runner.iteration < total {
        let log = runner.iterate()?;
        let total_samples = log.iteration * samples_per_iteration;
        metrics.row(&csv_row(&log, total_samples)).map_err(metrics_error)?;
        let metric = |name: &str| log.episodes.iter().find(|(k, _)| k == name).map(|(_, v)| *v).unwrap_or(f64::NAN);
        bar.set_message(format!(
            "{:.0} samples/s | return {:.2} | vx err {:.2} m/s | fell {:.0}% | level {:.2}",
            log.samples_per_s,
            metric("episode_return"),
            metric("vte_vx"),
            100.0 * metric("fell"),
            runner.env.env.mean_level()
        ));
        bar.set_position(log.iteration as u64);
        if log.iteration % runner.config.checkpoint_every.max(1) == 0 || log.iteration == total {
            metrics.flush().ok();
            save(&runner, &checkpoint_path)?;
            if let Err(e) = crate::plot::learning_curve(&opts.out) {
                bar.println(format!("warning: no learning curve: {e}"));
            }
        }
        last = Some(log);
    }
    bar.finish();
    Ok(last)
}

fn save(runner: &Runner<LocoTask>, path: &Path) -> Result<(), LocoError> {
    runner.checkpoint()?.save_atomic(path).map_err(|e| LocoError::Io(path.display().to_string(), e.to_string()))
}

/// Writes a policy-only copy of a checkpoint (no optimizer moments, no environment state): what
/// ships and what inference loads.
pub fn export_policy(checkpoint: &Path, out: &Path) -> Result<(), LocoError> {
    let mut c = Checkpoint::load(checkpoint)?;
    c.arrays.retain(|name, _| !name.starts_with("adam.") && name != "env.snapshot");
    c.save_atomic(out).map_err(|e| LocoError::Io(out.display().to_string(), e.to_string()))
}
