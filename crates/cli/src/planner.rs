//! `quadnav planner …`: run, verify and convert NoMaD weights.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Subcommand;
use quadnav_planner::nomad::read_weights;
use quadnav_planner::verify::verify;
use quadnav_planner::{Nomad, images};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::write_json;

#[derive(Subcommand)]
pub enum PlannerCommand {
    /// Sample waypoints from context frames toward a goal image (or exploring, without --goal).
    Run {
        /// NoMaD weights: the authors' nomad.pth or a converted .safetensors
        #[arg(long)]
        weights: PathBuf,
        /// Context images, oldest first (the model takes 4; fewer are padded with the oldest)
        #[arg(long, value_delimiter = ',', required = true)]
        context: Vec<PathBuf>,
        /// The goal image (without it, the model explores: no distance)
        #[arg(long)]
        goal: Option<PathBuf>,
        /// Waypoint sets drawn (each its own denoising chain)
        #[arg(long, default_value_t = 8, value_parser = crate::args::count(1, crate::args::MAX_SAMPLES))]
        samples: usize,
        /// Seed of the diffusion noise
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
    },
    /// Reproduce a reference file of official inputs and outputs; prints the relative errors,
    /// and fails when one is above the tolerance or not a number.
    Verify {
        /// NoMaD weights: the authors' nomad.pth or a converted .safetensors
        #[arg(long)]
        weights: PathBuf,
        /// Inputs and outputs recorded from the official code (crates/planner/tests/fixtures)
        #[arg(long)]
        reference: PathBuf,
        /// The largest relative error (max |ours − reference| / max |reference|) any output may have
        #[arg(long, default_value_t = 1e-4, value_parser = crate::args::positive(1.0))]
        tolerance: f64,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
    },
    /// Collect planner training data: expert walks through seeded buildings, fisheye frames at
    /// 4 Hz from camera heights of sampled bodies, in NoMaD's dataset layout (resumable).
    Collect {
        /// Buildings walked through, seeds SEED, SEED + 1, …
        #[arg(long, default_value_t = 10, value_parser = crate::args::count(1, 100_000))]
        buildings: usize,
        /// The first building's seed (the others follow); keep evaluation buildings apart
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The buildings' layout family (`quadnav world families` lists them)
        #[arg(long, default_value_t = quadnav_world::layout::Family::Corridor)]
        family: quadnav_world::layout::Family,
        /// How the buildings look: rich (textures, signs, posters, lighting, noise; the shipped
        /// planner's data) or plain
        #[arg(long, default_value_t = quadnav_world::Views::Rich)]
        views: quadnav_world::Views,
        /// Walks per building
        #[arg(long, default_value_t = 20, value_parser = crate::args::count(1, 10_000))]
        trajectories: usize,
        /// Standard deviation of the wandering heading noise (rad; it is clamped at twice this)
        #[arg(long, default_value_t = 0.12, value_parser = crate::args::within(0.0, std::f64::consts::PI))]
        heading_noise: f64,
        /// Steering error of the walk along the route (rad; 0 walks the route exactly): the walk
        /// leaves the route and comes back, so the data shows recoveries
        #[arg(long, default_value_t = 0.5, value_parser = crate::args::within(0.0, std::f64::consts::PI))]
        drift: f64,
        /// The dataset folder (resumable: a walk already there is kept)
        #[arg(long, default_value = "runs/planner-data")]
        out: PathBuf,
    },
    /// Train NoMaD on collected data (NoMaD's objective, AdamW with warm-up and cosine decay, an
    /// EMA of the weights); writes metrics.csv, curves.png, checkpoint.safetensors and the EMA
    /// weights nomad.safetensors into --out, and resumes from there with --resume.
    Train {
        /// A dataset in NoMaD's layout (`quadnav planner collect --out`, or one of the authors':
        /// numbered frames with `traj_data.pkl`); repeat it to train on several together
        #[arg(long, required = true)]
        data: Vec<PathBuf>,
        /// Start from these weights (ours, or the authors' nomad.pth with --config full)
        #[arg(long)]
        init: Option<PathBuf>,
        /// `cpu` (narrower, what a 2-core machine trains) or `full` (the authors')
        #[arg(long, default_value = "cpu")]
        config: String,
        /// Passes over the training split; the cosine schedule ends there
        #[arg(long, default_value_t = 1.0, value_parser = crate::args::positive(10_000.0))]
        epochs: f64,
        /// Samples per step
        #[arg(long, default_value_t = 32, value_parser = crate::args::count(1, 4096))]
        batch: usize,
        /// The peak learning rate, reached at the end of the warm-up
        #[arg(long, default_value_t = 1e-4, value_parser = crate::args::positive(1.0))]
        lr: f64,
        /// Steps of linear warm-up before the cosine decay
        #[arg(long, default_value_t = 200, value_parser = crate::args::count(0, 100_000_000))]
        warmup_steps: usize,
        /// Override the transformer's training dropout (the reference model's 0.1)
        #[arg(long, value_parser = crate::args::within(0.0, 1.0))]
        dropout: Option<f64>,
        /// Override EfficientNet's stochastic depth (the reference model's 0.2)
        #[arg(long, value_parser = crate::args::within(0.0, 1.0))]
        drop_connect: Option<f64>,
        /// α, the distance loss's weight (NoMaD's 1e-4)
        #[arg(long, default_value_t = 1e-4, value_parser = crate::args::within(0.0, f64::INFINITY))]
        distance_weight: f64,
        /// β, the weight of an auxiliary loss on where the goal was taken, predicted from the
        /// context encoding (0: NoMaD's objective)
        #[arg(long, default_value_t = 0.0, value_parser = crate::args::within(0.0, f64::INFINITY))]
        goal_pose_weight: f64,
        /// How often the goal is drawn from the frames behind the current one, labelled as a
        /// negative (0: NoMaD's sampling)
        #[arg(long, default_value_t = 0.0, value_parser = crate::args::within(0.0, 1.0))]
        behind_probability: f64,
        /// How often the goal is a frame of another walk in the same building, taken where this
        /// one passes within 20 frames, labelled with the frames until it passes there (0:
        /// NoMaD's sampling, every goal from the same walk)
        #[arg(long, default_value_t = 0.0, value_parser = crate::args::within(0.0, 1.0))]
        crossing_probability: f64,
        /// Seed of the initial weights and of every step's batch and noise draws
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// `nomad` (NoMaD's objective), `goal-distance` (the goal encoder alone on the temporal
        /// distance: a warm start to pass to a later run's --init) or `goal-pose` (the distance
        /// and where the goal was taken, in the robot's frame)
        #[arg(long, default_value = "nomad")]
        objective: quadnav_planner::train::Objective,
        /// The run folder
        #[arg(long, default_value = "runs/planner")]
        out: PathBuf,
        /// Continue the run in OUT from its last checkpoint, exactly where it stopped
        #[arg(long)]
        resume: bool,
        /// Steps between checkpoints (and test-set evaluations)
        #[arg(long, default_value_t = 100, value_parser = crate::args::count(1, 100_000_000))]
        checkpoint_every: usize,
        /// Stop after this step (the end of a stage; continue with --resume)
        #[arg(long, value_parser = crate::args::count(1, 100_000_000))]
        until_step: Option<usize>,
        /// Leave the parameters whose names start with this at their initialization instead of
        /// loading them from --init (repeatable; `noise_pred_net`: a fresh diffusion policy)
        #[arg(long)]
        fresh: Vec<String>,
    },
    /// Evaluate weights in held-out buildings: the best-of-8 waypoint error and the distance
    /// error on expert traversals, and the goal-reaching rate of a kinematic point robot
    /// navigating a topological graph with the planner.
    Eval {
        /// NoMaD weights: ours, or the authors' nomad.pth
        #[arg(long)]
        weights: PathBuf,
        /// Held-out buildings, seeds SEED, SEED + 1, …
        #[arg(long, default_value_t = 5, value_parser = crate::args::count(1, 1000))]
        buildings: usize,
        /// The first building's seed (keep it apart from the training buildings')
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// The held-out buildings' layout family (`quadnav world families` lists them)
        #[arg(long, default_value_t = quadnav_world::Family::Corridor)]
        family: quadnav_world::Family,
        /// How the held-out buildings look: rich (textures, signs, posters, lighting, noise) or plain
        #[arg(long, default_value_t = quadnav_world::Views::Rich)]
        views: quadnav_world::Views,
        /// Point-robot episodes per building
        #[arg(long, default_value_t = 4, value_parser = crate::args::count(1, 1000))]
        episodes_per_building: usize,
        /// Batches of 32 for the offline metrics
        #[arg(long, default_value_t = 8, value_parser = crate::args::count(1, 100_000))]
        offline_batches: usize,
        /// Frames of the held-out walks localized on their own walk's graph, and as many on
        /// the graph of another walk that passes them (the offline localization measures)
        #[arg(long, default_value_t = 128, value_parser = crate::args::count(1, 1_000_000))]
        localization_frames: usize,
        /// Where the held-out traversals are collected (once; reused after)
        #[arg(long, default_value = "runs/planner-eval-data")]
        cache: PathBuf,
        /// How the point robot localizes on its graph: `filtered` (the distance head in a Bayes
        /// filter with odometry) or `distance` (NoMaD's argmin of its distance head);
        /// docs/results/planner.md
        #[arg(long, default_value = "filtered")]
        localization: String,
        /// Which sample the point robot follows: `along-route` (of those keeping its body clear
        /// of what the depth scan sees, the one heading the way the recorded traversal goes on:
        /// the legged robot's default, so that the point robot bounds the full stack), `first`
        /// (NoMaD's: the planner alone, for comparing weights) or `clear` (the first clear one)
        #[arg(long, default_value = "along-route")]
        sample_choice: String,
        /// Waypoint samples the point robot's planner draws at each plan [default: 8]
        #[arg(long, value_parser = crate::args::count(1, crate::args::MAX_SAMPLES))]
        samples: Option<usize>,
        /// Waypoints (frames of travel) the point robot executes per plan [default: 2]
        #[arg(long, value_parser = crate::args::count(1, 1000))]
        frames_per_plan: Option<usize>,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", default_value = "-", help = crate::args::JSON)]
        json: String,
        /// Write a top-down map of each point-robot episode here (the traversal red, the robot green)
        #[arg(long)]
        maps: Option<PathBuf>,
    },
    /// Build a topological graph from a folder of frames a robot recorded along a route (as
    /// NoMaD's create_topomap does), to navigate on with `planner navigate`.
    Topomap(crate::recorded::TopomapArgs),
    /// Replay recorded frames through the navigator on a graph, printing each frame's decision
    /// (the node localized at, the sub-goal, the waypoints) as a JSON line.
    Navigate(crate::recorded::NavigateArgs),
    /// Convert a PyTorch state dict (nomad.pth) to safetensors, checking that it loads.
    Convert {
        /// The PyTorch state dict (the authors' nomad.pth) or weights to rewrite
        input: PathBuf,
        /// The safetensors file to write
        output: PathBuf,
        /// Store float16 (half the size)
        #[arg(long)]
        f16: bool,
    },
}

