//! `quadnav loco …`: train, evaluate and export the locomotion policy.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use quadnav_loco::eval::evaluate_all;
use quadnav_loco::train::{TrainOptions, export_policy, train};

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
        #[arg(long, default_value_t = 12345)]
        seed: u64,
        /// The PNG to write (must end in .png)
        #[arg(long, default_value = "steps.png")]
        out: PathBuf,
        /// Write the results as JSON to a file, or `-` for standard output
        #[arg(long)]
        json: Option<String>,
    },
    /// Render a chase-camera GIF of one robot following a command, with a velocity plot beside it.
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
        /// Seed of the terrain and the domain randomization
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The GIF; the velocity plot (.png) and its trace (.csv) are written beside it
        #[arg(long, default_value = "walk.gif")]
        out: PathBuf,
    },
    /// Draw a run's learning curve (RUN/learning_curve.png) from its metrics CSV.
    Curve {
        /// The run folder (`loco train --out`)
        #[arg(long, default_value = "runs/loco")]
        run: PathBuf,
    },
    /// Write the policy part of a training checkpoint (what ships and what inference loads).
    Export {
        /// A training checkpoint (`loco train --out`'s checkpoint.safetensors)
        #[arg(long)]
        checkpoint: PathBuf,
        /// The policy file to write
        #[arg(long)]
        out: PathBuf,
    },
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
                let summary = format!(
                    "{} on {}: success (traversed) {:.1} %, no fall {:.1} % over {} episodes, VTE vx {:.3} vy {:.3} m/s, wz {:.3} rad/s ({:.1} s)",
                    r.robot,
                    r.terrain,
                    100.0 * r.success_rate,
                    100.0 * r.no_fall_rate,
                    r.episodes,
                    r.vte.vx,
                    r.vte.vy,
                    r.vte.wz,
                    r.seconds
                );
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
                        println!(
                            "{} on {}: success (traversed) {:.1} %, no fall {:.1} % over {} episodes",
                            r.robot,
                            r.terrain,
                            100.0 * r.success_rate,
                            100.0 * r.no_fall_rate,
                            r.episodes
                        );
                    }
                    println!("wrote {} and {}", out.display(), out.with_extension("csv").display());
                }
            }
        }
        LocoCommand::Play { policy, robot, terrain, command, seconds, seed, out } => {
            let [vx, vy, wz] = command[..] else {
                anyhow::bail!("--command takes three numbers, vx,vy,wz; got {}", command.len());
            };
            // The plot and the trace take the GIF's name with their own extensions: any other
            // name than a .gif would have one of them overwrite the GIF.
            if !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif")) {
                anyhow::bail!("--out names the GIF and must end in .gif, not {}", out.display());
            }
            for path in [out.clone(), out.with_extension("png"), out.with_extension("csv")] {
                crate::args::check_file(&path)?;
            }
            let terrain = quadnav_loco::eval::terrain_names(&terrain).remove(0).1;
            let report = quadnav_loco::play::play(&policy, &robot, &terrain, [vx, vy, wz], seconds, seed, &out)?;
            println!(
                "wrote {} and {}{}; tracking error vx {:.3} vy {:.3} m/s, wz {:.3} rad/s",
                report.gif.display(),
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
        LocoCommand::Export { checkpoint, out } => {
            crate::args::check_file(&out)?;
            export_policy(&checkpoint, &out)?;
            println!("wrote {}", out.display());
        }
    }
    Ok(())
}
