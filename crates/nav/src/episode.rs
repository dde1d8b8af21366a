//! One navigation episode in the building: a planner choosing waypoints at 4 Hz, the waypoint
//! controller and the locomotion policy at 50 Hz, MuJoCo at 200 Hz, with the paper's outcome
//! measures and, if asked, videos.

use std::path::{Path, PathBuf};

use quadnav_loco::play::steps_per_frame;
use quadnav_loco::video::{VideoFormat, VideoOptions, VideoWriter};
use quadnav_physics::render::Renderer;
use quadnav_world::OccupancyGrid;
use quadnav_world::occupancy::ClearanceMap;
use quadnav_world::scene::{CameraMount, floor_geoms};
use quadnav_world::sensors::{CollisionCounter, Fisheye, obstacles_seen};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::NavError;
use crate::controller::{Avoidance, WaypointController, to_robot_frame};
use crate::topological::{Action, Surroundings, TopologicalNavigator};
use crate::walker::{POLICY_DT, Walker};

/// Where an episode's waypoints come from.
pub enum Guide<'a> {
    /// The centred route on an inflated occupancy grid (`ClearanceMap::centred_path`),
    /// replanned at every planner step: what a perfect planner would do, the stack's upper
    /// bound.
    Expert(ClearanceMap<'a>),
    /// NoMaD over a topological graph, from the robot's own fisheye frames.
    Nomad(Box<NomadGuide<'a>>),
}

pub struct NomadGuide<'a> {
    pub navigator: TopologicalNavigator<'a>,
    pub fisheye: Fisheye,
    /// What the odometry reports of each displacement (1: all of it).
    pub odometry_scale: f64,
    /// The clearance around the base a clear sample keeps (m, `SampleChoice::Clear`).
    pub clearance_m: f64,
    pub rng: ChaCha8Rng,
    /// Where the robot was at the last plan that navigated (its odometry).
    pub last_position: Option<[f64; 2]>,
}

/// The waypoint of the chosen sample the controller heads for: four frames ahead, 0.5 m at
/// the training data's spacing, so that the controller's speed (1 m/s per metre) is the data's
/// 0.5 m/s and the frames it sees are spaced as in training (NoMaD's own default is the
/// third waypoint, for its robots' spacing).
const NOMAD_WAYPOINT: usize = 3;

impl Guide<'_> {
    /// The next waypoint (world frame) for the robot at `position` facing `yaw`, and whether
    /// the planner believes it is at the goal.
    fn waypoint(
        &mut self,
        walker: &mut Walker,
        camera: &CameraMount,
        goal: [f64; 2],
    ) -> Result<(Option<[f64; 2]>, bool), NavError> {
        let (p, yaw) = walker.pose();
        match self {
            Guide::Expert(clearance) => {
                let waypoint = clearance.centred_path([p[0], p[1]], goal).map(|route| {
                    let ahead = ((LOOKAHEAD_M / clearance.grid.resolution) as usize).min(route.len() - 1);
                    route[ahead]
                });
                Ok((waypoint, false))
            }
            Guide::Nomad(guide) => {
                let pose = camera.pose(walker.robot_sim());
                let frame = guide.fisheye.render(walker.robot_sim_mut().sim_mut(), pose)?;
                guide.navigator.report_position([p[0], p[1]]);
                if let Some(q) = guide.last_position {
                    let scale = guide.odometry_scale;
                    guide.navigator.report_motion([scale * (p[0] - q[0]), scale * (p[1] - q[1])]);
                }
                let (spacing, clearance_m) = (guide.navigator.spacing(), guide.clearance_m);
                let action = guide.navigator.plan(&frame, yaw, &mut guide.rng, || {
                    Surroundings::scan(walker.robot_sim_mut().sim_mut(), pose, [p[0], p[1]], spacing, clearance_m)
                })?;
                let decision = match action {
                    Action::Turn { heading, .. } => {
                        let turn_toward = [p[0] + TURN_POINT_M * heading.cos(), p[1] + TURN_POINT_M * heading.sin()];
                        return Ok((Some(turn_toward), false));
                    }
                    Action::Follow(decision) => decision,
                };
                guide.last_position = Some([p[0], p[1]]);
                let sample = decision.waypoints();
                let w = sample[NOMAD_WAYPOINT.min(sample.len() - 1)];
                let (x, y) = (f64::from(w[0]) * spacing, f64::from(w[1]) * spacing);
                let world = [p[0] + x * yaw.cos() - y * yaw.sin(), p[1] + x * yaw.sin() + y * yaw.cos()];
                Ok((Some(world), decision.at_goal))
            }
        }
    }

    /// Whether the robot is still turning on the spot before navigating.
    fn looking_around(&self) -> bool {
        match self {
            Guide::Expert(_) => false,
            Guide::Nomad(guide) => guide.navigator.looking_around(),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Guide::Expert(_) => "expert",
            Guide::Nomad(_) => "NoMaD",
        }
    }
}

