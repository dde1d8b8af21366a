//! `quadnav planner topomap` and `quadnav planner navigate`: NoMaD on a user's own recorded
//! frames (docs/navigation.md, "A user's own images").

use std::io::Write;
use std::path::PathBuf;

use anyhow::Result;
use quadnav_nav::recorded::{build_topomap, load_topomap, replay};
use quadnav_nav::topological::Localization;

#[derive(clap::Args)]
pub struct TopomapArgs {
    /// A folder of frames a robot recorded along a route, numbered in order (`0.jpg`, `1.jpg`,
    /// …), with their poses in a `traj_data.pkl` beside them if it has one
    #[arg(long)]
    images: PathBuf,
    /// The graph's folder (new or empty): its nodes as `0.png`, `1.png`, … and `topomap.json`
    #[arg(long)]
    out: PathBuf,
    /// A node every this many frames, and the last frame (the goal)
    #[arg(long, default_value_t = quadnav_nav::evaluate::NODE_EVERY, value_parser = crate::args::count(1, 100_000))]
    every: usize,
}

#[derive(clap::Args)]
pub struct NavigateArgs {
    /// NoMaD weights (ours, trained in simulated buildings, or the authors')
    #[arg(long, default_value = "assets/planner/nomad-sim.safetensors")]
    weights: PathBuf,
    /// A graph's folder (`planner topomap --out`, or a NoMaD topomap folder of numbered images)
    #[arg(long)]
    graph: PathBuf,
    /// The node to navigate to: the graph ends there
    #[arg(long)]
    goal_node: usize,
    /// The frames to replay, numbered in order, with their odometry in a `traj_data.pkl` beside
    /// them if it has one
    #[arg(long)]
    frames: PathBuf,
    /// The diffusion policy's noise
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn topomap(args: TopomapArgs) -> Result<()> {
    crate::args::check_dir(&args.out)?;
    let summary = build_topomap(&args.images, args.every, &args.out)?;
    let positions = if summary.positions { "with the poses of traj_data.pkl" } else { "without poses" };
    println!("{} nodes from {} frames in {} ({positions})", summary.nodes, summary.frames, args.out.display());
    Ok(())
}

/// One JSON line per replayed frame on standard output: what a robot-side loop reads.
pub fn navigate(args: NavigateArgs) -> Result<()> {
    let graph = load_topomap(&args.graph)?.up_to(args.goal_node)?;
    let model = quadnav_planner::Nomad::load(&crate::shipped(args.weights))?;
    let mut out = std::io::stdout().lock();
    let settings = replay(&model, &graph, &args.frames, args.seed, |decision| {
        let line = serde_json::to_string(decision).map_err(|e| quadnav_nav::NavError::Invalid(e.to_string()))?;
        writeln!(out, "{line}").map_err(|e| quadnav_nav::NavError::Io(format!("standard output: {e}")))
    })?;
    let how = match settings.localization {
        Localization::Filtered => "filtered localization with the odometry, the sample along the route",
        Localization::DistanceHead => "no odometry: NoMaD's distance-head localization and first sample",
    };
    eprintln!("navigated {} nodes to node {} ({how})", graph.images.len(), args.goal_node);
    Ok(())
}
