//! Planner training data from our buildings, in NoMaD's dataset layout:
//! `DIR/<dataset>/<trajectory>/{0,1,…}.jpg` with `traj_data.pkl` (positions and yaws, what the
//! authors' loaders read) and `traj_data.json` (the same, for us), and
//! `DIR/data_splits/<dataset>/{train,test}/traj_names.txt`. Collection is resumable (a
//! trajectory whose `traj_data.pkl` exists is kept) and runs on all cores; `DIR/collect.json`
//! records the settings, and a resumed collection must use the same ones.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use quadnav_robots::external::sampled;
use quadnav_world::layout::Family;
use quadnav_world::mjcf::RenderSettings;
use quadnav_world::sensors::Fisheye;
use quadnav_world::{Building, BuildingConfig, OccupancyGrid, Scene, Views};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::NavError;
use crate::expert::{drifting_walk, random_route};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CollectConfig {
    /// Buildings `seed`, `seed + 1`, … (keep them apart from the evaluation buildings' seeds).
    pub buildings: usize,
    pub seed: u64,
    /// The buildings' layout family.
    #[serde(default)]
    pub family: Family,
    /// How the buildings look.
    #[serde(default)]
    pub views: Views,
    pub trajectories_per_building: usize,
    /// Walking speed (m/s) and NoMaD's frame rate (Hz): one frame every speed / rate metres.
    pub speed: f64,
    pub frame_rate: f64,
    /// Clearance kept from walls and furniture (m).
    pub clearance: f64,
    pub min_route_m: f64,
    /// Standard deviation of the wandering heading noise (rad).
    pub heading_noise: f64,
    /// Steering error of the walk along the route (rad; 0 walks the route exactly): see
    /// [`drifting_walk`].
    pub drift: f64,
    /// Clearance the drifting walk keeps from walls and furniture (m), under `clearance`.
    pub drift_clearance: f64,
    /// Share of trajectories in the test split.
    pub test_fraction: f64,
    pub dataset: String,
}