/// How far ahead of the robot, toward the heading it turns to, the look-around's waypoint is
/// (m): near enough that the controller turns on the spot.
const TURN_POINT_M: f64 = 0.3;

/// How near the body's footprint an obstacle may come before the controller steers away
/// (m, `Avoidance`; 0 turns it off): the sample choice's clearance, `CLEAR_MARGIN_M`.
pub const AVOID_MARGIN_M: f64 = crate::topological::CLEAR_MARGIN_M;

/// Policy steps per planner step: 50 Hz / 12.5 = 4 Hz.
pub const PLAN_EVERY: usize = 12;
/// The waypoint the expert heads for: this far along its route (m).
const LOOKAHEAD_M: f64 = 1.0;
/// Stuck: less than this progress toward the goal (m along its shortest route), or for
/// `StuckTest::Stalled` this little motion, over the window (s), counted from the end of
/// NoMaD's look-around.
const STUCK_PROGRESS_M: f64 = 0.5;
const STUCK_WINDOW_S: f64 = 20.0;
/// The look-around's turn on the spot holds the stuck window open for at most this long (s): a
/// body that has not turned a full circle by then barely turns, and is judged as any other.
const LOOK_AROUND_GRACE_S: f64 = 60.0;

/// Whether the stuck window starts afresh at this plan: while the robot still looks around,
/// within its grace.
fn holds_stuck_window(looking_around: bool, seconds: f64) -> bool {
    looking_around && seconds < LOOK_AROUND_GRACE_S
}

/// When an episode ends as stuck.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StuckTest {
    /// No progress along the shortest route to the goal over the window: a robot that walks
    /// the wrong way ends too (ours, stricter than the paper, and quick to evaluate).
    #[default]
    NoProgress,
    /// The base stays within `STUCK_PROGRESS_M` of where it is over the window: pinned on an
    /// obstacle, the paper's "irrecoverably stuck". A robot that wanders walks on to the time
    /// limit.
    Stalled,
}

impl std::str::FromStr for StuckTest {
    type Err = NavError;
    fn from_str(s: &str) -> Result<Self, NavError> {
        match s {
            "no-progress" | "no_progress" => Ok(Self::NoProgress),
            "stalled" => Ok(Self::Stalled),
            other => Err(NavError::Invalid(format!("unknown stuck test '{other}' (no-progress or stalled)"))),
        }
    }
}

/// When an episode ends, besides a fall.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct EpisodeEnd {
    /// Arrived: within this of the goal (m).
    pub within_m: f64,
    pub max_seconds: f64,
    pub stuck: StuckTest,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// The paper's success: within 5 m of the goal at some point.
    pub reached_5m: bool,
    pub reached_1m: bool,
    /// Simulated time when it first came within 5 m (s): where the paper's episode ends.
    pub within_5m_s: Option<f64>,
    pub final_distance_m: f64,
    pub seconds: f64,
    pub collisions: usize,
    /// When each collision began (s).
    pub collision_s: Vec<f64>,
    /// Collisions before it first came within 5 m (all of them if it never did): the paper's
    /// episode ends at success.
    pub collisions_to_5m: usize,
    pub fell: bool,
    pub stuck: bool,
    /// When `StuckTest::NoProgress` ended the episode, or would have (s).
    pub no_progress_s: Option<f64>,
    /// Whether the planner itself (NoMaD's distance head on the last graph node) judged the
    /// robot at the goal at some point; always false for the expert.
    pub planner_at_goal: bool,
    /// The base's track (m), one point per planner step.
    pub path: Vec<[f64; 2]>,
    /// The length of the planar path the base walked (m): along `path` and on to where the
    /// episode ended (to the last plan for a fall, which puts the robot back at its start).
    /// Sampled at the planner's rate, so the trunk's sway within a stride does not count.
    pub path_m: f64,
    /// NoMaD's localization at each plan, as the node localized at and the node taken nearest
    /// the true position (empty for the expert).
    pub localized: Vec<[usize; 2]>,
}