pub fn run(command: PlannerCommand) -> Result<()> {
    match command {
        PlannerCommand::Run { weights, context, goal, samples, seed, json } => {
            plan(&weights, &context, goal.as_deref(), samples, seed, &json)
        }
        PlannerCommand::Verify { weights, reference, tolerance, json } => {
            verify_weights(&weights, &reference, tolerance, &json)
        }
        PlannerCommand::Collect { buildings, seed, family, views, trajectories, heading_noise, drift, out } => {
            let config = quadnav_nav::dataset::CollectConfig {
                buildings,
                seed,
                family,
                views,
                trajectories_per_building: trajectories,
                heading_noise,
                drift,
                ..Default::default()
            };
            collect(&config, &out)
        }
        PlannerCommand::Train {
            data,
            init,
            config,
            epochs,
            batch,
            lr,
            warmup_steps,
            dropout,
            drop_connect,
            distance_weight,
            goal_pose_weight,
            behind_probability,
            crossing_probability,
            seed,
            objective,
            out,
            resume,
            checkpoint_every,
            until_step,
            fresh,
        } => {
            let mut model_config = model_config(&config)?;
            model_config.dropout = dropout.unwrap_or(model_config.dropout);
            model_config.efficientnet.drop_connect = drop_connect.unwrap_or(model_config.efficientnet.drop_connect);
            let train = quadnav_planner::train::TrainConfig {
                batch_size: batch,
                learning_rate: lr,
                warmup_steps,
                distance_weight,
                goal_pose_weight,
                seed,
                objective,
                fresh,
                sample: quadnav_planner::data::SampleConfig {
                    behind_probability,
                    crossing_probability,
                    ..Default::default()
                },
                ..Default::default()
            };
            let options = quadnav_planner::train::RunOptions {
                data,
                out,
                init,
                resume,
                epochs,
                until_step,
                checkpoint_every,
                test_batches: 4,
                progress: true,
                provenance: provenance(),
            };
            train_run(model_config, train, &options)
        }
        PlannerCommand::Eval {
            weights,
            buildings,
            seed,
            family,
            views,
            episodes_per_building,
            offline_batches,
            localization_frames,
            cache,
            localization,
            sample_choice,
            samples,
            frames_per_plan,
            json,
            maps,
        } => {
            // The point robot's own defaults where the flags are left out, kept in one place.
            let defaults = quadnav_nav::point_robot::PointRobotConfig::default();
            let point_robot = quadnav_nav::point_robot::PointRobotConfig {
                localization: localization.parse()?,
                sample_choice: sample_choice.parse()?,
                samples: samples.unwrap_or(defaults.samples),
                frames_per_plan: frames_per_plan.unwrap_or(defaults.frames_per_plan),
                ..defaults
            };
            let heldout =
                HeldOut { buildings, seed, family, views, episodes_per_building, offline_batches, localization_frames };
            evaluate(&weights, &heldout, point_robot, &cache, &json, maps.as_deref())
        }
        PlannerCommand::Topomap(args) => crate::recorded::topomap(args),
        PlannerCommand::Navigate(args) => crate::recorded::navigate(args),
        PlannerCommand::Convert { input, output, f16 } => convert(&input, &output, f16),
    }
}

