//! The paper's navigation protocol (Table 4): a body drawn from the training distribution, a
//! start drawn on the building's grid, a goal from the six locations, success within 5 m
//! (and 1 m), failure after 5 simulated minutes, a fall or being stuck, collisions per episode;
//! and Habitat's SPL (success weighted by path length). The buildings are generated or a user's
//! own scene (`Building::from_scene`).

use std::path::Path;

use quadnav_world::layout::{Family, Goal};
use quadnav_world::occupancy::{ClearanceMap, ROBOT_CLEARANCE_M};
use quadnav_world::{Building, BuildingConfig, OccupancyGrid};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use quadnav_planner::Nomad;
use quadnav_world::sensors::Fisheye;

use crate::NavError;
use crate::episode::{EpisodeEnd, EpisodeResult, Guide, NomadGuide, StuckTest, Videos, episode};
use crate::expert::route;
use crate::journal::Journal;
use crate::topological::{
    CLEAR_MARGIN_M, Localization, NavigatorSettings, SampleChoice, TopologicalGraph, TopologicalNavigator,
    record_traversal,
};
use crate::walker::Walker;

/// Graph nodes every this many traversal frames (NoMaD's topomaps: one a second, 4 frames).
pub const NODE_EVERY: usize = 4;

/// The paper's time limit (s).
pub const TIME_LIMIT_S: f64 = 300.0;
/// Paper Table 4: success rate and collisions per episode.
pub const PAPER: (f64, f64) = (0.554, 1.46);

