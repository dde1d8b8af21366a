//! `quadnav bench …`: speed measurements, written as JSON (to standard output unless `--json PATH`).

use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use quadnav_env::{EnvConfig, VecEnv};
use quadnav_robots::external::{load_text, resolve, sampled};
use quadnav_robots::{FLAT_GROUND, Robot, RobotSim};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Environment steps per second with random actions on the mixed curriculum (observations,
    /// rewards and resets included), against the raw physics of the same models.
    Env {
        /// Environments stepped side by side
        #[arg(long, default_value_t = 256, value_parser = crate::args::count(1, 65_536))]
        envs: usize,
        /// Steps timed
        #[arg(long, default_value_t = 200, value_parser = crate::args::count(1, 1_000_000))]
        steps: usize,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
        /// Where bodies come from, as in the environment config (`sampled`: a new body each episode)
        #[arg(long, default_value = "sampled")]
        robots: String,
    },
    /// PPO with the paper's networks: rollout and update samples per second, the update's
    /// GFLOP/s, and a 2048² matrix product's in the same run.
    Ppo {
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
        /// Environments simulated side by side
        #[arg(long, default_value_t = 256, value_parser = crate::args::count(1, 65_536))]
        envs: usize,
        /// Iterations timed, after one warm-up iteration
        #[arg(long, default_value_t = 3, value_parser = crate::args::count(1, 10_000))]
        iterations: usize,
    },
    /// One NoMaD plan (encoders, distance, 10 denoising steps for 8 samples) from 96 × 96 frames,
    /// from scratch and streaming (one new frame per plan, as in the navigation loop): medians
    /// over runs, and the two parts of a plan from scratch.
    Planner {
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
        /// NoMaD weights (the default: the reference weights in the test fixtures)
        #[arg(long, default_value = "crates/planner/tests/fixtures/nomad_weights_f16.safetensors")]
        weights: std::path::PathBuf,
        /// Timed runs of each measurement (the median is reported)
        #[arg(long, default_value_t = 10, value_parser = crate::args::count(1, 100_000))]
        runs: usize,
    },
    /// NoMaD training steps (forward, backward, AdamW, EMA) on random batches: samples per
    /// second for the authors' configuration (`full`) or the narrower one we train (`cpu`).
    PlannerTrain {
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
        /// `cpu` (the narrower configuration we train) or `full` (the authors')
        #[arg(long, default_value = "cpu")]
        config: String,
        /// Samples per batch
        #[arg(long, default_value_t = 32, value_parser = crate::args::count(1, 4096))]
        batch: usize,
        /// Steps timed (the median is reported), after one warm-up step
        #[arg(long, default_value_t = 5, value_parser = crate::args::count(1, 100_000))]
        steps: usize,
    },
    /// The robot's senses in the default building, on one core: a 96 × 96 170° fisheye frame
    /// (five 48-pixel pinhole renders resampled) and a 16 × 10 depth scan.
    Camera {
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
        /// Frames (and depth scans) timed (the median is reported)
        #[arg(long, default_value_t = 50, value_parser = crate::args::count(1, 100_000))]
        frames: usize,
        /// The building's views: plain or rich (textures, signs, posters, lighting, noise)
        #[arg(long, default_value_t = quadnav_world::Views::Plain)]
        views: quadnav_world::Views,
    },
    /// MuJoCo steps of 5 ms per second on one core, PD control on flat ground, for the Go2 and
    /// A1 presets, 32 sampled bodies and Menagerie's Go2 and A1 files.
    Physics {
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
        /// Steps timed per robot
        #[arg(long, default_value_t = 4000, value_parser = crate::args::count(4, 100_000_000))]
        steps: usize,
    },
}