impl EpisodeResult {
    fn starting(distance_m: f64) -> Self {
        Self {
            reached_5m: false,
            reached_1m: false,
            within_5m_s: None,
            final_distance_m: distance_m,
            seconds: 0.0,
            collisions: 0,
            collision_s: Vec::new(),
            collisions_to_5m: 0,
            fell: false,
            stuck: false,
            no_progress_s: None,
            planner_at_goal: false,
            path: Vec::new(),
            path_m: 0.0,
            localized: Vec::new(),
        }
    }

    /// The robot `d` metres from the goal at `self.seconds`: the first time within 5 m is the
    /// paper's success, and the collisions so far are those before it.
    fn observe_distance(&mut self, d: f64) {
        self.final_distance_m = d;
        if d <= 5.0 && !self.reached_5m {
            self.reached_5m = true;
            self.within_5m_s = Some(self.seconds);
            self.collisions_to_5m = self.collision_s.len();
        }
        self.reached_1m |= d <= 1.0;
    }

    /// The episode over with `collisions` counted: one that never came within 5 m had all of
    /// them before the paper's success.
    fn close(&mut self, collisions: usize) {
        self.collisions = collisions;
        if !self.reached_5m {
            self.collisions_to_5m = collisions;
        }
    }

    /// The robot's path (green) and where it collided (orange markers) over `map`.
    pub fn draw(&self, map: &mut quadnav_world::map::Map) {
        map.draw_path(&self.path, 1);
        let plan_s = PLAN_EVERY as f64 * POLICY_DT;
        for t in &self.collision_s {
            if let Some(&at) = self.path.get((t / plan_s) as usize).or(self.path.last()) {
                map.draw_marker(at, 3);
            }
        }
    }
}

/// Where to write the episode's videos: the robot's fisheye view (4 Hz) and a chase camera.
pub struct Videos {
    pub fisheye: PathBuf,
    pub chase: PathBuf,
    /// The chase camera's video; the fisheye's takes its format, at the camera's size and the
    /// planner's rate.
    pub chase_video: VideoOptions,
}

/// The chase camera's video unless told otherwise: a GIF of 320 × 240 at 10 frames per second.
pub const CHASE_VIDEO: VideoOptions =
    VideoOptions { format: VideoFormat::Gif, width: 320, height: 240, frames_per_second: 10 };

/// Fisheye frames per second: one per plan.
const FISHEYE_FPS: usize = 4;

/// Metres still to walk from `p` to the goal along `field` (`grid`'s shortest routes to it). A
/// robot nearer an obstacle than the grid's inflation stands on an occupied cell, so the
/// nearest reachable cell within half a metre stands in for it, and `fallback` where none is.
fn route_distance(grid: &OccupancyGrid, field: &[f64], p: [f64; 2], fallback: f64) -> f64 {
    const REACH: i32 = 5;
    let offsets = (-REACH..=REACH).flat_map(|r| (-REACH..=REACH).map(move |c| (c, r)));
    let best = offsets
        .filter_map(|(c, r)| {
            let cell = grid.cell(p[0] + f64::from(c) * grid.resolution, p[1] + f64::from(r) * grid.resolution)?;
            let centre = grid.centre(cell);
            Some(field[cell] + (centre[0] - p[0]).hypot(centre[1] - p[1]))
        })
        .fold(f64::INFINITY, f64::min);
    if best.is_finite() { best } else { fallback }
}