impl EpisodeEnd {
    /// The evaluation's: the paper's time limit, with the episode going on from the paper's
    /// success at 5 m to 1 m.
    pub fn evaluation(stuck: StuckTest) -> Self {
        Self { within_m: 1.0, max_seconds: TIME_LIMIT_S, stuck }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// The episode's number (what `--first-episode` counts).
    pub episode: usize,
    /// The generated building's seed and family; absent for a user's scene.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub building_seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub family: Option<Family>,
    /// How the generated building looked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub views: Option<quadnav_world::Views>,
    /// A user's scene file the episode ran in.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    pub robot: String,
    pub goal: String,
    pub start: [f64; 2],
    /// The shortest route from the start to the goal on the evaluation's inflated grid (m).
    pub route_m: f64,
    /// Where the graph's nodes were recorded (m; empty for the expert): the route NoMaD was
    /// shown, to set beside the path it walked.
    pub route: Vec<[f64; 2]>,
    pub result: EpisodeResult,
}

impl EpisodeRecord {
    /// The map of `building` (the one the episode ran in, `world_for_episode`) with the
    /// recorded route (red), the robot's path (green) and its collisions (orange), as `planner
    /// eval --maps` draws the point robot's.
    pub fn map(&self, building: &Building) -> image::RgbImage {
        let mut map = quadnav_world::map::Map::new(building, &OccupancyGrid::new(building, 0.1));
        map.draw_path(&self.route, 0);
        self.result.draw(&mut map);
        map.image
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct NavEvaluation {
    pub planner: String,
    pub robot: String,
    pub episodes: usize,
    pub success_rate: f64,
    pub success_rate_1m: f64,
    /// Habitat's success weighted by path length over the episodes, success as in
    /// `success_rate` (`spl`).
    pub spl: f64,
    /// Collisions per episode, counted to the end of the episode.
    pub collision_rate: f64,
    /// Collisions per episode before the robot first came within 5 m: the paper's episode
    /// ends at success.
    pub collision_rate_to_5m: f64,
    pub falls: usize,
    pub stuck: usize,
    pub mean_seconds: f64,
    pub wall_seconds: f64,
    pub end: EpisodeEnd,
    pub records: Vec<EpisodeRecord>,
}

/// The planner an evaluation drives with.
#[derive(Clone, Copy)]
pub enum Planner<'a> {
    Expert,
    /// NoMaD weights over a topological graph recorded along the expert's route from the
    /// start to the goal (NoMaD's deployment).
    Nomad(&'a Nomad, NomadSettings),
}

/// How NoMaD's guide localizes, which sample it follows, and how its odometry errs.
#[derive(Clone, Copy, Debug)]
pub struct NomadSettings {
    pub localization: Localization,
    pub sample_choice: SampleChoice,
    /// The odometry reports the base's displacement times this (1: exactly, as the simulator
    /// knows it): how much filtered localization leans on odometry.
    pub odometry_scale: f64,
    /// The clearance a clear sample keeps beyond the body's half-width (m).
    pub clear_margin_m: f64,
}

impl NomadSettings {
    pub fn new(localization: Localization, sample_choice: SampleChoice) -> Self {
        Self { localization, sample_choice, odometry_scale: 1.0, clear_margin_m: CLEAR_MARGIN_M }
    }
}

/// Habitat's SPL (Anderson et al. 2018) over episodes given as (success, shortest route l,
/// path walked p): the mean of S · l / max(p, l). A detour lowers an episode's share; a path
/// shorter than the route (success is declared short of the goal) does not raise it above 1.
pub fn spl(episodes: impl IntoIterator<Item = (bool, f64, f64)>) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (success, route_m, path_m) in episodes {
        let longest = path_m.max(route_m);
        // A start on the goal: nothing to walk, the episode's share is its success.
        sum += match (success, longest > 0.0) {
            (false, _) => 0.0,
            (true, true) => route_m / longest,
            (true, false) => 1.0,
        };
        n += 1;
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// Buildings `seed`, `seed + 1`, … (`count` of them, made with `config`): the held-out buildings
/// an evaluation spreads its episodes over.
pub fn generated_buildings(seed: u64, count: usize, config: &BuildingConfig) -> Vec<Building> {
    (0..count.max(1)).map(|i| Building::generate(seed + i as u64, config.clone())).collect()
}

/// The building episode `episode` of an evaluation over `worlds` runs in.
pub fn world_for_episode(worlds: &[Building], episode: usize) -> &Building {
    &worlds[episode % worlds.len()]
}

/// Metres per frame of the planner's training data (`CollectConfig`'s 0.5 m/s at 4 Hz).
pub const NOMAD_SPACING_M: f64 = 0.125;

/// The topological graph of NoMaD's deployment for one episode: frames of a prior traversal
/// along the expert's route from `start` to `goal` at `robot`'s camera height, ending with the
/// goal image (the view from the goal location, as `world render` shows it).
pub fn goal_graph(
    building: &Building,
    grid: &OccupancyGrid,
    robot: &quadnav_robots::Robot,
    start: [f64; 2],
    goal: &Goal,
) -> Result<TopologicalGraph, NavError> {
    let mut traversal = route(grid, start, goal.pos, NOMAD_SPACING_M, 0.0, &mut ChaCha8Rng::seed_from_u64(0))
        .ok_or_else(|| NavError::Invalid(format!("no route to {} in {}", goal.name, building.label())))?;
    traversal.positions.push(goal.pos);
    traversal.yaws.push(goal.yaw);
    // In a scene of its own, so that the robot that will navigate is not in view.
    let mut scene = quadnav_world::Scene::new(building.clone(), robot, Default::default())?;
    let mut camera = Fisheye::paper(scene.robot.sim())?;
    let frames = record_traversal(&mut scene, &mut camera, &traversal)?;
    Ok(TopologicalGraph::from_traversal(&frames, &traversal.positions, NODE_EVERY))
}

/// NoMaD over `graph` for the walker's camera with `settings`, sampling with `seed`.
pub fn nomad_guide<'a>(
    model: &'a Nomad,
    graph: &'a TopologicalGraph,
    settings: NomadSettings,
    walker: &Walker,
    seed: u64,
) -> Result<Guide<'a>, NavError> {
    let navigator = NavigatorSettings {
        localization: settings.localization,
        sample_choice: settings.sample_choice,
        samples: 8,
        spacing: NOMAD_SPACING_M,
        look_around: true,
    };
    Ok(Guide::Nomad(Box::new(NomadGuide {
        navigator: TopologicalNavigator::new(model, graph, navigator),
        fisheye: Fisheye::paper(walker.robot_sim().sim())?,
        odometry_scale: settings.odometry_scale,
        clearance_m: walker.footprint()[1] + settings.clear_margin_m,
        rng: ChaCha8Rng::seed_from_u64(seed),
        last_position: None,
    })))
}

/// The episodes numbered `episodes` (each drawn from its number and `seed`, so a range is a
/// shard of a longer evaluation) spread over `worlds` (`generated_buildings`, or one user's
/// scene), in parallel, the controller keeping `avoid_margin_m` (`episode`). `robot`: `random` (a body drawn per episode) or a robot name or file.
/// With `videos`, the one episode of a one-episode range is recorded. With `journal`, episodes
/// it holds are taken from it and each new one is added as it finishes.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    policy: &Path,
    robot: &str,
    planner: Planner,
    episodes: std::ops::Range<usize>,
    worlds: &[Building],
    seed: u64,
    end: EpisodeEnd,
    avoid_margin_m: f64,
    videos: Option<&Videos>,
    journal: Option<&Journal>,
) -> Result<NavEvaluation, NavError> {
    if videos.is_some() && episodes.len() != 1 {
        return Err(NavError::Invalid(format!("videos record one episode, not {}", episodes.len())));
    }
    if worlds.is_empty() {
        return Err(NavError::Invalid("an evaluation needs a building".into()));
    }
    let started = std::time::Instant::now();
    let grids: Vec<OccupancyGrid> =
        worlds.iter().map(|b| OccupancyGrid::new(b, 0.1).inflated(ROBOT_CLEARANCE_M)).collect();
    // Drawn on a terminal only (indicatif hides it elsewhere), so pipes and tests see nothing.
    let bar = indicatif::ProgressBar::new(episodes.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes | {elapsed} elapsed, {eta} left")
            .expect("a valid template"),
    );
    let records = episodes
        .into_par_iter()
        .map(|e| {
            if let Some(record) = journal.and_then(|j| j.finished(e)) {
                bar.inc(1);
                return Ok(record);
            }
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (e as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let (building, grid) = (world_for_episode(worlds, e), &grids[e % grids.len()]);
            let name = if robot == "random" { format!("seed:{}", rng.random::<u64>()) } else { robot.to_string() };
            let goal = &building.goals[rng.random_range(0..building.goals.len())];
            let starts = grid.connected_cells(goal.pos);
            let start_cell = starts[rng.random_range(0..starts.len())];
            let start = grid.centre(start_cell);
            let route_m = grid.distances_from(goal.pos[0], goal.pos[1])[start_cell];
            let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let mut walker = Walker::new(policy, &name, building, start, yaw, e as u64)?;
            let (route, result) = match planner {
                Planner::Expert => (
                    Vec::new(),
                    episode(
                        &mut walker,
                        &mut Guide::Expert(ClearanceMap::new(grid)),
                        grid,
                        goal.pos,
                        end,
                        avoid_margin_m,
                        videos,
                    )?,
                ),
                Planner::Nomad(model, settings) => {
                    let graph = goal_graph(building, grid, walker.robot(), start, goal)?;
                    let mut guide = nomad_guide(model, &graph, settings, &walker, rng.random())?;
                    let result = episode(&mut walker, &mut guide, grid, goal.pos, end, avoid_margin_m, videos)?;
                    (graph.positions, result)
                }
            };
            let goal = goal.name.clone();
            let record = EpisodeRecord {
                episode: e,
                building_seed: building.generated_seed(),
                family: building.family(),
                views: building.family().map(|_| building.config.views),
                scene: building.scene.as_ref().map(|s| s.path.clone()),
                robot: name,
                goal,
                start,
                route_m,
                route,
                result,
            };
            if let Some(journal) = journal {
                journal.record(&record)?;
            }
            bar.inc(1);
            Ok(record)
        })
        .collect::<Result<Vec<_>, NavError>>()?;
    bar.finish_and_clear();
    let n = records.len().max(1) as f64;
    let count = |f: &dyn Fn(&EpisodeResult) -> bool| records.iter().filter(|r| f(&r.result)).count();
    Ok(NavEvaluation {
        planner: match planner {
            Planner::Expert => "expert".into(),
            Planner::Nomad(_, settings) => {
                let localized = match settings.localization {
                    Localization::DistanceHead => "",
                    Localization::Filtered => ", filtered distance-head localization",
                };
                let chosen = match settings.sample_choice {
                    SampleChoice::First => "",
                    SampleChoice::Clear => ", the first clear sample",
                    SampleChoice::AlongRoute => ", the clear sample along the route",
                };
                format!("NoMaD (ours, sim-trained{localized}{chosen})")
            }
        },
        robot: robot.into(),
        episodes: records.len(),
        success_rate: count(&|r| r.reached_5m) as f64 / n,
        success_rate_1m: count(&|r| r.reached_1m) as f64 / n,
        spl: spl(records.iter().map(|r| (r.result.reached_5m, r.route_m, r.result.path_m))),
        collision_rate: records.iter().map(|r| r.result.collisions as f64).sum::<f64>() / n,
        collision_rate_to_5m: records.iter().map(|r| r.result.collisions_to_5m as f64).sum::<f64>() / n,
        falls: count(&|r| r.fell),
        stuck: count(&|r| r.stuck),
        mean_seconds: records.iter().map(|r| r.result.seconds).sum::<f64>() / n,
        wall_seconds: started.elapsed().as_secs_f64(),
        end,
        records,
    })
}

/// The paper's row beside ours.
pub fn markdown(results: &[NavEvaluation]) -> String {
    let mut md = String::from(
        "| planner | robot | stuck test | episodes | SR (5 m) | SR (1 m) | SPL | CR to 5 m | CR to the end | falls | stuck | mean time (s) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let stuck_test = match r.end.stuck {
            StuckTest::NoProgress => "no progress in 20 s",
            StuckTest::Stalled => "stalled for 20 s",
        };
        // An episode that ends within more than 1 m of the goal says nothing of 1 m.
        let sr_1m = if r.end.within_m <= 1.0 { format!("{:.1} %", 100.0 * r.success_rate_1m) } else { "–".into() };
        md += &format!(
            "| {} | {} | {stuck_test} | {} | {:.1} % | {sr_1m} | {:.2} | {:.2} | {:.2} | {} | {} | {:.0} |\n",
            r.planner,
            r.robot,
            r.episodes,
            100.0 * r.success_rate,
            r.spl,
            r.collision_rate_to_5m,
            r.collision_rate,
            r.falls,
            r.stuck,
            r.mean_seconds
        );
    }
    md += &format!(
        "| paper (NoMaD) | random | irrecoverably stuck | 100 | {:.1} % | – | – | {:.2} | – | – | – | – |\n",
        100.0 * PAPER.0,
        PAPER.1
    );
    md
}

#[cfg(test)]
mod tests {
    use super::spl;

    #[test]
    fn spl_weighs_each_success_by_its_route_over_its_path() {
        // A success with a detour: 10 m of route walked as 15 m.
        assert!((spl([(true, 10.0, 15.0)]) - 2.0 / 3.0).abs() < 1e-12);
        // A failure counts nothing, however short its path.
        assert_eq!(spl([(false, 10.0, 4.0)]), 0.0);
        // Success declared 5 m short of the goal: 8 m walked of a 10 m route is no better than 1.
        assert_eq!(spl([(true, 10.0, 8.0)]), 1.0);
        let mean = spl([(true, 10.0, 15.0), (false, 10.0, 4.0), (true, 10.0, 8.0)]);
        assert!((mean - (2.0 / 3.0 + 0.0 + 1.0) / 3.0).abs() < 1e-12, "{mean}");
        // A start on the goal: its success alone.
        assert_eq!(spl([(true, 0.0, 0.0)]), 1.0);
        assert_eq!(spl(std::iter::empty()), 0.0);
    }
}
