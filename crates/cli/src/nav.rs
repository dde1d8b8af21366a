//! `quadnav nav …`: the navigation stack in the building.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Subcommand;
use quadnav_nav::episode::{EpisodeEnd, videos_in};
use quadnav_nav::evaluate::{NomadSettings, Planner, evaluate, generated_buildings, markdown, world_for_episode};
use quadnav_nav::journal::Journal;

#[derive(Subcommand)]
pub enum NavCommand {
    /// The paper's navigation protocol (Table 4): success within 5 m and 1 m, SPL (success
    /// weighted by path length), collisions per episode, falls, stuck; with NoMaD over a
    /// topological graph (the default) or the expert planner (the shortest route on the
    /// occupancy grid, `--planner expert`); in generated buildings or a scene of your own
    /// (`--world`, `--goals`).
    Eval {
        /// The locomotion policy
        #[arg(long, default_value = "assets/policies/loco.safetensors")]
        policy: PathBuf,
        /// `nomad` or `expert`
        #[arg(long, default_value = "nomad")]
        planner: String,
        /// NoMaD weights (ours, trained in simulated buildings)
        #[arg(long, default_value = "assets/planner/nomad-sim.safetensors")]
        weights: PathBuf,
        /// How NoMaD localizes on its graph: `filtered` (its distance head in a Bayes filter
        /// with the odometry) or `distance` (NoMaD's argmin of the head); docs/navigation.md
        #[arg(long, default_value = "filtered")]
        localization: String,
        /// Which of NoMaD's samples the robot follows: `first` (NoMaD's), `clear` (the first
        /// keeping the body clear of what the depth scan sees) or `along-route` (of the clear
        /// ones, the one heading the way the recorded traversal goes on); docs/navigation.md
        #[arg(long, default_value = "along-route")]
        sample_choice: String,
        /// The odometry reports each displacement times this (1: exactly): how much filtered
        /// localization leans on it
        #[arg(long, default_value_t = 1.0, value_parser = crate::args::positive(10.0))]
        odometry_scale: f64,
        /// The clearance a clear sample keeps beyond the body's half-width (m)
        #[arg(
            long,
            default_value_t = quadnav_nav::topological::CLEAR_MARGIN_M,
            value_parser = crate::args::within(0.0, 5.0)
        )]
        clear_margin: f64,
        /// How near the body's footprint what the depth scan sees may come before the waypoint
        /// controller steers the body away from it (m; 0: it never does); docs/navigation.md
        #[arg(
            long,
            default_value_t = quadnav_nav::episode::AVOID_MARGIN_M,
            value_parser = crate::args::within(0.0, 2.0)
        )]
        avoid_margin: f64,
        /// random (a body from the paper's ranges per episode), go2, a1 or a robot file
        #[arg(long, default_value = "random")]
        robot: String,
        /// Episodes, spread over the buildings and their goals
        #[arg(long, default_value_t = 100, value_parser = crate::args::count(1, 100_000))]
        episodes: usize,
        /// Start at this episode's number: `--first-episode 50 --episodes 50` is the second
        /// half of a 100-episode evaluation, episode for episode
        #[arg(long, default_value_t = 0, value_parser = crate::args::count(0, 1_000_000))]
        first_episode: usize,
        /// Buildings seed, seed + 1, …; the episodes' starts, goals and bodies are drawn from it
        /// too (with --world, from it alone)
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Buildings the episodes are spread over
        #[arg(long, default_value_t = 5, value_parser = crate::args::count(1, 1000), conflicts_with = "world")]
        buildings: usize,
        /// The buildings' layout family (`quadnav world families` lists them)
        #[arg(long, default_value_t = quadnav_world::layout::Family::Corridor, conflicts_with = "world")]
        family: quadnav_world::layout::Family,
        /// How the buildings look: rich (textures, signs, posters, lighting and camera noise drawn
        /// per building; what the shipped planner was trained on) or plain (flat colours)
        #[arg(long, default_value_t = quadnav_world::Views::Rich, conflicts_with = "world")]
        views: quadnav_world::Views,
        #[command(flatten)]
        scene: crate::world::SceneArgs,
        /// When an episode ends as stuck: `no-progress` (under 0.5 m of progress along the
        /// shortest route in 20 s, a robot walking the wrong way included: stricter than the
        /// paper) or `stalled` (the base stays within 0.5 m for 20 s: the paper's "irrecoverably
        /// stuck"; a lost robot walks on to the 5-minute limit)
        #[arg(long, default_value = "no-progress")]
        stuck: String,
        /// An episode ends when the robot is within this of the goal (m): 1 reports both the
        /// paper's 5 m and 1 m; 5 ends it at the paper's success
        #[arg(long, default_value_t = 1.0, value_parser = crate::args::positive(100.0))]
        stop_within: f64,
        #[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", help = crate::args::JSON)]
        json: Option<String>,
        /// Write paper Table 4 with our numbers beside the paper's
        #[arg(long)]
        markdown: Option<PathBuf>,
        /// Write each episode's map to this folder as episode_NNN.png: the recorded route red,
        /// the robot's path green, its collisions orange
        #[arg(long)]
        maps: Option<PathBuf>,
        /// With --episodes 1: write the episode's fisheye and chase-camera videos to this folder
        /// (episode_NNN_fisheye.gif and episode_NNN_chase.gif, or .mp4 with --format mp4)
        #[arg(long)]
        videos: Option<PathBuf>,
        /// The chase camera's video; the fisheye's takes its format
        #[command(flatten)]
        video: crate::loco::VideoArgs,
    },
}