/// Over one stuck window's plans (metres still to walk, base position; the last is now):
/// whether the robot made no progress along the route, and whether its base stalled.
fn window_verdict(recent: &[(f64, [f64; 2])]) -> (bool, bool) {
    let (Some(&(before, _)), Some(&(now, here))) = (recent.first(), recent.last()) else {
        return (false, false);
    };
    let stalled = recent.iter().all(|(_, q)| (q[0] - here[0]).hypot(q[1] - here[1]) < STUCK_PROGRESS_M);
    (before - now < STUCK_PROGRESS_M, stalled)
}

/// Drives the walker to `goal` with waypoints from `guide` until it is within `end.within_m` of
/// the goal, falls, is stuck (`end.stuck`, progress measured along the shortest route on
/// `grid`) or runs out of `end.max_seconds` of simulated time, the controller keeping the body
/// `avoid_margin_m` off what the depth scan sees (`AVOID_MARGIN_M`; 0: not at all). The
/// simulation waits for each plan, so planning never costs the control loop simulated time.
pub fn episode(
    walker: &mut Walker,
    guide: &mut Guide,
    grid: &OccupancyGrid,
    goal: [f64; 2],
    end: EpisodeEnd,
    avoid_margin_m: f64,
    videos: Option<&Videos>,
) -> Result<EpisodeResult, NavError> {
    let (vx_max, vy_max, wz_max) = walker.speed_range();
    let mut controller = WaypointController::new(vx_max, wz_max);
    let [half_length, half_width] = walker.footprint();
    let mut avoidance = Avoidance::new(avoid_margin_m, half_length, half_width);
    let camera = CameraMount::new(walker.robot(), walker.robot_sim());
    let feet = *walker.robot_sim().foot_geoms();
    let floor = floor_geoms(walker.robot_sim().sim().model());
    let mut collisions = CollisionCounter::new(walker.robot_sim().sim(), &feet, &floor);
    let mut recording = match videos {
        Some(v) => Some(Recording::new(walker, v)?),
        None => None,
    };
    let distance = |p: [f64; 3]| (p[0] - goal[0]).hypot(p[1] - goal[1]);
    let field = grid.distances_from(goal[0], goal[1]);
    let mut result = EpisodeResult::starting(distance(walker.pose().0));
    let mut waypoint = None;
    // Per plan since the look-around: the metres still to walk and where the base was.
    let mut progress: Vec<(f64, [f64; 2])> = Vec::new();
    let steps = (end.max_seconds / POLICY_DT) as usize;
    for step in 0..steps {
        let (p, yaw) = walker.pose();
        let d = distance(p);
        result.observe_distance(d);
        if d <= end.within_m {
            break;
        }
        if step % PLAN_EVERY == 0 {
            result.path.push([p[0], p[1]]);
            // The window starts once the robot navigates: turning on the spot to look around
            // (12 s and more for a slow-turning body) is not being stuck.
            if holds_stuck_window(guide.looking_around(), result.seconds) {
                progress.clear();
            }
            let here = [p[0], p[1]];
            progress.push((route_distance(grid, &field, here, d), here));
            let window = (STUCK_WINDOW_S / (PLAN_EVERY as f64 * POLICY_DT)) as usize;
            if let Some(first) = progress.len().checked_sub(window + 1) {
                let (no_progress, stalled) = window_verdict(&progress[first..]);
                if no_progress && result.no_progress_s.is_none() {
                    result.no_progress_s = Some(result.seconds);
                }
                result.stuck = match end.stuck {
                    StuckTest::NoProgress => no_progress,
                    StuckTest::Stalled => stalled,
                };
                if result.stuck {
                    break;
                }
            }
            if avoid_margin_m > 0.0 {
                let eye = camera.pose(walker.robot_sim());
                let seen = obstacles_seen(walker.robot_sim_mut().sim_mut(), eye);
                avoidance.remember(result.seconds, seen);
            }
            let (next, at_goal) = guide.waypoint(walker, &camera, goal)?;
            waypoint = next;
            result.planner_at_goal |= at_goal;
            if let Some(r) = recording.as_mut() {
                r.fisheye_frame(walker, &camera)?;
            }
        }
        let command = match waypoint {
            Some(w) => {
                let heading_for = controller.command(to_robot_frame(w, [p[0], p[1]], yaw), POLICY_DT);
                avoidance.adjust(heading_for, [p[0], p[1]], yaw, vy_max)
            }
            None => [0.0; 3],
        };
        let ending = walker.step(command)?;
        result.seconds = (step + 1) as f64 * POLICY_DT;
        for _ in 0..collisions.update(walker.robot_sim().sim()) {
            result.collision_s.push(result.seconds);
        }
        if let Some(r) = recording.as_mut()
            && step % r.chase_every == 0
        {
            r.chase_frame(walker)?;
        }
        if ending.is_some() {
            result.fell = true;
            break;
        }
    }
    result.close(collisions.count);
    let end_point = (!result.fell).then(|| {
        let (p, _) = walker.pose();
        [p[0], p[1]]
    });
    result.path_m = path_length(result.path.iter().copied().chain(end_point));
    if let Guide::Nomad(nomad) = guide {
        result.localized = std::mem::take(&mut nomad.navigator.trace);
    }
    if let Some(r) = recording {
        r.finish()?;
    }
    Ok(result)
}

