//! `quadnav robot …`: sample, inspect and stand-test quadrupeds.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use quadnav_robots::external::{resolve, sampled};
use quadnav_robots::{KneeBend, Morphology, Robot, builder, stand_test};
use serde_json::json;

#[derive(Subcommand)]
pub enum RobotCommand {
    /// Write the MJCF of the body the morphology sampler draws for a seed (stock MuJoCo loads it).
    Sample {
        /// The sampler's seed (`seed:N` names the same body elsewhere)
        #[arg(long)]
        seed: u64,
        /// The MJCF file to write
        #[arg(long, default_value = "robot.xml")]
        out: PathBuf,
    },
    /// Print how a robot was read: its joints in canonical order with each one's direction sign,
    /// the knee configuration, where the default pose came from, the physics step, masses,
    /// sizes, gains and limits.
    Info {
        /// go2, a1, seed:N or a path to an MJCF or URDF file
        robot: Option<String>,
        /// A sampled body instead of ROBOT
        #[arg(long, conflicts_with = "robot")]
        seed: Option<u64>,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", help = crate::args::JSON)]
        json: Option<String>,
    },
    /// Drop a robot on flat ground and check that the nominal PD holds it standing.
    Stand {
        /// go2, a1, seed:N or a path to an MJCF or URDF file
        robot: Option<String>,
        /// A sampled body instead of ROBOT
        #[arg(long, conflicts_with = "robot")]
        seed: Option<u64>,
        /// Simulated seconds, more than the drop's settling at the start (which is not judged)
        #[arg(long, default_value_t = 3.0, value_parser = crate::args::within(1.0, crate::args::MAX_SECONDS))]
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
        "joint_sign": robot.joint_map.sign,
        "knee_configuration": knee_summary(robot),
        "file_knees": robot.file_knees,
        "pose_source": robot.pose_source,
        "timestep_s": robot.timestep,
        "timestep_reason": robot.timestep_reason,
        "joint_range_rad": robot.joint_range,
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

/// The knees as the default pose bends them (always back) and, where the file has a keyframe
/// that bends them otherwise, how it does.
fn knee_summary(robot: &Robot) -> String {
    let stood = quadnav_robots::canonical::knee_configuration(&[KneeBend::Back; 4]);
    match &robot.file_knees {
        Some(knees) if knees.contains(&KneeBend::Forward) => {
            format!("{stood} (the file's keyframe: {})", quadnav_robots::canonical::knee_configuration(knees))
        }
        _ => stood,
    }
}

/// The joints whose direction the file reverses, or that there are none.
fn sign_summary(robot: &Robot) -> String {
    let negated = robot.joint_map.negated();
    if negated.is_empty() {
        "every joint turns the canonical way".to_string()
    } else {
        format!("reversed (sign -1): {}", negated.join(", "))
    }
}

/// The physics step and, where it is smaller than the stack's, why.
fn step_summary(robot: &Robot) -> String {
    let per_period = (quadnav_physics::TIMESTEP / robot.timestep * 4.0).round();
    let step = format!("{} ms ({per_period} per 20 ms policy step)", robot.timestep * 1e3);
    match &robot.timestep_reason {
        Some(why) => format!("{step}: {why}"),
        None => step,
    }
}

/// How a robot was read, in the lines `robot info` and `robot stand` both print.
fn reading_lines(robot: &Robot) -> [String; 4] {
    [
        format!("  default pose: {}", robot.pose_source.describe()),
        format!("  knees: {}", knee_summary(robot)),
        format!("  joint directions: {}", sign_summary(robot)),
        format!("  physics step: {}", step_summary(robot)),
    ]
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
            if let Some(dest) = &json {
                crate::args::check_dest(dest)?;
            }
            let robot = robot_arg(robot, seed)?;
            if let Some(dest) = &json {
                crate::write_json(dest, &info_json(&robot))?;
            } else {
                println!("{} ({})", robot.name, robot.origin);
                println!(
                    "  mass {:.2} kg, thigh {:.3} m, calf {:.3} m, stands {:.3} m tall",
                    robot.total_mass, robot.thigh_length, robot.calf_length, robot.standing_height
                );
                for line in reading_lines(&robot) {
                    println!("{line}");
                }
                println!("  canonical  file joint               sign  (angles canonical: the file's times the sign)");
                for (i, joint) in robot.joints.iter().enumerate() {
                    let range = robot.joint_range[i];
                    let range = if range[0] < range[1] {
                        format!("[{:+.2}, {:+.2}]", range[0], range[1])
                    } else {
                        "unlimited".to_string()
                    };
                    println!(
                        "  {:<10} {:<24} {:>2}  default {:+.3} rad, range {range}, Kp {:.1}, Kd {:.2}, limit {:.1} N·m",
                        quadnav_robots::canonical_joint(i),
                        joint,
                        if robot.joint_map.sign[i] > 0.0 { "+1" } else { "-1" },
                        // An angle that rounds to zero prints as one, whatever its sign.
                        if robot.default_pose[i].abs() < 5e-4 { 0.0 } else { robot.default_pose[i] },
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
            for line in reading_lines(&robot) {
                println!("{line}");
            }
            if !report.stands {
                bail!("{} does not stand with its nominal gains", robot.name);
            }
        }
    }
    Ok(())
}