/// `planner run`: one plan from context frames (and a goal), as JSON.
fn plan(weights: &Path, context: &[PathBuf], goal: Option<&Path>, samples: usize, seed: u64, json: &str) -> Result<()> {
    crate::args::check_dest(json)?;
    let model = Nomad::load(weights)?;
    let frames = context.iter().map(|p| images::load(p)).collect::<Result<Vec<_>, _>>()?;
    let goal = goal.map(images::load).transpose()?;
    let plan = model.plan(&frames, goal.as_ref(), samples, &mut ChaCha8Rng::seed_from_u64(seed))?;
    write_json(json, &serde_json::to_value(&plan)?)
}

/// `planner verify`: the relative errors against a reference, written only when they pass, so
/// that a failed check leaves no file that reads like a result.
fn verify_weights(weights: &Path, reference: &Path, tolerance: f64, json: &str) -> Result<()> {
    crate::args::check_dest(json)?;
    let model = Nomad::load(weights)?;
    let result = verify(&model, reference)?;
    if let Some((name, error)) = result.worst() {
        let over = result.outputs.values().filter(|e| e.is_nan() || **e > tolerance).count();
        let of = format!("{over} of {} outputs fail", result.outputs.len());
        anyhow::ensure!(!error.is_nan(), "{name}: ours or the reference holds a non-finite value ({of})");
        anyhow::ensure!(
            error <= tolerance,
            "{name}: relative error {error:.2e} against the reference, above --tolerance {tolerance:e} ({of})"
        );
    }
    write_json(json, &serde_json::to_value(&result)?)
}

