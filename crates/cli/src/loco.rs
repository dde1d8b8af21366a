//! `quadnav loco …`: train, evaluate and export the locomotion policy.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use quadnav_loco::eval::evaluate_all;
use quadnav_loco::play::PlaySetup;
use quadnav_loco::train::{TrainOptions, export_policy, train};
use quadnav_loco::video::{VideoFormat, VideoOptions};

#[derive(Subcommand)]
pub enum LocoCommand {
    /// Train the cross-embodiment policy with PPO (resumable: interrupt and pass --resume).
    Train {
        /// cpu (sized for a 2-core machine), cpu-tune (its fine-tuning stages, with --init-from)
        /// or paper (the paper's 4096 environments and 10,000 iterations)
        #[arg(long, default_value = "cpu", conflicts_with = "resume")]
        preset: String,
        /// An environment config (TOML, see configs/env.toml) layered over the preset's: it names only what it changes
        #[arg(long, conflicts_with = "resume")]
        env_config: Option<PathBuf>,
        /// Environments simulated side by side (the preset's number unless given)
        #[arg(long, conflicts_with = "resume")]
        envs: Option<usize>,
        /// Iterations to train to (with --resume: the new total)
        #[arg(long)]
        iterations: Option<usize>,
        /// Seed of the environments and the networks (the preset's unless given)
        #[arg(long, conflicts_with = "resume")]
        seed: Option<u64>,
        /// The run folder: checkpoint, metrics.csv, learning_curve.png and run.toml
        #[arg(long, default_value = "runs/loco")]
        out: PathBuf,
        /// Continue the run in OUT from its last checkpoint, exactly where it stopped
        #[arg(long)]
        resume: bool,
        /// Start a new run in OUT from another run's checkpoint (policy and normalizers; σ is
        /// reset to the preset's), e.g. `--preset cpu-tune --init-from runs/cpu/checkpoint.safetensors`
        #[arg(long, conflicts_with = "resume")]
        init_from: Option<PathBuf>,
        /// Initial action σ instead of the preset's (with --init-from, the σ it restarts with)
        #[arg(long, conflicts_with = "resume")]
        action_std: Option<f64>,
    },
    /// Success rate and velocity tracking error of a policy on a robot and terrain.
    Eval {
        /// The policy: an exported policy or a training checkpoint
        #[arg(long)]
        policy: PathBuf,
        /// random (bodies from the paper's ranges), go2, a1, or an MJCF/URDF file
        #[arg(long, default_value = "random")]
        robot: String,
        /// flat, rough, slopes, stairs, boxes (paper Table 3's, harder than training), all, or any
        /// terrain name (stairs_up:0.5, boxes_eval, …)
        #[arg(long, default_value = "flat")]
        terrain: String,
        /// Episodes per robot and terrain
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Seed of the bodies, terrains and commands (training never uses the default)
        #[arg(long, default_value_t = 12345)]
        seed: u64,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", help = crate::args::JSON)]
        json: Option<String>,
        /// Write paper Table 3 with our numbers beside the paper's
        #[arg(long)]
        markdown: Option<PathBuf>,
    },
    /// Success against step height on stairs going up: a PNG with a panel per robot and the CSV
    /// beside it (the same name, .csv).
    Steps {
        /// The policy: an exported policy or a training checkpoint
        #[arg(long)]
        policy: PathBuf,
        /// Robots, comma-separated: go2, a1, random or MJCF/URDF files
        #[arg(long, default_value = "go2,a1", value_delimiter = ',')]
        robots: Vec<String>,
        /// Step heights in metres, comma-separated
        #[arg(
            long,
            default_value = "0.05,0.10,0.15,0.20,0.25,0.30",
            value_delimiter = ',',
            value_parser = crate::args::within(*quadnav_terrain::HEIGHT_RANGE_M.start(), *quadnav_terrain::HEIGHT_RANGE_M.end())
        )]
        heights: Vec<f64>,
        /// Episodes per robot and height
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Seed of the bodies, terrains and commands (training never uses the default)
        #[arg(long, default_value_t = 12345)]
        seed: u64,
        /// The PNG to write (must end in .png)
        #[arg(long, default_value = "steps.png")]
        out: PathBuf,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", help = crate::args::JSON)]
        json: Option<String>,
    },
    /// Render a chase-camera video of one robot following a command, with a velocity plot beside it.
    Play {
        /// The policy: an exported policy or a training checkpoint
        #[arg(long)]
        policy: PathBuf,
        /// go2, a1, seed:N or an MJCF/URDF file
        #[arg(long, default_value = "go2")]
        robot: String,
        /// Any terrain name, as `loco eval --terrain` takes them
        #[arg(long, default_value = "flat")]
        terrain: String,
        #[command(flatten)]
        walk: WalkArgs,
        /// Seed of the terrain and the domain randomization
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The video (.gif, or .mp4 where ffmpeg is installed); the velocity plot (.png) and its
        /// trace (.csv) are written beside it
        #[arg(long, default_value = "walk.gif")]
        out: PathBuf,
        #[command(flatten)]
        video: VideoArgs,
        /// Watch in MuJoCo's interactive viewer instead of writing a video (needs a display and a
        /// binary built with `--features viewer`)
        #[arg(long)]
        viewer: bool,
    },
    /// Draw a run's learning curve (RUN/learning_curve.png) from its metrics CSV.
    Curve {
        /// The run folder (`loco train --out`)
        #[arg(long, default_value = "runs/loco")]
        run: PathBuf,
    },
    /// Write a policy for inference: its safetensors part (what ships and what quadnav loads), or
    /// ONNX with a deploy description for a robot (`--format onnx --robot R --out DIR` writes
    /// DIR/policy.onnx and DIR/deploy.json, docs/deploy.md).
    Export {
        /// A training checkpoint, or (for ONNX) the shipped policy file
        #[arg(long, alias = "checkpoint")]
        policy: PathBuf,
        /// safetensors or onnx
        #[arg(long, default_value = "safetensors")]
        format: String,
        /// The robot the deploy description is for (go2, a1, or an MJCF/URDF file); ONNX only
        #[arg(long)]
        robot: Option<String>,
        /// The file (safetensors) or the folder (onnx) to write
        #[arg(long)]
        out: PathBuf,
    },
    /// Sim-to-sim: run an ONNX export in MuJoCo on the robot's file alone, the observation built
    /// from deploy.json as a program on the robot would build it, and report the tracking error.
    Deploy {
        /// The exported policy (`loco export --format onnx`'s policy.onnx)
        #[arg(long)]
        onnx: PathBuf,
        /// Its deployment description (the deploy.json written beside it)
        #[arg(long)]
        deploy: PathBuf,
        /// The robot's file (MJCF or URDF), or go2 / a1 for the presets
        #[arg(long)]
        robot: String,
        #[command(flatten)]
        walk: WalkArgs,
        /// A chase-camera video of the run (.gif, or .mp4 where ffmpeg is installed)
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        video: VideoArgs,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", help = crate::args::JSON)]
        json: Option<String>,
    },
}

