//! `quadnav bench …`: speed measurements, printed as JSON.

use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use quadnav_robots::external::{load_text, resolve, sampled};
use quadnav_robots::{FLAT_GROUND, Robot, RobotSim};
use serde_json::json;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// MuJoCo steps of 5 ms per second on one core, PD control on flat ground, for the Go2 and
    /// A1 presets, 32 sampled bodies and Menagerie's Go2 and A1 files.
    Physics {
        /// Print JSON (the only format; kept for symmetry with the other commands)
        #[arg(long)]
        json: bool,
        /// Steps timed per robot
        #[arg(long, default_value_t = 4000)]
        steps: usize,
    },
}

pub fn run(command: BenchCommand) -> Result<()> {
    match command {
        BenchCommand::Physics { json: _, steps } => {
            let go2 = steps_per_second(&resolve("go2")?, steps)?;
            let a1 = steps_per_second(&resolve("a1")?, steps)?;
            let menagerie_go2 = steps_per_second(&load_text("menagerie_go2", crate::demo::MENAGERIE_GO2)?, steps)?;
            let menagerie_a1 = steps_per_second(&load_text("menagerie_a1", crate::demo::MENAGERIE_A1)?, steps)?;
            let mut sampled_rates = Vec::new();
            for seed in 0..32 {
                sampled_rates.push(steps_per_second(&sampled(seed)?, steps / 4)?);
            }
            let mean = sampled_rates.iter().sum::<f64>() / sampled_rates.len() as f64;
            let report = json!({
                "steps_per_s_per_core": { "go2": go2.round(), "a1": a1.round(), "sampled_mean": mean.round() },
                "menagerie_steps_per_s_per_core": { "go2": menagerie_go2.round(), "a1": menagerie_a1.round() },
                "timestep_s": quadnav_physics::TIMESTEP,
                "threads": 1,
            });
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
    }
    Ok(())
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