/// `planner collect`: expert walks into `out` (resumable), with a one-line summary.
fn collect(config: &quadnav_nav::dataset::CollectConfig, out: &Path) -> Result<()> {
    crate::args::check_dir(out)?;
    let summary = quadnav_nav::dataset::collect(config, out, true)?;
    println!(
        "{} trajectories in {} ({} collected now, {} frames, {:.0} s)",
        summary.trajectories,
        out.display(),
        summary.new_trajectories,
        summary.frames,
        summary.seconds
    );
    Ok(())
}

/// The command line and the checkout's commit, recorded in the exported weights.
fn provenance() -> std::collections::BTreeMap<String, String> {
    let mut provenance = std::collections::BTreeMap::new();
    provenance.insert("command".to_string(), std::env::args().collect::<Vec<_>>().join(" "));
    provenance.insert("commit".to_string(), quadnav_training_tools::git_commit());
    provenance
}

/// `planner train`: the run, its curves redrawn at every checkpoint.
fn train_run(
    model_config: quadnav_planner::NomadConfig,
    train: quadnav_planner::train::TrainConfig,
    options: &quadnav_planner::train::RunOptions,
) -> Result<()> {
    crate::args::check_dir(&options.out)?;
    let trainer = quadnav_planner::train::run(model_config, train, options, |dir| {
        if let Err(e) = learning_curves(dir) {
            eprintln!("warning: no curves: {e}");
        }
    })?;
    println!("{} steps; EMA weights in {}", trainer.step, options.out.join(quadnav_planner::train::WEIGHTS).display());
    Ok(())
}