/// Runs one measurement and writes its report.
pub fn run(command: BenchCommand) -> Result<()> {
    let (BenchCommand::Ppo { json, .. }
    | BenchCommand::Env { json, .. }
    | BenchCommand::Planner { json, .. }
    | BenchCommand::PlannerTrain { json, .. }
    | BenchCommand::Camera { json, .. }
    | BenchCommand::Physics { json, .. }) = &command;
    let json = json.clone();
    crate::args::check_dest(&json)?;
    let report = match command {
        BenchCommand::Ppo { envs, iterations, .. } => ppo(envs, iterations)?,
        BenchCommand::Env { envs, steps, robots, .. } => env(envs, steps, robots)?,
        BenchCommand::Planner { weights, runs, .. } => planner(&weights, runs)?,
        BenchCommand::PlannerTrain { config, batch, steps, .. } => planner_train(&config, batch, steps)?,
        BenchCommand::Camera { frames, views, .. } => camera(frames, views)?,
        BenchCommand::Physics { steps, .. } => physics(steps)?,
    };
    crate::write_json(&json, &report)
}

fn ppo(envs: usize, iterations: usize) -> Result<serde_json::Value> {
    let preset = quadnav_loco::train::preset("cpu")?;
    let task = quadnav_loco::task::LocoTask::new(EnvConfig { num_envs: envs, ..preset.env })?;
    task.env.warm_body_pool()?;
    let (a, c) = (task.env.layout.actor_size, task.env.layout.critic_size);
    let network = preset.train.network.clone();
    let epochs = preset.train.ppo.epochs;
    let mut runner = quadnav_rl::Runner::new(task, preset.train)?;
    runner.iterate()?; // warm-up: first allocations, first compiles
    let (mut samples, mut collect, mut update) = (0usize, 0.0, 0.0);
    for _ in 0..iterations {
        let log = runner.iterate()?;
        samples += log.samples;
        collect += log.collect_s;
        update += log.update_s;
    }
    let macs = |sizes: &[usize]| sizes.windows(2).map(|w| w[0] * w[1]).sum::<usize>() as f64;
    let mut actor = vec![a];
    actor.extend(&network.actor_hidden);
    actor.push(12);
    let mut critic = vec![c];
    critic.extend(&network.critic_hidden);
    critic.push(1);
    // Forward 2 FLOPs per multiply-add, backward twice the forward, for every epoch.
    let flops_per_sample = 6.0 * (macs(&actor) + macs(&critic)) * epochs as f64;
    let update_rate = samples as f64 / update;
    Ok(json!({
        "rollout_samples_per_s": (samples as f64 / collect).round(),
        "update_samples_per_s": update_rate.round(),
        "update_gflops": (update_rate * flops_per_sample / 1e9 * 10.0).round() / 10.0,
        "gemm_peak_gflops": (gemm_gflops()? * 10.0).round() / 10.0,
        "envs": envs,
        "samples_per_iteration": samples / iterations.max(1),
        "threads": rayon::current_num_threads(),
    }))
}

fn env(envs: usize, steps: usize, robots: String) -> Result<serde_json::Value> {
    let config = EnvConfig { num_envs: envs, robots, ..EnvConfig::default() };
    let mut env = VecEnv::new(config)?;
    let warm = Instant::now();
    env.warm_body_pool()?;
    let warm_seconds = warm.elapsed().as_secs_f64();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut actions = vec![0f32; envs * 12];
    // Interleaved, so that both rates are measured on the same robots in the same states.
    let (mut env_time, mut physics_time, mut resets) = (0.0, 0.0, 0);
    for _ in 0..steps {
        actions.iter_mut().for_each(|a| *a = rng.random_range(-1.0..1.0));
        let start = Instant::now();
        env.step(&actions)?;
        env_time += start.elapsed().as_secs_f64();
        resets += env.finished.len();
        let start = Instant::now();
        env.step_physics_only();
        physics_time += start.elapsed().as_secs_f64();
    }
    let env_rate = (envs * steps) as f64 / env_time;
    let physics_rate = (envs * steps) as f64 / physics_time;
    Ok(json!({
        "env_steps_per_s": env_rate.round(),
        "physics_ceiling_env_steps_per_s": physics_rate.round(),
        "ratio": (env_rate / physics_rate * 1000.0).round() / 1000.0,
        "envs": envs,
        "episodes_ended": resets,
        "body_pool_build_s": (warm_seconds * 100.0).round() / 100.0,
        "steps": steps,
        "threads": rayon::current_num_threads(),
    }))
}

