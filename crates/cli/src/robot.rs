//! `quadnav robot …`: sample, inspect and stand-test quadrupeds.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use quadnav_robots::external::{resolve, sampled};
use quadnav_robots::{Morphology, Robot, builder, stand_test};
use serde_json::json;

#[derive(Subcommand)]
pub enum RobotCommand {
    /// Write the MJCF of the body the morphology sampler draws for a seed (stock MuJoCo loads it).
    Sample {
        #[arg(long)]
        seed: u64,
        #[arg(long, default_value = "robot.xml")]
        out: PathBuf,
    },
    /// Print a robot's joints (canonical order), masses, sizes, gains and limits.
    Info {
        /// go2, a1, seed:N or a path to an MJCF or URDF file
        robot: Option<String>,
        /// A sampled body instead of ROBOT
        #[arg(long, conflicts_with = "robot")]
        seed: Option<u64>,
        /// Print JSON instead of text
        #[arg(long)]
        json: bool,
    },
    /// Drop a robot on flat ground and check that the nominal PD holds it standing.
    Stand {
        robot: Option<String>,
        #[arg(long, conflicts_with = "robot")]
        seed: Option<u64>,
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
}

/// The robot named by a positional argument or `--seed`.
pub fn robot_arg(robot: Option<String>, seed: Option<u64>) -> Result<Robot> {
    Ok(match (robot, seed) {
        (_, Some(seed)) => sampled(seed)?,
        (Some(name), None) => resolve(&name)?,
        (None, None) => bail!("name a robot (go2, a1, seed:N or a file) or pass --seed"),
    })
}

pub fn info_json(robot: &Robot) -> serde_json::Value {
    json!({
        "name": robot.name,
        "origin": robot.origin,
        "joints": robot.joints,
        "total_mass_kg": robot.total_mass,
        "thigh_length_m": robot.thigh_length,
        "calf_length_m": robot.calf_length,
        "standing_height_m": robot.standing_height,
        "base_body": robot.base_body,
        "feet": robot.feet,
        "default_pose_rad": robot.default_pose,
        "kp": robot.kp,
        "kd": robot.kd,
        "torque_limit_nm": robot.torque_limit,
        "morphology": robot.morphology,
    })
}

pub fn run(command: RobotCommand) -> Result<()> {
    match command {
        RobotCommand::Sample { seed, out } => {
            let m = Morphology::sample(seed);
            std::fs::write(&out, builder::mjcf(&format!("sampled_{seed}"), &m))
                .with_context(|| format!("cannot write {}", out.display()))?;
            println!(
                "wrote {} ({:.1} kg, legs {:.2} + {:.2} m)",
                out.display(),
                m.total_mass(),
                m.thigh_length,
                m.calf_length
            );
        }
        RobotCommand::Info { robot, seed, json } => {
            let robot = robot_arg(robot, seed)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&info_json(&robot))?);
            } else {
                println!("{} ({:?})", robot.name, robot.origin);
                println!(
                    "  mass {:.2} kg, thigh {:.3} m, calf {:.3} m, stands {:.3} m tall",
                    robot.total_mass, robot.thigh_length, robot.calf_length, robot.standing_height
                );
                for (i, joint) in robot.joints.iter().enumerate() {
                    println!(
                        "  {:<10} {:<24} default {:+.3} rad, Kp {:.1}, Kd {:.2}, limit {:.1} N·m",
                        quadnav_robots::canonical_joint(i),
                        joint,
                        robot.default_pose[i],
                        robot.kp[i],
                        robot.kd[i],
                        robot.torque_limit[i]
                    );
                }
            }
        }
        RobotCommand::Stand { robot, seed, seconds } => {
            let robot = robot_arg(robot, seed)?;
            let report = stand_test(&robot, seconds)?;
            println!(
                "{}: {} (height {:.3}..{:.3} of nominal {:.3} m, tilt up to {:.1}°)",
                robot.name,
                if report.stands { "stands" } else { "FALLS" },
                report.worst_height_ratio.min(report.final_height_ratio),
                report.worst_height_ratio.max(report.final_height_ratio),
                robot.standing_height,
                report.max_tilt_deg
            );
            if !report.stands {
                bail!("{} does not stand with its nominal gains", robot.name);
            }
        }
    }
    Ok(())
}
