//! The planner's upper bound without legs: a kinematic point robot with the fisheye camera at a
//! sampled body's height, moved exactly to the planner's waypoints, navigating a topological
//! graph recorded along an expert traversal in a building it never saw.

use quadnav_planner::Nomad;
use quadnav_robots::external::sampled;
use quadnav_world::mjcf::RenderSettings;
use quadnav_world::sensors::Fisheye;
use quadnav_world::{Building, BuildingConfig, OccupancyGrid, Scene};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::NavError;
use crate::expert::{line_is_free, random_route};
use crate::topological::{
    Action, CLEAR_MARGIN_M, Localization, NavigatorSettings, SampleChoice, Surroundings, TopologicalGraph,
    TopologicalNavigator, record_traversal,
};

/// The look-around's turn between two views: a legged robot's plans 0.24 s apart at 1 rad/s.
const LOOK_STEP_RAD: f64 = 0.24;

#[derive(Clone, Debug, Serialize)]
pub struct PointRobotConfig {
    /// Metres per frame, as in the training data (0.5 m/s at 4 Hz).
    pub spacing: f64,
    /// Graph nodes every this many traversal frames (NoMaD's topomaps: one per second).
    pub node_every: usize,
    pub min_route_m: f64,
    /// Frames allowed per traversal frame before the episode fails.
    pub time_factor: f64,
    pub success_radius_m: f64,
    pub samples: usize,
    /// Waypoints executed per plan (one camera frame each).
    pub frames_per_plan: usize,
    /// The start's offset from the traversal's first pose (m, rad).
    pub start_offset_m: f64,
    pub start_yaw_offset: f64,
    pub clearance: f64,
    /// The body's half-width (m): how close the camera comes to walls and furniture.
    pub body_radius: f64,
    pub localization: Localization,
    pub sample_choice: SampleChoice,
}

impl Default for PointRobotConfig {
    fn default() -> Self {
        Self {
            spacing: 0.125,
            node_every: 4,
            min_route_m: 6.0,
            time_factor: 3.0,
            success_radius_m: 1.0,
            samples: 8,
            frames_per_plan: 2,
            start_offset_m: 0.2,
            start_yaw_offset: 0.3,
            clearance: 0.4,
            body_radius: 0.15,
            localization: Localization::Filtered,
            sample_choice: SampleChoice::AlongRoute,
        }
    }
}