fn planner(weights: &std::path::Path, runs: usize) -> Result<serde_json::Value> {
    let model = quadnav_planner::Nomad::load(weights)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let size = model.config.image_size as u32;
    let mut frame = || image::RgbImage::from_fn(size, size, |_, _| image::Rgb(rng.random::<[u8; 3]>()));
    let context: Vec<_> = (0..=model.config.context).map(|_| frame()).collect();
    let goal = frame();
    let obs = quadnav_planner::images::stack(&context, size as usize)?.unsqueeze(0)?;
    let goal_tensor = quadnav_planner::images::to_tensor(&goal, size as usize)?.unsqueeze(0)?;
    let samples = 8;
    let encoding = model.encode(&obs, &goal_tensor, &[false])?;
    let noisy = candle_core::Tensor::randn(0f32, 1.0, (samples, model.config.horizon, 2), &candle_core::Device::Cpu)?;
    let mut plan_rng = ChaCha8Rng::seed_from_u64(1);
    let plan_ms = median_ms(runs, || Ok(model.plan(&context, Some(&goal), samples, &mut plan_rng).map(|_| ())?))?;
    // As in the navigation loop: one new frame per plan, the older frames' tokens kept.
    let mut streaming = quadnav_planner::plan::StreamingPlanner::new(&model);
    let streaming_ms = median_ms(runs, || {
        streaming.push(&frame())?;
        Ok(streaming.plan(Some(&goal), samples, &mut plan_rng).map(|_| ())?)
    })?;
    let encode_ms = median_ms(runs, || Ok(model.encode(&obs, &goal_tensor, &[false]).map(|_| ())?))?;
    let draws: Vec<_> = (1..model.scheduler.steps()).map(|_| noisy.clone()).collect();
    let denoise_ms = median_ms(runs, || Ok(model.denoise_in_parallel(&encoding, &noisy, &draws).map(|_| ())?))?;
    let encoder_flops = model.encoder_flops();
    Ok(json!({
        "ms_per_plan": plan_ms,
        "ms_per_plan_streaming": streaming_ms,
        "ms_encoders": encode_ms,
        "encoder_gflop": (encoder_flops / 1e9 * 1000.0).round() / 1000.0,
        "encoders_gflops": (encoder_flops / (encode_ms / 1e3) / 1e9 * 10.0).round() / 10.0,
        "gemm_peak_gflops": (gemm_gflops()? * 10.0).round() / 10.0,
        "ms_denoising": denoise_ms,
        "samples": samples,
        "threads": rayon::current_num_threads(),
    }))
}

fn planner_train(config: &str, batch: usize, steps: usize) -> Result<serde_json::Value> {
    let model_config = crate::planner::model_config(config)?;
    let train = quadnav_planner::train::TrainConfig { batch_size: batch, ..Default::default() };
    let mut trainer = quadnav_planner::train::Trainer::new(model_config.clone(), train, None)?;
    let batch_data = quadnav_planner::data::Batch::random(&model_config, batch, &mut rand::rng())?;
    trainer.step(&batch_data)?;
    let ms = median_ms(steps, || Ok(trainer.step(&batch_data).map(|_| ())?))?;
    let samples_per_s = batch as f64 / ms * 1000.0;
    // The encoders' forward work per sample, three times over: the usual estimate of a forward
    // and a backward pass (the U-Net and the transformer left out).
    let encoder_flops = 3.0 * trainer.model.encoder_flops();
    Ok(json!({
        "config": config,
        "parameters": trainer.parameters(),
        "batch": batch,
        "ms_per_step": ms,
        "samples_per_s": (samples_per_s * 10.0).round() / 10.0,
        "encoders_gflops_estimated": (samples_per_s * encoder_flops / 1e9 * 10.0).round() / 10.0,
        "gemm_peak_gflops": (gemm_gflops()? * 10.0).round() / 10.0,
        "threads": rayon::current_num_threads(),
    }))
}