/// The length of a polyline (m).
fn path_length(points: impl IntoIterator<Item = [f64; 2]>) -> f64 {
    let mut points = points.into_iter();
    let Some(mut last) = points.next() else { return 0.0 };
    points
        .map(|p| {
            let step = (p[0] - last[0]).hypot(p[1] - last[1]);
            last = p;
            step
        })
        .fold(0.0, |total, step| total + step)
}

struct Recording {
    fisheye: Fisheye,
    fisheye_video: VideoWriter,
    chase: Renderer,
    chase_video: VideoWriter,
    /// Policy steps between chase frames.
    chase_every: usize,
}

impl Recording {
    fn new(walker: &Walker, videos: &Videos) -> Result<Self, NavError> {
        let fisheye = Fisheye::paper(walker.robot_sim().sim())?;
        let size = fisheye.size as u32;
        let chase = videos.chase_video;
        let fisheye_options = VideoOptions { width: size, height: size, frames_per_second: FISHEYE_FPS, ..chase };
        let chase_every = steps_per_frame(chase.frames_per_second);
        let chase_options = VideoOptions { frames_per_second: (50 / chase_every).max(1), ..chase };
        Ok(Self {
            fisheye_video: VideoWriter::create(&videos.fisheye, &fisheye_options)?,
            fisheye,
            chase: Renderer::new(walker.robot_sim().sim(), chase.width, chase.height)?,
            chase_video: VideoWriter::create(&videos.chase, &chase_options)?,
            chase_every,
        })
    }

    fn finish(self) -> Result<(), NavError> {
        self.fisheye_video.finish()?;
        Ok(self.chase_video.finish()?)
    }

    fn fisheye_frame(&mut self, walker: &mut Walker, camera: &CameraMount) -> Result<(), NavError> {
        let pose = camera.pose(walker.robot_sim());
        let image = self.fisheye.render(walker.robot_sim_mut().sim_mut(), pose)?;
        Ok(self.fisheye_video.frame(image.as_raw())?)
    }

    fn chase_frame(&mut self, walker: &mut Walker) -> Result<(), NavError> {
        let sim = walker.robot_sim_mut();
        let body = sim.base_body();
        // From behind: a MuJoCo camera at azimuth a looks along a.
        let yaw = quadnav_physics::math::heading(sim.base_quat());
        let rgb = self.chase.chase(sim.sim_mut(), body, 1.6, yaw.to_degrees(), -20.0)?;
        Ok(self.chase_video.frame(&rgb)?)
    }
}

