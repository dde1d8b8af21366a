//! `quadnav planner …`: run, verify and convert NoMaD weights.

use std::path::PathBuf;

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
        #[arg(long)]
        goal: Option<PathBuf>,
        #[arg(long, default_value_t = 8)]
        samples: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write the plan as JSON to a file, or `-` for standard output
        #[arg(long, default_value = "-")]
        json: String,
    },
    /// Reproduce a reference file of official inputs and outputs; prints the relative errors.
    Verify {
        #[arg(long)]
        weights: PathBuf,
        #[arg(long)]
        reference: PathBuf,
        #[arg(long, default_value = "-")]
        json: String,
    },
    /// Collect planner training data: expert walks through seeded buildings, fisheye frames at
    /// 4 Hz from camera heights of sampled bodies, in NoMaD's dataset layout (resumable).
    Collect {
        #[arg(long, default_value_t = 10)]
        buildings: usize,
        /// The first building's seed (the others follow); keep evaluation buildings apart
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 20)]
        trajectories: usize,
        #[arg(long, default_value = "runs/planner-data")]
        out: PathBuf,
    },
    /// Convert a PyTorch state dict (nomad.pth) to safetensors, checking that it loads.
    Convert {
        input: PathBuf,
        output: PathBuf,
        /// Store float16 (half the size)
        #[arg(long)]
        f16: bool,
    },
}

pub fn run(command: PlannerCommand) -> Result<()> {
    match command {
        PlannerCommand::Run { weights, context, goal, samples, seed, json } => {
            let model = Nomad::load(&weights)?;
            let frames = context.iter().map(|p| images::load(p)).collect::<Result<Vec<_>, _>>()?;
            let goal = goal.map(|p| images::load(&p)).transpose()?;
            let plan = model.plan(&frames, goal.as_ref(), samples, &mut ChaCha8Rng::seed_from_u64(seed))?;
            write_json(&json, &serde_json::to_value(&plan)?)
        }
        PlannerCommand::Verify { weights, reference, json } => {
            let model = Nomad::load(&weights)?;
            let result = verify(&model, &reference)?;
            write_json(&json, &serde_json::to_value(&result)?)
        }
        PlannerCommand::Collect { buildings, seed, trajectories, out } => {
            let config = quadnav_nav::dataset::CollectConfig {
                buildings,
                seed,
                trajectories_per_building: trajectories,
                ..Default::default()
            };
            let summary = quadnav_nav::dataset::collect(&config, &out, true)?;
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
        PlannerCommand::Convert { input, output, f16 } => {
            Nomad::load(&input)?;
            let dtype = if f16 { candle_core::DType::F16 } else { candle_core::DType::F32 };
            let tensors = read_weights(&input)?
                .into_iter()
                .map(|(k, t)| Ok((k, t.to_dtype(dtype)?)))
                .collect::<Result<std::collections::HashMap<_, _>>>()?;
            candle_core::safetensors::save(&tensors, &output)
                .with_context(|| format!("writing {}", output.display()))?;
            println!("wrote {} tensors to {}", tensors.len(), output.display());
            Ok(())
        }
    }
}