fn camera(frames: usize, views: quadnav_world::Views) -> Result<serde_json::Value> {
    let config = quadnav_world::BuildingConfig { views, ..Default::default() };
    let building = quadnav_world::Building::generate(0, config);
    let start = building.goals[0].clone();
    let mut scene = quadnav_world::Scene::new(building, &resolve("go2")?, Default::default())?;
    let mut camera = quadnav_world::sensors::Fisheye::paper(scene.robot.sim())?;
    let mut yaw = start.yaw;
    let fisheye_ms = median_ms(frames, || {
        yaw += 0.05;
        scene.view(&mut camera, start.pos, yaw)?;
        Ok(())
    })?;
    let depth_ms = median_ms(frames, || {
        let pose = scene.camera_pose();
        quadnav_world::sensors::depth_scan(scene.robot.sim_mut(), pose);
        Ok(())
    })?;
    Ok(json!({ "views": views, "fisheye_ms_per_frame": fisheye_ms, "depth_ms_per_scan": depth_ms, "threads": 1 }))
}

fn physics(steps: usize) -> Result<serde_json::Value> {
    let go2 = steps_per_second(&resolve("go2")?, steps)?;
    let a1 = steps_per_second(&resolve("a1")?, steps)?;
    let menagerie_go2 = steps_per_second(&load_text("menagerie_go2", crate::demo::MENAGERIE_GO2)?, steps)?;
    let menagerie_a1 = steps_per_second(&load_text("menagerie_a1", crate::demo::MENAGERIE_A1)?, steps)?;
    let mut sampled_rates = Vec::new();
    for seed in 0..32 {
        sampled_rates.push(steps_per_second(&sampled(seed)?, steps / 4)?);
    }
    let mean = sampled_rates.iter().sum::<f64>() / sampled_rates.len() as f64;
    Ok(json!({
        "steps_per_s_per_core": { "go2": go2.round(), "a1": a1.round(), "sampled_mean": mean.round() },
        "menagerie_steps_per_s_per_core": { "go2": menagerie_go2.round(), "a1": menagerie_a1.round() },
        "timestep_s": quadnav_physics::TIMESTEP,
        "threads": 1,
    }))
}

/// The median wall time of `runs` calls (after one warm-up), in milliseconds.
fn median_ms(runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut times = Vec::with_capacity(runs.max(1));
    for _ in 0..runs.max(1) {
        let start = Instant::now();
        f()?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// GFLOP/s of a 2048 × 2048 f32 matrix product in candle, best of five.
fn gemm_gflops() -> Result<f64> {
    let n = 2048;
    let x = candle_core::Tensor::ones((n, n), candle_core::DType::F32, &candle_core::Device::Cpu)?;
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        let y = x.matmul(&x)?;
        y.sum_all()?.to_scalar::<f32>()?;
        best = best.min(start.elapsed().as_secs_f64());
    }
    Ok(2.0 * (n as f64).powi(3) / best / 1e9)
}

/// Standing in place with the PD holding the default pose: the contacts and PD are exercised as
/// in training, without a policy.
fn steps_per_second(robot: &Robot, steps: usize) -> Result<f64> {
    let model = robot.compile(FLAT_GROUND)?;
    let mut sim = RobotSim::new(robot, &model)?;
    let targets = *sim.default_pose();
    for _ in 0..100 {
        sim.step(&targets)?;
    }
    let start = Instant::now();
    for _ in 0..steps {
        sim.step(&targets)?;
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}