/// How a video is written.
#[derive(clap::Args)]
pub struct VideoArgs {
    /// gif or mp4 (default: the extension of --out)
    #[arg(long)]
    pub format: Option<String>,
    /// Frame size, WIDTHxHEIGHT in pixels
    #[arg(long, default_value = "320x240")]
    pub size: String,
    /// The video's frame rate (frames/s), 1 to 50 (the policy's rate); it plays in real time
    #[arg(long, default_value_t = 25)]
    pub fps: usize,
}

impl VideoArgs {
    /// The options for a video written to `out`.
    pub fn options(&self, out: &std::path::Path) -> Result<VideoOptions> {
        let format = VideoFormat::choose(self.format.as_deref(), out)?;
        let (width, height) = self
            .size
            .split_once(['x', 'X'])
            .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)))
            .ok_or_else(|| anyhow::anyhow!("--size takes WIDTHxHEIGHT in pixels, e.g. 640x480; got '{}'", self.size))?;
        let options = VideoOptions { format, width, height, frames_per_second: self.fps };
        options.check()?;
        if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case(format.extension())) {
            anyhow::bail!(
                "--out {} must end in .{} for {} video",
                out.display(),
                format.extension(),
                format.extension()
            );
        }
        Ok(options)
    }
}

pub fn run(command: LocoCommand) -> Result<()> {
    match command {
        LocoCommand::Train { preset, env_config, envs, iterations, seed, out, resume, init_from, action_std } => {
            let command = std::env::args().collect::<Vec<_>>().join(" ");
            let opts = TrainOptions {
                preset,
                env_config,
                envs,
                iterations,
                seed,
                out: out.clone(),
                resume,
                init_from,
                action_std,
                progress: true,
                command,
            };
            let last = train(&opts)?;
            match last {
                Some(log) => {
                    println!("trained to iteration {}; checkpoint and metrics in {}", log.iteration, out.display())
                }
                None => println!("nothing to do: the run in {} is already at its last iteration", out.display()),
            }
        }
        LocoCommand::Eval { policy, robot, terrain, episodes, seed, json, markdown } => {
            if let Some(dest) = &json {
                crate::args::check_dest(dest)?;
            }
            if let Some(path) = &markdown {
                crate::args::check_file(path)?;
            }
            let results = evaluate_all(&policy, &robot, &terrain, episodes, seed)?;
            let value =
                if results.len() == 1 { serde_json::to_value(&results[0])? } else { serde_json::to_value(&results)? };
            for r in &results {
                let summary = r.summary();
                // With `--json -` standard output carries the JSON alone; the summary goes to stderr.
                if json.as_deref() == Some("-") {
                    eprintln!("{summary}");
                } else {
                    println!("{summary}");
                }
            }
            if let Some(dest) = &json {
                crate::write_json(dest, &value)?;
            }
            if let Some(path) = markdown {
                std::fs::write(&path, quadnav_loco::eval::markdown(&results))
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
        }
        LocoCommand::Steps { policy, robots, heights, episodes, seed, out, json } => {
            if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                anyhow::bail!("--out names the PNG and must end in .png, not {}", out.display());
            }
            for path in [out.clone(), out.with_extension("csv")] {
                crate::args::check_file(&path)?;
            }
            if let Some(dest) = &json {
                crate::args::check_dest(dest)?;
            }
            let results = quadnav_loco::eval::step_sweep(&policy, &robots, &heights, episodes, seed)?;
            quadnav_loco::plot::step_sweep(&results, &out.with_extension("csv"), &out)?;
            match json.as_deref() {
                Some(dest) => crate::write_json(dest, &serde_json::to_value(&results)?)?,
                None => {
                    for r in &results {
                        println!("{}", r.summary());
                    }
                    println!("wrote {} and {}", out.display(), out.with_extension("csv").display());
                }
            }
        }
        LocoCommand::Play { policy, robot, terrain, walk: WalkArgs { command, seconds }, seed, out, video, viewer } => {
            let command = three(&command)?;
            let terrain = quadnav_loco::eval::terrain_names(&terrain).remove(0).1;
            let setup = PlaySetup { policy: &policy, robot: &robot, terrain: &terrain, command, seconds, seed };
            if viewer {
                let report = quadnav_loco::play::watch(&setup)?;
                println!("watched {:.1} s{}", report.seconds, if report.fell { " (the robot fell)" } else { "" });
                return Ok(());
            }
            // The video's extension (.gif or .mp4) keeps the plot and the trace beside it from
            // overwriting it.
            let options = video.options(&out)?;
            for path in [out.clone(), out.with_extension("png"), out.with_extension("csv")] {
                crate::args::check_file(&path)?;
            }
            let report = quadnav_loco::play::play(&setup, &options, &out)?;
            println!(
                "wrote {} and {}{}; tracking error vx {:.3} vy {:.3} m/s, wz {:.3} rad/s",
                report.video.display(),
                report.plot.display(),
                if report.fell { " (the robot fell)" } else { "" },
                report.tracking_error[0],
                report.tracking_error[1],
                report.tracking_error[2]
            );
        }
        LocoCommand::Curve { run } => {
            println!("wrote {}", quadnav_loco::plot::learning_curve(&run)?.display());
        }
        LocoCommand::Export { policy, format, robot, out } => match format.to_ascii_lowercase().as_str() {
            "safetensors" => {
                if robot.is_some() {
                    anyhow::bail!("--robot is for --format onnx: a safetensors policy drives any robot");
                }
                crate::args::check_file(&out)?;
                export_policy(&policy, &out)?;
                println!("wrote {}", out.display());
            }
            "onnx" => {
                let robot = robot.ok_or_else(|| {
                    anyhow::anyhow!("--format onnx needs --robot: the deploy description is for one robot")
                })?;
                crate::args::check_dir(&out)?;
                let description = quadnav_deploy::export::write(&crate::shipped(policy), &robot, &out)?;
                println!(
                    "wrote {} and {} for {}",
                    out.join(quadnav_deploy::export::ONNX).display(),
                    out.join(quadnav_deploy::export::DEPLOY).display(),
                    description.robot
                );
            }
            other => anyhow::bail!("unknown --format '{other}': expected safetensors or onnx"),
        },
        LocoCommand::Deploy { onnx, deploy, robot, walk: WalkArgs { command, seconds }, out, video, json } => {
            let command = three(&command)?;
            if let Some(dest) = &json {
                crate::args::check_dest(dest)?;
            }
            let options = out.as_ref().map(|out| video.options(out)).transpose()?;
            if let Some(out) = &out {
                crate::args::check_file(out)?;
            }
            let mut controller = quadnav_deploy::Controller::load(&onnx, &deploy)?;
            let robot = quadnav_robots::external::resolve(&robot)?;
            let video = out.as_deref().zip(options.as_ref());
            let report = quadnav_deploy::sim2sim::run(&mut controller, &robot, command, seconds, video)?;
            match json.as_deref() {
                Some(dest) => crate::write_json(dest, &serde_json::to_value(&report)?)?,
                None => println!(
                    "{} under {:?} for {:.1} s{}: VTE vx {:.3} vy {:.3} m/s, wz {:.3} rad/s{}",
                    report.robot,
                    report.command,
                    report.seconds,
                    if report.fell { " (the robot fell)" } else { "" },
                    report.vte.vx,
                    report.vte.vy,
                    report.vte.wz,
                    report.video.as_ref().map(|p| format!("; wrote {}", p.display())).unwrap_or_default()
                ),
            }
        }
    }
    Ok(())
}

/// The command a robot follows and for how long (`loco play`, `loco deploy`).
#[derive(clap::Args)]
pub struct WalkArgs {
    /// vx,vy,wz (m/s, m/s, rad/s)
    #[arg(
        long,
        default_value = "0.6,0,0",
        value_delimiter = ',',
        allow_hyphen_values = true,
        value_parser = crate::args::within(-crate::args::MAX_COMMAND, crate::args::MAX_COMMAND)
    )]
    command: Vec<f64>,
    /// Simulated seconds
    #[arg(long, default_value_t = 8.0, value_parser = crate::args::within(0.1, crate::args::MAX_SECONDS))]
    seconds: f64,
}

/// vx, vy, wz from `--command`.
fn three(command: &[f64]) -> Result<[f64; 3]> {
    match command {
        [vx, vy, wz] => Ok([*vx, *vy, *wz]),
        _ => anyhow::bail!("--command takes three numbers, vx,vy,wz; got {}", command.len()),
    }
}