/// `videos` in `dir` named after `name`, the chase camera's as `chase_video` says.
pub fn videos_in(dir: &Path, name: &str, chase_video: VideoOptions) -> Videos {
    let ext = chase_video.format.extension();
    Videos {
        fisheye: dir.join(format!("{name}_fisheye.{ext}")),
        chase: dir.join(format!("{name}_chase.{ext}")),
        chase_video,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_walking_away_makes_no_progress_but_only_a_pinned_one_is_stalled() {
        let walk = |from: f64, step: f64, still: f64| -> Vec<(f64, [f64; 2])> {
            (0..=80).map(|i| (from + still * f64::from(i), [step * f64::from(i), 0.0])).collect()
        };
        // Walking 8 m down a corridor away from the goal.
        assert_eq!(window_verdict(&walk(20.0, 0.1, 0.1)), (true, false));
        // Pressed against a wall, trembling by a few centimetres.
        assert_eq!(window_verdict(&walk(20.0, 0.001, 0.0)), (true, true));
        // Walking toward the goal.
        assert_eq!(window_verdict(&walk(20.0, 0.1, -0.1)), (false, false));
        assert_eq!(window_verdict(&[]), (false, false));
    }

    /// A scripted walk: 6.005 m from the goal at 0.5 m/s straight toward it, a wall bumped at
    /// 1.2 s and a chair at 10.04 s, stopping 1.5 m short; then one that never gets there.
    #[test]
    fn a_scripted_episode_counts_what_the_protocol_reports() {
        let mut result = EpisodeResult::starting(6.005);
        let mut counted = 0;
        for step in 0..520 {
            result.observe_distance((6.005 - 0.5 * result.seconds).max(1.5));
            result.seconds = (step + 1) as f64 * POLICY_DT;
            if step == 59 || step == 501 {
                result.collision_s.push(result.seconds);
                counted += 1;
            }
        }
        result.close(counted);
        assert!(result.reached_5m && !result.reached_1m);
        // 1.005 m takes 2.01 s: the first observation after that, at 2.02 s, is within 5 m.
        let t = result.within_5m_s.unwrap();
        assert!((t - 2.02).abs() < 1e-9, "{t}");
        assert!((result.collision_s[0] - 1.2).abs() < 1e-9 && (result.collision_s[1] - 10.04).abs() < 1e-9);
        assert_eq!((result.collisions, result.collisions_to_5m), (2, 1), "the wall before 5 m, the chair after");
        assert!((result.final_distance_m - 1.5).abs() < 1e-12);

        let mut lost = EpisodeResult::starting(6.0);
        for step in 0..100 {
            lost.observe_distance(6.0 + 0.01 * f64::from(step));
            lost.seconds = f64::from(step + 1) * POLICY_DT;
        }
        lost.collision_s = vec![0.5, 1.0, 1.5];
        lost.close(3);
        assert!(!lost.reached_5m && lost.within_5m_s.is_none());
        assert_eq!(lost.collisions_to_5m, 3, "never within 5 m: every collision counts");
    }

    #[test]
    fn looking_around_holds_the_stuck_window_only_within_its_grace() {
        assert!(holds_stuck_window(true, 0.0));
        assert!(holds_stuck_window(true, LOOK_AROUND_GRACE_S - 0.1));
        // Still turning a minute on: the window runs, so 300 s of looking around end as stuck.
        assert!(!holds_stuck_window(true, LOOK_AROUND_GRACE_S));
        assert!(!holds_stuck_window(true, 300.0));
        assert!(!holds_stuck_window(false, 0.0));
    }

    #[test]
    fn progress_is_measured_along_the_route_round_a_wall() {
        // 3 m × 3 m at 0.1 m, a wall along x = 1.5 m from y = 0 to 2.5 m; the goal behind it.
        let grid = crate::walled_grid(30, 15, 0..25);
        let goal = [2.5, 0.5];
        let field = grid.distances_from(goal[0], goal[1]);
        let here = [0.5, 0.5];
        let straight = (here[0] - goal[0]).hypot(here[1] - goal[1]);
        let around = route_distance(&grid, &field, here, straight);
        // Up past the wall's end and down again: about 2 × 2.1 m + 1 m, not the 2 m straight.
        assert!(around > 4.5 && around < 5.6, "{around}");
        // Walking up beside the wall brings the robot closer along the route, though not in a
        // straight line.
        let higher = route_distance(&grid, &field, [0.5, 2.0], straight);
        assert!(higher < around - 1.0, "{higher} vs {around}");
        // On the wall itself the nearest free cell stands in; with no grid cell reachable, the
        // fallback.
        assert!(route_distance(&grid, &field, [1.55, 1.0], 9.0).is_finite());
        let nowhere = vec![f64::INFINITY; 900];
        assert_eq!(route_distance(&grid, &nowhere, here, 7.0), 7.0);
    }
}