pub fn run(command: NavCommand) -> Result<()> {
    match command {
        NavCommand::Eval {
            policy,
            planner,
            weights,
            localization,
            sample_choice,
            odometry_scale,
            clear_margin,
            avoid_margin,
            robot,
            episodes,
            first_episode,
            seed,
            buildings,
            family,
            views,
            scene,
            stuck,
            stop_within,
            json,
            markdown: md,
            maps,
            videos,
            video,
        } => {
            let (policy, weights) = (crate::shipped(policy), crate::shipped(weights));
            if let Some(dest) = &json {
                crate::args::check_dest(dest)?;
            }
            if let Some(path) = &md {
                crate::args::check_file(path)?;
            }
            if let Some(dir) = &maps {
                crate::args::check_dir(dir)?;
            }
            let end = EpisodeEnd { within_m: stop_within, ..EpisodeEnd::evaluation(stuck.parse()?) };
            let worlds = match scene.building()? {
                Some(building) => vec![building],
                None => generated_buildings(
                    seed,
                    buildings,
                    &quadnav_world::BuildingConfig { views, ..quadnav_world::BuildingConfig::new(family) },
                ),
            };
            let model;
            let planner_name = planner.clone();
            let planner = match planner.as_str() {
                "expert" => Planner::Expert,
                "nomad" => {
                    model = quadnav_planner::Nomad::load(&weights)?;
                    let settings = NomadSettings {
                        localization: localization.parse()?,
                        sample_choice: sample_choice.parse()?,
                        odometry_scale,
                        clear_margin_m: clear_margin,
                    };
                    Planner::Nomad(&model, settings)
                }
                other => anyhow::bail!("unknown planner '{other}' (nomad or expert)"),
            };
            let name = format!("episode_{first_episode:03}");
            let videos = match &videos {
                Some(dir) if episodes == 1 => {
                    crate::args::check_dir(dir)?;
                    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
                    let chase = dir.join(format!("{name}_chase"));
                    let format = video.format.as_deref().unwrap_or("gif");
                    let options = video.options(&chase.with_extension(format))?;
                    Some(videos_in(dir, &name, options))
                }
                Some(_) => anyhow::bail!("--videos records one episode: add --episodes 1"),
                None => None,
            };
            // Beside the JSON, the episodes finished so far: the same command run again after a
            // stop goes on from them.
            let journal = match json.as_deref() {
                Some(dest) if dest != "-" => {
                    let key = format!(
                        "quadnav {} nav eval: policy {} planner {planner_name} weights {} localization {localization} \
                         sample choice {sample_choice} odometry {odometry_scale} clear margin {clear_margin} \
                         avoid margin {avoid_margin} \
                         robot {robot} seed {seed} buildings {buildings} family {family} views {views} \
                         scene {:?} goals {:?} stuck {stuck} within {stop_within}",
                        env!("CARGO_PKG_VERSION"),
                        file_stamp(&policy),
                        file_stamp(&weights),
                        scene.world,
                        scene.goals,
                    );
                    let journal = Journal::open(std::path::Path::new(&format!("{dest}.journal")), &key)?;
                    if journal.resumed() > 0 {
                        eprintln!("resuming: {} finished episodes in {dest}.journal", journal.resumed());
                    }
                    Some(journal)
                }
                _ => None,
            };
            let episodes = first_episode..first_episode + episodes;
            let result = evaluate(
                &policy,
                &robot,
                planner,
                episodes,
                &worlds,
                seed,
                end,
                avoid_margin,
                videos.as_ref(),
                journal.as_ref(),
            )?;
            // With `--json -` standard output carries the JSON alone; the summary goes to stderr.
            let to_stdout = json.as_deref() != Some("-");
            let summary = format!(
                "{} planner, {}: success {:.1} % (1 m: {:.1} %), SPL {:.2}, {:.2} collisions per episode ({:.2} before 5 m), {} falls, {} stuck, {} episodes in {:.0} s",
                result.planner,
                result.robot,
                100.0 * result.success_rate,
                100.0 * result.success_rate_1m,
                result.spl,
                result.collision_rate,
                result.collision_rate_to_5m,
                result.falls,
                result.stuck,
                result.episodes,
                result.wall_seconds
            );
            if to_stdout {
                println!("{summary}");
            } else {
                eprintln!("{summary}");
            }
            if let Some(dest) = json {
                crate::write_json(&dest, &serde_json::to_value(&result)?)?;
            }
            if let Some(journal) = journal {
                journal.remove()?;
            }
            if let Some(path) = md {
                std::fs::write(&path, markdown(std::slice::from_ref(&result)))
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
            if let Some(dir) = maps {
                std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
                for record in &result.records {
                    let path = dir.join(format!("episode_{:03}.png", record.episode));
                    record
                        .map(world_for_episode(&worlds, record.episode))
                        .save(&path)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                }
            }
            Ok(())
        }
    }
}

/// A file's path, size and modification time: a journal made with other weights or another
/// policy at the same path is not resumed.
fn file_stamp(path: &std::path::Path) -> String {
    let meta = std::fs::metadata(path).ok();
    let modified =
        meta.as_ref().and_then(|m| m.modified().ok()).and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
    format!("{} ({} bytes, modified {:?})", path.display(), meta.map_or(0, |m| m.len()), modified)
}