impl PointRobotConfig {
    pub fn validate(&self) -> Result<(), NavError> {
        if self.samples == 0 || self.frames_per_plan == 0 {
            return Err(NavError::Invalid("the point robot needs at least one sample and one frame per plan".into()));
        }
        Ok(())
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct PointEpisode {
    pub building_seed: u64,
    pub route_m: f64,
    pub success: bool,
    /// Whether the navigator also believed itself at the goal when it got there.
    pub localized_at_goal: bool,
    pub frames: usize,
    pub final_distance_m: f64,
    /// Steps that ran into a wall or furniture (the robot slid along it, or stayed).
    pub collisions: usize,
    /// Mean over the plans of how many nodes the navigator's localization was from the node
    /// taken nearest the robot's true position (0 for true-position localization while the
    /// robot stays within its search window).
    pub localization_error_nodes: f64,
    /// At each plan: the node the navigator localized at and the node taken nearest the
    /// robot's true position (whether it runs ahead of the robot or lags behind).
    pub localized: Vec<[usize; 2]>,
    pub path: Vec<[f64; 2]>,
    /// The prior traversal the graph was recorded along (start to goal).
    pub route: Vec<[f64; 2]>,
}

/// One episode in `building` with a body drawn from `rng` (for the camera height).
pub fn episode(
    model: &Nomad,
    building: &Building,
    config: &PointRobotConfig,
    rng: &mut ChaCha8Rng,
) -> Result<PointEpisode, NavError> {
    let free_space = OccupancyGrid::new(building, 0.1);
    let planning_grid = free_space.inflated(config.clearance);
    let grid = free_space.inflated(config.body_radius);
    let robot = sampled(rng.random())?;
    let traversal = random_route(&planning_grid, building.goals[0].pos, config.spacing, 0.0, config.min_route_m, rng)
        .ok_or_else(|| NavError::Invalid(format!("no route in building {}", building.seed)))?;
    let mut scene = Scene::new(building.clone(), &robot, RenderSettings::default())?;
    let mut camera = Fisheye::paper(scene.robot.sim())?;
    let frames = record_traversal(&mut scene, &mut camera, &traversal)?;
    let graph = TopologicalGraph::from_traversal(&frames, &traversal.positions, config.node_every);
    let goal = *traversal.positions.last().expect("a route has points");
    let route_m = traversal.positions.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();

    let angle = rng.random_range(0.0..std::f64::consts::TAU);
    let offset = [config.start_offset_m * angle.cos(), config.start_offset_m * angle.sin()];
    let first = traversal.positions[0];
    let shifted = [first[0] + offset[0], first[1] + offset[1]];
    let mut position = if line_is_free(&grid, first, shifted) { shifted } else { first };
    let mut yaw = traversal.yaws[0] + rng.random_range(-config.start_yaw_offset..=config.start_yaw_offset);
    let settings = NavigatorSettings {
        localization: config.localization,
        sample_choice: config.sample_choice,
        samples: config.samples,
        spacing: config.spacing,
        look_around: true,
    };
    // It starts at the first node, facing about the traversal's way, and looks around as the
    // legged robot does: the heading it chooses fixes the odometry's frame.
    let mut navigator = TopologicalNavigator::new(model, &graph, settings);
    let budget = (config.time_factor * traversal.positions.len() as f64).ceil() as usize;
    let (mut frames_used, mut collisions, mut localized_at_goal) = (0, 0, false);
    let mut path = vec![position];
    let distance_to_goal = |p: [f64; 2]| (p[0] - goal[0]).hypot(p[1] - goal[1]);
    while frames_used < budget && distance_to_goal(position) > config.success_radius_m {
        let view = scene.view(&mut camera, position, yaw)?;
        navigator.report_position(position);
        let action = navigator.plan(&view, yaw, rng, || {
            let pose = scene.camera_pose();
            Surroundings::scan(
                scene.robot.sim_mut(),
                pose,
                position,
                config.spacing,
                config.body_radius + CLEAR_MARGIN_M,
            )
        })?;
        let decision = match action {
            // Turning on the spot costs no frames of the budget.
            Action::Turn { heading, chosen } => {
                yaw = if chosen { heading } else { yaw + LOOK_STEP_RAD };
                continue;
            }
            Action::Follow(decision) => decision,
        };
        localized_at_goal |= decision.at_goal;
        // Each waypoint is one frame of travel later.
        let waypoints = decision.waypoints();
        let (origin, heading) = (position, yaw);
        let (sin, cos) = heading.sin_cos();
        let mut previous = [0.0f64; 2];
        for (k, w) in waypoints.iter().take(config.frames_per_plan).enumerate() {
            let local = [f64::from(w[0]) * config.spacing, f64::from(w[1]) * config.spacing];
            let target = [origin[0] + cos * local[0] - sin * local[1], origin[1] + sin * local[0] + cos * local[1]];
            if (local[0] - previous[0]).hypot(local[1] - previous[1]) > 1e-6 {
                yaw = heading + (local[1] - previous[1]).atan2(local[0] - previous[0]);
            }
            previous = local;
            if line_is_free(&grid, position, target) {
                position = target;
            } else {
                collisions += 1;
                position = slide(&free_space, &grid, config.body_radius, position, target);
            }
            let last = path[path.len() - 1];
            navigator.report_motion([position[0] - last[0], position[1] - last[1]]);
            path.push(position);
            frames_used += 1;
            if k + 1 < config.frames_per_plan.min(waypoints.len()) {
                navigator.see(&scene.view(&mut camera, position, yaw)?)?;
            }
        }
    }
    let localized = std::mem::take(&mut navigator.trace);
    Ok(PointEpisode {
        building_seed: building.seed,
        route_m,
        success: distance_to_goal(position) <= config.success_radius_m,
        localized_at_goal,
        frames: frames_used,
        final_distance_m: distance_to_goal(position),
        collisions,
        localization_error_nodes: localized.iter().map(|[a, b]| a.abs_diff(*b) as f64).sum::<f64>()
            / localized.len().max(1) as f64,
        localized,
        path,
        route: traversal.positions,
    })
}

/// Where a step from `from` toward the blocked `to` ends when the body slides along what it hit,
/// as a legged robot pushing into a wall does: the step less its part into the obstacle nearest
/// the body (`walls`, not inflated), so that a body pushing past a door jamb's end slides round it
/// into the doorway rather than along the wall away from it; where that is blocked too (between
/// two obstacles), the longer of the step's free axis-aligned parts (the buildings' walls and
/// furniture are axis-aligned); `from` when all are blocked. `grid` is `walls` inflated by the
/// body's half-width `body_radius`.
fn slide(walls: &OccupancyGrid, grid: &OccupancyGrid, body_radius: f64, from: [f64; 2], to: [f64; 2]) -> [f64; 2] {
    let free = |p: [f64; 2]| line_is_free(grid, from, p);
    let step = [to[0] - from[0], to[1] - from[1]];
    let reach = body_radius + step[0].hypot(step[1]) + walls.resolution;
    if let Some(contact) = walls.nearest_occupied_point(from, reach) {
        let away = [from[0] - contact[0], from[1] - contact[1]];
        let distance = away[0].hypot(away[1]);
        if distance > 1e-9 {
            let normal = [away[0] / distance, away[1] / distance];
            // The step's component along the contact's normal: negative where it pushes in.
            let into = step[0] * normal[0] + step[1] * normal[1];
            let along = [to[0] - into * normal[0], to[1] - into * normal[1]];
            if into < 0.0 && free(along) {
                return along;
            }
        }
    }
    let along_x = [to[0], from[1]];
    let along_y = [from[0], to[1]];
    match (free(along_x), free(along_y)) {
        (true, true) if step[0].abs() >= step[1].abs() => along_x,
        (true, true) | (false, true) => along_y,
        (true, false) => along_x,
        (false, false) => from,
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct PointSummary {
    pub success_rate: f64,
    pub episodes: usize,
    pub mean_route_m: f64,
    pub mean_collisions: f64,
    pub mean_localization_error_nodes: f64,
    pub runs: Vec<PointEpisode>,
}

/// The random draws of a building's `index`th evaluation episode (route, start, body, samples).
pub fn episode_rng(building_seed: u64, index: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(building_seed.wrapping_mul(1_000_003) ^ index)
}

/// `episodes_per_building` episodes in each of buildings `seed`, `seed + 1`, … generated with
/// `building` (their family and views).
pub fn evaluate(
    model: &Nomad,
    buildings: usize,
    seed: u64,
    building: &BuildingConfig,
    episodes_per_building: usize,
    config: &PointRobotConfig,
    progress: bool,
) -> Result<PointSummary, NavError> {
    config.validate()?;
    let total = buildings * episodes_per_building;
    let bar = if progress { indicatif::ProgressBar::new(total as u64) } else { indicatif::ProgressBar::hidden() };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} point-robot episodes | {msg} | {eta} left")
            .expect("a valid template"),
    );
    let mut runs = Vec::with_capacity(total);
    for b in 0..buildings as u64 {
        let generated = Building::generate(seed + b, building.clone());
        for e in 0..episodes_per_building as u64 {
            runs.push(episode(model, &generated, config, &mut episode_rng(seed + b, e))?);
            let successes = runs.iter().filter(|r| r.success).count();
            bar.set_message(format!("{successes}/{} reached", runs.len()));
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let n = runs.len().max(1) as f64;
    Ok(PointSummary {
        success_rate: runs.iter().filter(|r| r.success).count() as f64 / n,
        episodes: runs.len(),
        mean_route_m: runs.iter().map(|r| r.route_m).sum::<f64>() / n,
        mean_collisions: runs.iter().map(|r| r.collisions as f64).sum::<f64>() / n,
        mean_localization_error_nodes: runs.iter().map(|r| r.localization_error_nodes).sum::<f64>() / n,
        runs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_into_a_wall_slides_along_it() {
        // 2 m × 2 m at 0.1 m, a wall along x = 1.0–1.1 m; a body of no width.
        let walls = crate::walled_grid(20, 10, 0..20);
        let slid = slide(&walls, &walls, 0.0, [0.9, 0.5], [1.05, 0.6]);
        assert!((slid[0] - 0.9).abs() < 1e-12 && (slid[1] - 0.6).abs() < 1e-12, "{slid:?}");
        // Straight into it: nothing to slide along.
        assert_eq!(slide(&walls, &walls, 0.0, [0.9, 0.5], [1.05, 0.5]), [0.9, 0.5]);
    }

    #[test]
    fn a_body_pushing_past_a_door_jamb_slides_round_it_into_the_doorway() {
        // The wall along x = 1.0–1.1 m ends at y = 1.0 m: the doorway is above it. A body
        // 0.15 m wide, just past the jamb's end and not quite clear of it, steps through the
        // doorway (+x) and toward the wall (-y), as a plan to a sub-goal beyond the wall asks.
        let walls = crate::walled_grid(20, 10, 0..10);
        let grid = walls.inflated(0.15);
        let (from, to) = ([0.93, 1.11], [1.04, 1.06]);
        assert!(!line_is_free(&grid, from, to), "the step must be blocked for the test to mean anything");
        let slid = slide(&walls, &grid, 0.15, from, to);
        // Round the corner, through the doorway and away from the jamb: the axis-aligned parts
        // of the step are both blocked, so sliding along the wall's faces would stay put.
        assert!(slid[0] > from[0] + 0.03 && slid[1] > from[1], "{slid:?}");
        assert!(line_is_free(&grid, from, slid));
    }
}