/// The held-out buildings `planner eval` measures in, and how much of each measure it takes.
#[derive(Clone, Copy)]
struct HeldOut {
    buildings: usize,
    /// The first building's seed.
    seed: u64,
    family: quadnav_world::Family,
    views: quadnav_world::Views,
    episodes_per_building: usize,
    offline_batches: usize,
    localization_frames: usize,
}

/// `planner eval`: offline measures on expert traversals of the held-out buildings (collected
/// once into `cache`), then the point robot's episodes, as one JSON report.
fn evaluate(
    weights: &Path,
    heldout: &HeldOut,
    mut point_robot: quadnav_nav::point_robot::PointRobotConfig,
    cache: &Path,
    json: &str,
    maps: Option<&Path>,
) -> Result<()> {
    crate::args::check_dest(json)?;
    crate::args::check_dir(cache)?;
    if let Some(dir) = maps {
        crate::args::check_dir(dir)?;
    }
    point_robot.validate()?;
    let model = Nomad::load(weights)?;
    let HeldOut { buildings, seed, family, views, episodes_per_building, offline_batches, localization_frames } =
        *heldout;
    let data = heldout_traversals(&model, buildings, seed, family, views, cache)?;
    let offline = quadnav_planner::evaluate::offline(&model, &data, offline_batches, 32, 8, seed)?;
    point_robot.spacing = data.spacing;
    let localize = |graph| {
        quadnav_planner::evaluate::localization(
            &model,
            &data,
            graph,
            point_robot.node_every,
            quadnav_nav::topological::SEARCH_RADIUS,
            localization_frames,
            seed,
        )
    };
    let offline_localization = localize(quadnav_planner::evaluate::LocalizationGraph::OwnWalk)?;
    let crossed_localization = localize(quadnav_planner::evaluate::LocalizationGraph::OtherWalk)?;
    let point = quadnav_nav::point_robot::evaluate(
        &model,
        buildings,
        seed,
        &quadnav_world::BuildingConfig { views, ..quadnav_world::BuildingConfig::new(family) },
        episodes_per_building,
        &point_robot,
        true,
    )?;
    if let Some(dir) = maps {
        draw_point_robot_maps(&point, family, dir)?;
    }
    let report = serde_json::json!({
        "waypoint_error_m": offline.waypoint_error_m,
        "distance_mae": offline.distance_mae,
        "point_robot_success_rate": point.success_rate,
        "weights": weights.display().to_string(),
        "buildings": buildings,
        "seed": seed,
        "family": family,
        "views": views,
        "offline": offline,
        "offline_localization": offline_localization,
        "crossed_localization": crossed_localization,
        "point_robot": point,
        "point_robot_config": point_robot,
    });
    write_json(json, &report)
}