impl Default for CollectConfig {
    fn default() -> Self {
        Self {
            buildings: 10,
            seed: 0,
            family: Family::Corridor,
            views: Views::Plain,
            trajectories_per_building: 20,
            speed: 0.5,
            frame_rate: 4.0,
            clearance: 0.4,
            min_route_m: 6.0,
            heading_noise: 0.12,
            drift: 0.5,
            drift_clearance: 0.15,
            test_fraction: 0.1,
            dataset: "quadnav_sim".into(),
        }
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct CollectSummary {
    pub trajectories: usize,
    /// Collected now (the others were already there).
    pub new_trajectories: usize,
    pub frames: usize,
    pub seconds: f64,
}

#[derive(Serialize)]
struct TrajData<'a> {
    position: &'a [[f64; 2]],
    yaw: &'a [f64],
    building_seed: u64,
    robot_seed: u64,
    camera_height_m: f64,
}

fn trajectory_name(building_seed: u64, index: usize) -> String {
    format!("b{building_seed:05}_t{index:03}")
}

/// A building with its grids: `planning` inflated by the route's clearance, `obstacles` by the
/// drifting walk's.
struct Site {
    building: Building,
    planning: OccupancyGrid,
    obstacles: OccupancyGrid,
}

/// Collects one trajectory into `dir`; returns its frame count.
fn collect_one(config: &CollectConfig, site: &Site, index: usize, dir: &Path) -> Result<usize, NavError> {
    let building = &site.building;
    let mut rng = ChaCha8Rng::seed_from_u64(building.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ index as u64);
    let robot_seed: u64 = rng.random();
    let robot = sampled(robot_seed)?;
    let spacing = config.speed / config.frame_rate;
    let route = random_route(
        &site.planning,
        building.goals[0].pos,
        spacing,
        config.heading_noise,
        config.min_route_m,
        &mut rng,
    )
    .ok_or_else(|| NavError::Invalid(format!("no route of {} m in building {}", config.min_route_m, building.seed)))?;
    let expert = if config.drift > 0.0 {
        drifting_walk(&site.obstacles, &route.positions, spacing, config.drift, config.heading_noise, &mut rng)
    } else {
        route
    };
    let mut scene = Scene::new(building.clone(), &robot, RenderSettings::default())?;
    let mut camera = Fisheye::paper(scene.robot.sim())?;
    let io = |e: &dyn std::fmt::Display| NavError::Io(format!("{}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(|e| io(&e))?;
    for (k, (&p, &yaw)) in expert.positions.iter().zip(&expert.yaws).enumerate() {
        scene.view(&mut camera, p, yaw)?.save(dir.join(format!("{k}.jpg"))).map_err(|e| io(&e))?;
    }
    let height = scene.camera_pose().eye[2];
    let data = TrajData {
        position: &expert.positions,
        yaw: &expert.yaws,
        building_seed: building.seed,
        robot_seed,
        camera_height_m: height,
    };
    std::fs::write(dir.join("traj_data.json"), serde_json::to_string(&data).expect("JSON")).map_err(|e| io(&e))?;
    // Written last and atomically: its presence marks the trajectory complete.
    let tmp = dir.join("traj_data.pkl.tmp");
    std::fs::write(&tmp, quadnav_planner::traj_data::to_pickle(&expert.positions, &expert.yaws)).map_err(|e| io(&e))?;
    std::fs::rename(&tmp, dir.join(quadnav_planner::traj_data::FILE)).map_err(|e| io(&e))?;
    Ok(expert.positions.len())
}

pub fn collect(config: &CollectConfig, out: &Path, progress: bool) -> Result<CollectSummary, NavError> {
    let started = std::time::Instant::now();
    keep_settings(config, out)?;
    let root = out.join(&config.dataset);
    let jobs: Vec<(u64, usize)> = (0..config.buildings)
        .flat_map(|b| (0..config.trajectories_per_building).map(move |t| (config.seed + b as u64, t)))
        .collect();
    let todo: Vec<(u64, usize)> = jobs
        .iter()
        .copied()
        .filter(|&(b, t)| !root.join(trajectory_name(b, t)).join("traj_data.pkl").exists())
        .collect();
    let bar = if progress { indicatif::ProgressBar::new(todo.len() as u64) } else { indicatif::ProgressBar::hidden() };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} trajectories | {msg} | {eta} left")
            .expect("a valid template"),
    );
    let next = AtomicUsize::new(0);
    let frames = AtomicUsize::new(0);
    let failure: Mutex<Option<NavError>> = Mutex::new(None);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                // Buildings are generated once per thread and seed.
                let mut cached: Option<Site> = None;
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(seed, t)) = todo.get(i) else { break };
                    if failure.lock().expect("not poisoned").is_some() {
                        break;
                    }
                    if cached.as_ref().is_none_or(|site| site.building.seed != seed) {
                        let building = Building::generate(
                            seed,
                            BuildingConfig { views: config.views, ..BuildingConfig::new(config.family) },
                        );
                        let grid = OccupancyGrid::new(&building, 0.1);
                        let (planning, obstacles) =
                            (grid.inflated(config.clearance), grid.inflated(config.drift_clearance));
                        cached = Some(Site { building, planning, obstacles });
                    }
                    let site = cached.as_ref().expect("just set");
                    match collect_one(config, site, t, &root.join(trajectory_name(seed, t))) {
                        Ok(n) => {
                            let total = frames.fetch_add(n, Ordering::Relaxed) + n;
                            bar.set_message(format!("{total} frames"));
                            bar.inc(1);
                        }
                        Err(e) => *failure.lock().expect("not poisoned") = Some(e),
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = failure.into_inner().expect("not poisoned") {
        return Err(e);
    }
    write_splits(config, out, &jobs)?;
    Ok(CollectSummary {
        trajectories: jobs.len(),
        new_trajectories: todo.len(),
        frames: frames.into_inner(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The settings file of a data folder.
pub const SETTINGS: &str = "collect.json";

/// Records `config` in `out`, or checks it against the one recorded there: resuming with other
/// settings would mix two kinds of walks in one folder. Only the counts may grow.
fn keep_settings(config: &CollectConfig, out: &Path) -> Result<(), NavError> {
    let path = out.join(SETTINGS);
    let io = |e: std::io::Error| NavError::Io(format!("{}: {e}", path.display()));
    if let Ok(text) = std::fs::read_to_string(&path) {
        let recorded: CollectConfig = serde_json::from_str(&text)
            .map_err(|e| NavError::Invalid(format!("{}: not collection settings: {e}", path.display())))?;
        let counts_as_now = CollectConfig {
            buildings: config.buildings,
            trajectories_per_building: config.trajectories_per_building,
            ..recorded.clone()
        };
        if &counts_as_now != config {
            return Err(NavError::Invalid(format!(
                "{} was collected with other settings ({text}); collect into another folder or with the same ones",
                out.display()
            )));
        }
    }
    std::fs::create_dir_all(out).map_err(io)?;
    let text = serde_json::to_string_pretty(config).expect("settings serialize");
    std::fs::write(&path, text).map_err(io)
}

/// Train/test split by trajectory (every k-th to test), as NoMaD's `data_splits` folders.
fn write_splits(config: &CollectConfig, out: &Path, jobs: &[(u64, usize)]) -> Result<(), NavError> {
    let every = (1.0 / config.test_fraction.clamp(1e-6, 1.0)).round().max(1.0) as usize;
    let names: Vec<String> = jobs.iter().map(|&(b, t)| trajectory_name(b, t)).collect();
    for (split, keep) in [("train", false), ("test", true)] {
        let dir: PathBuf = out.join("data_splits").join(&config.dataset).join(split);
        std::fs::create_dir_all(&dir).map_err(|e| NavError::Io(format!("{}: {e}", dir.display())))?;
        let list: Vec<&str> = names
            .iter()
            .enumerate()
            .filter(|(i, _)| (i % every == every - 1) == keep)
            .map(|(_, n)| n.as_str())
            .collect();
        std::fs::write(dir.join("traj_names.txt"), list.join("\n") + "\n")
            .map_err(|e| NavError::Io(format!("{}: {e}", dir.display())))?;
    }
    Ok(())
}