/// Four expert traversals per held-out building, on the route itself (the offline measures
/// measure the route, not recoveries), collected into `cache` once and read from there after.
fn heldout_traversals(
    model: &Nomad,
    buildings: usize,
    seed: u64,
    family: quadnav_world::Family,
    views: quadnav_world::Views,
    cache: &Path,
) -> Result<quadnav_planner::data::Dataset> {
    let collect = quadnav_nav::dataset::CollectConfig {
        buildings,
        seed,
        family,
        views,
        trajectories_per_building: 4,
        drift: 0.0,
        dataset: "quadnav_sim_heldout".into(),
        ..Default::default()
    };
    // The corridor plan's plain traversals under the plain name, others under one naming their
    // family and views.
    let family_part = if family == quadnav_world::Family::Corridor { String::new() } else { format!("{family}-") };
    let views_part = if views == quadnav_world::Views::Plain { String::new() } else { format!("{views}-") };
    let data_dir = cache.join(format!("{family_part}{views_part}seed{seed}-buildings{buildings}"));
    quadnav_nav::dataset::collect(&collect, &data_dir, true)?;
    Ok(quadnav_planner::data::Dataset::open(
        &[&data_dir],
        &["train", "test"],
        &model.config,
        quadnav_planner::data::SampleConfig::default(),
    )?)
}

/// `planner convert`: a state dict (or weights) rewritten as safetensors, loaded before and after.
fn convert(input: &Path, output: &Path, f16: bool) -> Result<()> {
    crate::args::check_file(output)?;
    Nomad::load(input)?;
    let tensors = read_weights(input)?;
    quadnav_planner::nomad::write_weights(output, &tensors, f16, quadnav_planner::nomad::weights_metadata(input)?)?;
    Nomad::load(output)?;
    println!("wrote {} tensors to {}", tensors.len(), output.display());
    Ok(())
}

/// One top-down map per point-robot episode: the prior traversal (red, from its start disc) and
/// the robot's path (green), `b<building>_e<episode>.png` in `dir`.
fn draw_point_robot_maps(
    summary: &quadnav_nav::point_robot::PointSummary,
    family: quadnav_world::Family,
    dir: &Path,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (i, run) in summary.runs.iter().enumerate() {
        let episode_in_building = summary.runs[..i].iter().filter(|r| r.building_seed == run.building_seed).count();
        let building = quadnav_world::Building::generate(run.building_seed, quadnav_world::BuildingConfig::new(family));
        let mut map = quadnav_world::map::Map::new(&building, &quadnav_world::OccupancyGrid::new(&building, 0.1));
        map.draw_path(&run.route, 0);
        map.draw_path(&run.path, 1);
        let file = dir.join(format!("b{}_e{episode_in_building}.png", run.building_seed));
        map.image.save(&file).with_context(|| format!("writing {}", file.display()))?;
    }
    Ok(())
}

/// A named model configuration: `full` (the authors') or `cpu` (the narrower one we train).
pub fn model_config(name: &str) -> anyhow::Result<quadnav_planner::NomadConfig> {
    match name {
        "full" => Ok(quadnav_planner::NomadConfig::default()),
        "cpu" => Ok(quadnav_planner::NomadConfig::cpu()),
        other => anyhow::bail!("unknown planner configuration '{other}' (full or cpu)"),
    }
}

/// curves.png of a planner run: the training and test losses against samples.
fn learning_curves(dir: &std::path::Path) -> Result<()> {
    quadnav_loco::plot::plot_columns(
        &dir.join(quadnav_planner::train::METRICS),
        "samples",
        &[
            ("noise-prediction loss", &["diffusion_loss", "test_diffusion_loss"]),
            ("distance loss (frames²)", &["distance_loss", "test_distance_loss"]),
            ("learning rate", &["learning_rate"]),
            ("samples per second", &["samples_per_s"]),
        ],
        &dir.join("curves.png"),
    )?;
    Ok(())
}
