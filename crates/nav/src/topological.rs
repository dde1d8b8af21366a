//! NoMaD's deployment over long routes: a topological graph of camera frames recorded along a
//! prior traversal, localization against the nodes near the last position with the temporal
//! distance head, and the next node as the sub-goal until the final image is reached.

use image::RgbImage;
use quadnav_planner::Nomad;
use quadnav_planner::plan::{Plan, StreamingPlanner};
use quadnav_world::Scene;
use quadnav_world::sensors::{CameraPose, Fisheye, depth_scan, scan_obstacles};
use rand::Rng;

use crate::NavError;
use crate::expert::Route;

/// The fisheye frames along `route` from the camera of the robot in `scene`: the prior
/// traversal of NoMaD's deployment, as if someone had walked the robot there once.
pub fn record_traversal(scene: &mut Scene, camera: &mut Fisheye, route: &Route) -> Result<Vec<RgbImage>, NavError> {
    route.positions.iter().zip(&route.yaws).map(|(&p, &yaw)| Ok(scene.view(camera, p, yaw)?)).collect()
}

pub struct TopologicalGraph {
    pub images: Vec<RgbImage>,
    /// Where each image was taken, as the odometry of the walk that recorded them measured:
    /// filtered localization reads the steps between them, true-position localization and the
    /// reports the positions.
    pub positions: Vec<[f64; 2]>,
}

impl TopologicalGraph {
    /// One node every `every` frames of a traversal, its last frame always a node (the goal).
    pub fn from_traversal(frames: &[RgbImage], positions: &[[f64; 2]], every: usize) -> Self {
        let last = frames.len().saturating_sub(1);
        let mut keep: Vec<usize> = (0..frames.len()).step_by(every.max(1)).collect();
        if keep.last() != Some(&last) {
            keep.push(last);
        }
        Self {
            images: keep.iter().map(|&i| frames[i].clone()).collect(),
            positions: keep.iter().map(|&i| positions[i]).collect(),
        }
    }

    pub fn goal(&self) -> usize {
        self.images.len() - 1
    }

    /// The traversal's heading at its first node (rad, the recording walk's odometry frame).
    pub fn start_heading(&self) -> f64 {
        self.positions.get(1).map_or(0.0, |&next| {
            let first = self.positions[0];
            (next[1] - first[1]).atan2(next[0] - first[0])
        })
    }

    /// The traversal's step from `node` to the next one (from the one before, at the last).
    fn edge(&self, node: usize) -> [f64; 2] {
        let last = self.positions.len().saturating_sub(1);
        let from = node.min(last.saturating_sub(1));
        match (self.positions.get(from), self.positions.get(from + 1)) {
            (Some(a), Some(b)) => [b[0] - a[0], b[1] - a[1]],
            _ => [0.0, 0.0],
        }
    }

    /// The node among `nodes` taken nearest `position`.
    pub fn nearest_node(&self, position: [f64; 2], nodes: std::ops::RangeInclusive<usize>) -> usize {
        let away = |n: &usize| {
            let q = self.positions[*n];
            (q[0] - position[0]).hypot(q[1] - position[1])
        };
        nodes.min_by(|a, b| away(a).total_cmp(&away(b))).unwrap_or(0)
    }
}

/// NoMaD's `navigate.py` constants: nodes searched on each side of the last localization, and
/// the predicted distance (frames) below which a node counts as reached.
pub const SEARCH_RADIUS: usize = 4;
pub const CLOSE_THRESHOLD: f32 = 3.0;

/// How the navigator finds where it is on the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Localization {
    /// NoMaD's: the distance head's prediction to each node nearby; the closest wins, and the
    /// sub-goal moves on once it is within `CLOSE_THRESHOLD` frames.
    DistanceHead,
    /// The distance head's predictions as the observations of a Bayes filter over the nodes
    /// (not NoMaD's): a belief moved at each plan by the odometry's displacement along the
    /// traversal's step at the robot's node (`report_motion`; walking back moves it back,
    /// walking across the route not at all) and weighed by exp(−distance / `FILTER_SCALE`),
    /// distances beyond `FILTER_SATURATION` alike; its most probable node is the robot's, the
    /// sub-goal `FILTERED_SUBGOAL_AHEAD` nodes after it. One wrong argmin no longer moves the
    /// robot's node, which NoMaD's localization lets run ahead of the robot or fall behind it,
    /// and a sub-goal behind the robot turns it around.
    Filtered,
    /// The node whose image differs least from the current frame (mean squared difference of
    /// 32 × 32 grey thumbnails); the sub-goal is always the next node. For weights whose
    /// distance head has not learned (docs/planner.md).
    ImageSimilarity,
    /// The node nearest the robot's true position (only a simulator knows it); the sub-goal is
    /// always the next node. An upper bound that tells the waypoints' failures from
    /// localization's.
    TruePosition,
}

impl std::str::FromStr for Localization {
    type Err = NavError;
    fn from_str(s: &str) -> Result<Self, NavError> {
        match s {
            "distance" | "distance_head" => Ok(Self::DistanceHead),
            "filtered" => Ok(Self::Filtered),
            "similarity" | "image_similarity" => Ok(Self::ImageSimilarity),
            "position" | "true_position" => Ok(Self::TruePosition),
            other => Err(NavError::Invalid(format!(
                "unknown localization '{other}' (distance, filtered, similarity or position)"
            ))),
        }
    }
}

/// Which of a plan's samples the robot follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleChoice {
    /// NoMaD's: the first sample, a random draw among the diffusion policy's modes.
    #[default]
    First,
    /// The sample whose waypoints pass nearest the goal's position by the weights'
    /// goal-position probe (the first where they have none): of the modes a robot off its
    /// route is offered, the one toward the sub-goal.
    TowardGoal,
    /// The first sample whose path keeps the body clear of everything the depth scan sees
    /// (`Surroundings`), or the one keeping most clear where none does: NoMaD's choice, made
    /// safe without a map. NoMaD's samples include modes that run into a wall beside the robot,
    /// and the robot that follows one pushes into the wall instead of walking on.
    Clear,
    /// Of the clear samples (as `Clear`), the one whose last waypoint lies most nearly the way
    /// the recorded traversal goes on from the robot to the sub-goal
    /// (`TopologicalNavigator::route_ahead`; not NoMaD's: it reads the traversal's odometry,
    /// which the filter already keeps). NoMaD's first clear sample
    /// often misses a turn the sub-goal's image asks for while another sample takes it.
    AlongRoute,
}

impl SampleChoice {
    /// `around` is called (the depth scan taken) only for the choices that read it; `route` is
    /// the traversal's way ahead in the robot's frame (waypoint units; under `MIN_ROUTE_AHEAD`, none).
    pub fn follow(self, plan: &Plan, route: [f32; 2], around: impl FnOnce() -> Surroundings) -> &[[f32; 2]] {
        let clear_ones = |around: Surroundings| {
            let clearances: Vec<f32> = plan.waypoints.iter().map(|s| around.clearance_of(s)).collect();
            let clear: Vec<usize> = (0..clearances.len()).filter(|&s| clearances[s] >= around.needed).collect();
            if clear.is_empty() {
                vec![(0..clearances.len()).max_by(|&a, &b| clearances[a].total_cmp(&clearances[b])).unwrap_or(0)]
            } else {
                clear
            }
        };
        match self {
            Self::TowardGoal => plan.toward_goal().unwrap_or(&plan.waypoints[0]),
            Self::First => &plan.waypoints[0],
            Self::Clear => &plan.waypoints[clear_ones(around())[0]],
            Self::AlongRoute => {
                let candidates = clear_ones(around());
                let bearing = |a: [f32; 2]| a[1].atan2(a[0]);
                let chosen = if route[0].hypot(route[1]) > MIN_ROUTE_AHEAD {
                    let miss = |&s: &usize| {
                        let last = plan.waypoints[s].last().copied().unwrap_or([1.0, 0.0]);
                        let turn = bearing(last) - bearing(route);
                        turn.sin().atan2(turn.cos()).abs()
                    };
                    candidates.iter().copied().min_by(|a, b| miss(a).total_cmp(&miss(b))).unwrap_or(0)
                } else {
                    candidates[0]
                };
                &plan.waypoints[chosen]
            }
        }
    }
}

/// A way ahead shorter than this (waypoint units, frames of travel) gives no bearing to follow:
/// the robot stands at its sub-goal.
const MIN_ROUTE_AHEAD: f32 = 1.0;

/// The clearance a clear sample keeps beyond the body's half-width (m): the scan's rays are
/// 10° apart, so a corner between two of them a metre away can be 9 cm nearer than either hit,
/// and a walking body's legs swing and its trunk yaws beyond the half-width it stands with. At
/// 0.1 m robots walked along corridor walls brushing them; 0.2 m cut the collisions of 40
/// held-out episodes from 57 to 21 at the same success (docs/results/navigation.md).
pub const CLEAR_MARGIN_M: f64 = 0.2;

/// What the depth scan saw around the robot, in the waypoints' frame and unit (the robot's
/// frame, in frames of the training data's spacing).
#[derive(Clone, Debug, Default)]
pub struct Surroundings {
    pub obstacles: Vec<[f32; 2]>,
    /// The clearance a sample's path keeps from every obstacle to count as clear.
    pub needed: f32,
}

impl Surroundings {
    /// From obstacles in metres in the robot's frame, for waypoints `spacing` metres per unit
    /// and a body that needs `clearance_m` around it.
    pub fn new(obstacles_m: &[[f64; 2]], spacing: f64, clearance_m: f64) -> Self {
        Self {
            obstacles: obstacles_m.iter().map(|o| [(o[0] / spacing) as f32, (o[1] / spacing) as f32]).collect(),
            needed: (clearance_m / spacing) as f32,
        }
    }

    /// What the depth scan from `pose` sees, for waypoints from the robot's `base` facing
    /// `pose.yaw` (the camera sits ahead of the base).
    pub fn scan(
        sim: &mut quadnav_physics::Sim,
        pose: CameraPose,
        base: [f64; 2],
        spacing: f64,
        clearance_m: f64,
    ) -> Self {
        let (sin, cos) = pose.yaw.sin_cos();
        let (ex, ey) = (pose.eye[0] - base[0], pose.eye[1] - base[1]);
        let eye = [cos * ex + sin * ey, -sin * ex + cos * ey];
        let seen = scan_obstacles(&depth_scan(sim, pose), pose);
        let obstacles: Vec<[f64; 2]> = seen.iter().map(|o| [eye[0] + o[0], eye[1] + o[1]]).collect();
        Self::new(&obstacles, spacing, clearance_m)
    }

    /// The least distance from an obstacle to the path from the robot through `sample`'s
    /// waypoints (infinite where the scan saw none).
    fn clearance_of(&self, sample: &[[f32; 2]]) -> f32 {
        let mut path = Vec::with_capacity(sample.len() + 1);
        path.push([0.0f32, 0.0]);
        path.extend_from_slice(sample);
        let to_segment = |o: &[f32; 2], a: [f32; 2], b: [f32; 2]| {
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let length2 = dx * dx + dy * dy;
            let t =
                if length2 > 0.0 { (((o[0] - a[0]) * dx + (o[1] - a[1]) * dy) / length2).clamp(0.0, 1.0) } else { 0.0 };
            (o[0] - a[0] - t * dx).hypot(o[1] - a[1] - t * dy)
        };
        self.obstacles
            .iter()
            .flat_map(|o| path.windows(2).map(move |w| to_segment(o, w[0], w[1])))
            .fold(f32::INFINITY, f32::min)
    }
}

impl std::str::FromStr for SampleChoice {
    type Err = NavError;
    fn from_str(s: &str) -> Result<Self, NavError> {
        match s {
            "first" => Ok(Self::First),
            "toward-goal" | "toward_goal" => Ok(Self::TowardGoal),
            "clear" => Ok(Self::Clear),
            "along-route" | "along_route" => Ok(Self::AlongRoute),
            other => Err(NavError::Invalid(format!(
                "unknown sample choice '{other}' (first, toward-goal, clear or along-route)"
            ))),
        }
    }
}

/// The spread (nodes) of how far the robot's node moves between two plans around the advance
/// its odometry reports: the robot may have walked across the route, or back along it.
const MOTION_SPREAD: f64 = 0.6;
/// Frames of predicted distance that make a node e times less likely (about the distance
/// head's mean error on held-out walks).
const FILTER_SCALE: f32 = 4.0;
/// Predicted distances beyond this (frames) all weigh a node alike. The head is sharp only
/// near a node seen at the heading it was recorded at; beyond that it predicts 10–15 frames to
/// every node, growing along the graph, and weighing those would pull the belief back to the
/// start at every plan.
const FILTER_SATURATION: f32 = 6.0;
/// Filtered localization plans toward the node this many after the robot's: 4–8 frames ahead,
/// inside the 3–20 frames the diffusion policy learned actions for, where the next node is 0–4
/// (0 just as the robot passes a node); and a belief that lags the robot a little, as it does
/// when the odometry under-reads, still plans ahead of it (Go2, 20 episodes: 13 of 20 reached
/// with the odometry exact or 10 % short, against 11 and 7 planning for the next node;
/// docs/results/navigation.md). The head is rarely within `CLOSE_THRESHOLD` of a node the
/// robot stands at (it is sharp only at the node's own heading), so NoMaD's rule would plan
/// for the robot's own node.
const FILTERED_SUBGOAL_AHEAD: usize = 2;
/// The distance the head is trained to give goals it cannot reach (NoMaD's largest label).
const FAR: f32 = 20.0;

/// The belief over `belief.len()` nodes after the robot moved `advance` nodes along the graph.
/// What would move past either end is dropped, not piled on the end node: a wide belief
/// walking back would otherwise put its most probable node at the start.
fn predict(belief: &[f64], advance: f64) -> Vec<f64> {
    let n = belief.len() as isize;
    let (back, reach) = (advance.floor() as isize - 2, advance.ceil() as isize + 2);
    let steps: Vec<(isize, f64)> =
        (back..=reach).map(|k| (k, (-(k as f64 - advance).powi(2) / (2.0 * MOTION_SPREAD.powi(2))).exp())).collect();
    let total: f64 = steps.iter().map(|(_, w)| w).sum();
    let mut moved = vec![0.0; belief.len()];
    for (i, p) in belief.iter().enumerate() {
        for &(step, w) in &steps {
            let to = i as isize + step;
            if (0..n).contains(&to) {
                moved[to as usize] += p * w / total;
            }
        }
    }
    let kept: f64 = moved.iter().sum();
    if kept > 0.0 {
        moved.iter_mut().for_each(|p| *p /= kept);
        moved
    } else {
        belief.to_vec()
    }
}

/// Weighs `belief` by the predicted distances to the nodes from `start` on (the others, and
/// any prediction that is not a number, as if predicted `FAR`) and normalizes it. Every
/// likelihood is at least exp(−`FAR` / `FILTER_SCALE`), so the belief never vanishes.
fn observe(belief: &mut [f64], start: usize, distances: &[f32]) {
    for (n, p) in belief.iter_mut().enumerate() {
        let d = n.checked_sub(start).and_then(|k| distances.get(k)).copied().filter(|d| d.is_finite());
        *p *= f64::from((-d.unwrap_or(FAR).clamp(0.0, FILTER_SATURATION) / FILTER_SCALE).exp());
    }
    let total: f64 = belief.iter().sum();
    belief.iter_mut().for_each(|p| *p /= total);
}

const THUMBNAIL: u32 = 32;

fn thumbnail(image: &RgbImage) -> Vec<f32> {
    let grey = image::imageops::grayscale(image);
    image::imageops::resize(&grey, THUMBNAIL, THUMBNAIL, image::imageops::FilterType::Triangle)
        .pixels()
        .map(|p| f32::from(p[0]) / 255.0)
        .collect()
}

fn difference(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>() / a.len() as f32
}

/// NoMaD's graph starts where the robot does, but the robot may face any way, and a sub-goal
/// behind it is one its waypoints cannot find. Before navigating, the robot turns on the spot
/// once and then faces the heading whose view differed least from the graph's first node
/// (grey thumbnails, as `Localization::ImageSimilarity`), interpolated between the headings it
/// saw: that heading, not the one the robot stops at, fixes the odometry's frame
/// (`TopologicalNavigator::face_start`).
pub struct LookAround {
    first_node: Vec<f32>,
    /// Each heading seen (rad, unwrapped along the turn) and how its view differed.
    seen: Vec<(f64, f32)>,
    last_yaw: Option<f64>,
    facing: Option<f64>,
    done: bool,
}

/// How closely the robot must face the chosen heading before it navigates (rad).
const FACING_TOLERANCE: f64 = 0.2;

impl LookAround {
    pub fn new(graph: &TopologicalGraph) -> Self {
        Self { first_node: thumbnail(&graph.images[0]), seen: Vec::new(), last_yaw: None, facing: None, done: false }
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    /// The heading chosen to navigate from, once the turn is over.
    pub fn chosen_heading(&self) -> Option<f64> {
        self.facing
    }

    /// The heading of the least misfit, refined by a parabola through it and the headings
    /// seen on either side: a plan every 0.24 s of a turn at up to 1 rad/s sees headings a
    /// quarter radian apart, and a robot that starts navigating that far off the first node's
    /// heading walks its whole route at that angle to the odometry's idea of it.
    fn best_heading(&self) -> f64 {
        let best = (0..self.seen.len()).min_by(|&a, &b| self.seen[a].1.total_cmp(&self.seen[b].1)).unwrap_or(0);
        let (h, m) = self.seen[best];
        match (best.checked_sub(1).and_then(|i| self.seen.get(i)), self.seen.get(best + 1)) {
            (Some(&(h0, m0)), Some(&(h2, m2))) => {
                let (m0, m, m2) = (f64::from(m0), f64::from(m), f64::from(m2));
                // Heading steps differ along the turn: fit the parabola through the three points.
                let (d0, d2) = (h0 - h, h2 - h);
                let denominator = d0 * d2 * (d0 - d2);
                if denominator.abs() < 1e-9 {
                    return h;
                }
                let a = (d2 * (m0 - m) - d0 * (m2 - m)) / denominator;
                let b = (d0 * d0 * (m2 - m) - d2 * d2 * (m0 - m)) / denominator;
                if a > 0.0 { h + (-b / (2.0 * a)).clamp(d0.min(d2), d0.max(d2)) } else { h }
            }
            _ => h,
        }
    }

    /// The heading the robot, now facing `yaw` and seeing `frame`, should turn toward (on the
    /// spot), or `None` once it faces the chosen one.
    pub fn heading(&mut self, frame: &RgbImage, yaw: f64) -> Option<f64> {
        let wrap = |a: f64| a.sin().atan2(a.cos());
        if self.done {
            return None;
        }
        if let Some(target) = self.facing {
            self.done = wrap(target - yaw).abs() < FACING_TOLERANCE;
            return (!self.done).then_some(target);
        }
        let unwrapped = self.last_yaw.map_or(yaw, |last| self.seen.last().map_or(yaw, |s| s.0) + wrap(yaw - last));
        self.last_yaw = Some(yaw);
        self.seen.push((unwrapped, difference(&thumbnail(frame), &self.first_node)));
        if (unwrapped - self.seen[0].0).abs() >= std::f64::consts::TAU {
            self.facing = Some(wrap(self.best_heading()));
            return self.heading(frame, yaw);
        }
        Some(yaw + std::f64::consts::FRAC_PI_2)
    }
}

pub struct TopologicalNavigator<'a> {
    planner: StreamingPlanner<'a>,
    graph: &'a TopologicalGraph,
    localization: Localization,
    /// The nodes' thumbnails (image similarity only) and the newest frame's.
    thumbnails: Vec<Vec<f32>>,
    latest: Vec<f32>,
    /// The robot's true position (true-position localization, and the trace).
    position: Option<[f64; 2]>,
    /// At each plan, the node localized at and the node taken nearest the true position (where
    /// it was reported): whether the localization runs ahead of the robot or lags behind.
    pub trace: Vec<[usize; 2]>,
    /// The probability of each node being the robot's, and the odometry's displacement since
    /// the last plan, in the graph's frame (m; filtered localization only).
    belief: Vec<f64>,
    moved: [f64; 2],
    /// Where the odometry has carried the robot since it was localized at `closest` (m, the
    /// graph's frame): the way to the sub-goal starts there, not at the node.
    off_node: [f64; 2],
    /// The odometry's heading minus the graph's (rad), from `face_start`.
    heading_offset: f64,
    /// The node the robot was last localized at.
    pub closest: usize,
}

/// One planning step's outcome.
pub struct Decision {
    pub plan: Plan,
    pub closest: usize,
    pub subgoal: usize,
    /// Predicted distance (frames) to the closest node.
    pub distance: f32,
    /// Localized at the final node, and close to it by the distance head.
    pub at_goal: bool,
}

impl<'a> TopologicalNavigator<'a> {
    pub fn new(model: &'a Nomad, graph: &'a TopologicalGraph, localization: Localization) -> Self {
        let thumbnails = match localization {
            Localization::ImageSimilarity => graph.images.iter().map(thumbnail).collect(),
            Localization::DistanceHead | Localization::Filtered | Localization::TruePosition => Vec::new(),
        };
        let planner = StreamingPlanner::new(model);
        // The robot starts at the first node.
        let mut belief = vec![0.0; graph.images.len()];
        belief[0] = 1.0;
        Self {
            planner,
            graph,
            localization,
            thumbnails,
            latest: Vec::new(),
            position: None,
            belief,
            moved: [0.0, 0.0],
            off_node: [0.0, 0.0],
            heading_offset: 0.0,
            trace: Vec::new(),
            closest: 0,
        }
    }

    /// Where the robot truly is: true-position localization reads it, the others only trace
    /// their error against it.
    pub fn report_position(&mut self, position: [f64; 2]) {
        self.position = Some(position);
    }

    /// The robot, at odometry heading `yaw`, faces the way the traversal left its first node:
    /// this fixes the rotation between its odometry's frame and the graph's.
    pub fn face_start(&mut self, yaw: f64) {
        self.heading_offset = yaw - self.graph.start_heading();
    }

    /// How far the robot moved since the last report (m, its odometry's frame); filtered
    /// localization moves its belief by the part along the traversal.
    pub fn report_motion(&mut self, displacement: [f64; 2]) {
        let (sin, cos) = self.heading_offset.sin_cos();
        let [dx, dy] = displacement;
        let step = [cos * dx + sin * dy, -sin * dx + cos * dy];
        for sum in [&mut self.moved, &mut self.off_node] {
            sum[0] += step[0];
            sum[1] += step[1];
        }
    }

    /// The way from the robot to `decision`'s sub-goal, as the traversal and the odometry since
    /// the robot reached its node put it, in the frame of the robot facing odometry heading
    /// `yaw` (x forward, y left), in the waypoints' unit of `spacing` metres. Past the last node
    /// it points back to the goal.
    pub fn route_ahead(&self, decision: &Decision, yaw: f64, spacing: f64) -> [f32; 2] {
        let (node, to) = (self.graph.positions[decision.closest], self.graph.positions[decision.subgoal]);
        let from = [node[0] + self.off_node[0], node[1] + self.off_node[1]];
        let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
        let (sin, cos) = (yaw - self.heading_offset).sin_cos();
        [((cos * dx + sin * dy) / spacing) as f32, ((-sin * dx + cos * dy) / spacing) as f32]
    }

    /// The nodes the robot moved along the graph since the last plan: its displacement along
    /// the traversal's step at its node, in steps.
    fn take_advance(&mut self) -> f64 {
        let edge = self.graph.edge(self.closest);
        let [x, y] = std::mem::take(&mut self.moved);
        (x * edge[0] + y * edge[1]) / (edge[0] * edge[0] + edge[1] * edge[1]).max(1e-9)
    }

    pub fn push(&mut self, frame: &RgbImage) -> Result<(), NavError> {
        if self.localization == Localization::ImageSimilarity {
            self.latest = thumbnail(frame);
        }
        self.planner.push(frame).map_err(|e| NavError::Invalid(e.to_string()))
    }

    /// Localizes among the nodes within `SEARCH_RADIUS` of the last position and plans toward
    /// the closest node, or the one after it once the closest is within `CLOSE_THRESHOLD` (or,
    /// localizing by image similarity or true position, toward the node after the nearest).
    pub fn decide(&mut self, samples: usize, rng: &mut impl Rng) -> Result<Decision, NavError> {
        let goal = self.graph.goal();
        let start = self.closest.saturating_sub(SEARCH_RADIUS);
        let end = (self.closest + SEARCH_RADIUS).min(goal);
        let argmin = |d: &[f32]| (0..d.len()).min_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(0);
        let plan_error = |e: quadnav_planner::PlannerError| NavError::Invalid(e.to_string());
        let (nearest, subgoal, distance, plan) = match self.localization {
            Localization::ImageSimilarity | Localization::TruePosition => {
                let nearest = if self.localization == Localization::TruePosition {
                    let p = self
                        .position
                        .ok_or_else(|| NavError::Invalid("true-position localization without a position".into()))?;
                    self.graph.nearest_node(p, start..=end)
                } else {
                    let misfit: Vec<f32> =
                        (start..=end).map(|n| difference(&self.latest, &self.thumbnails[n])).collect();
                    start + argmin(&misfit)
                };
                let subgoal = (nearest + 1).min(goal);
                // Only the sub-goal is planned toward, and only the nearest node's distance is
                // reported: two goal encodings instead of the whole window's.
                let goals = [self.graph.images[nearest].clone(), self.graph.images[subgoal].clone()];
                let (distances, plan) = self.planner.plan_among(&goals, |_| 1, samples, rng).map_err(plan_error)?;
                (nearest, subgoal, distances[0], plan)
            }
            Localization::DistanceHead => {
                let window = &self.graph.images[start..=end];
                let pick = |d: &[f32]| {
                    let m = argmin(d);
                    (m + usize::from(d[m] < CLOSE_THRESHOLD)).min(d.len() - 1)
                };
                let (distances, plan) = self.planner.plan_among(window, pick, samples, rng).map_err(plan_error)?;
                let nearest = argmin(&distances);
                (start + nearest, start + pick(&distances), distances[nearest], plan)
            }
            Localization::Filtered => {
                let advance = self.take_advance();
                let moved = predict(&self.belief, advance);
                let most_likely = |b: &[f64]| (0..b.len()).max_by(|&x, &y| b[x].total_cmp(&b[y])).unwrap_or(0);
                let centre = most_likely(&moved);
                let (start, end) = (centre.saturating_sub(SEARCH_RADIUS), (centre + SEARCH_RADIUS).min(goal));
                self.belief = moved;
                let belief = &mut self.belief;
                // (the robot's node, the sub-goal, the predicted distance to the robot's node)
                let mut located = (0, 0, FAR);
                let pick = |d: &[f32]| {
                    observe(belief, start, d);
                    let node = most_likely(belief);
                    let distance = node.checked_sub(start).and_then(|k| d.get(k)).copied().unwrap_or(FAR);
                    let subgoal = (node + FILTERED_SUBGOAL_AHEAD).clamp(start, end);
                    located = (node, subgoal, distance);
                    subgoal - start
                };
                let window = &self.graph.images[start..=end];
                let (_, plan) = self.planner.plan_among(window, pick, samples, rng).map_err(plan_error)?;
                let (node, subgoal, distance) = located;
                (node, subgoal, distance, plan)
            }
        };
        if nearest != self.closest {
            self.off_node = [0.0, 0.0];
        }
        self.closest = nearest;
        let by_head = matches!(self.localization, Localization::DistanceHead | Localization::Filtered);
        let at_goal = nearest == goal && (!by_head || distance < CLOSE_THRESHOLD);
        if let Some(p) = self.position {
            self.trace.push([nearest, self.graph.nearest_node(p, 0..=goal)]);
        }
        Ok(Decision { plan, closest: nearest, subgoal, distance, at_goal })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reference architecture's test weights (random, the authors' layout).
    fn fixture_model() -> Nomad {
        let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../planner/tests/fixtures/nomad_weights_f16.safetensors");
        Nomad::load(&weights).unwrap()
    }

    /// A node every `step` (m) from the origin, each image a different red.
    fn straight_graph(nodes: usize, step: [f64; 2]) -> TopologicalGraph {
        let frames: Vec<RgbImage> =
            (0..nodes).map(|i| RgbImage::from_pixel(8, 8, image::Rgb([(i * 20) as u8, 0, 0]))).collect();
        let positions: Vec<[f64; 2]> = (0..nodes).map(|i| [step[0] * i as f64, step[1] * i as f64]).collect();
        TopologicalGraph::from_traversal(&frames, &positions, 1)
    }

    #[test]
    fn the_filter_moves_its_belief_by_the_odometry_and_weighs_it_by_the_head() {
        let mean = |b: &[f64]| b.iter().enumerate().map(|(i, p)| i as f64 * p).sum::<f64>();
        let mut belief = vec![0.0; 12];
        belief[2] = 1.0;
        // Standing still, the belief spreads but stays; walking 3 nodes' length moves it on 3.
        let still = predict(&belief, 0.0);
        assert!((still.iter().sum::<f64>() - 1.0).abs() < 1e-12 && (mean(&still) - 2.0).abs() < 0.1);
        let walked = predict(&belief, 3.0);
        assert!((walked.iter().sum::<f64>() - 1.0).abs() < 1e-12 && (mean(&walked) - 5.0).abs() < 0.1);
        // The head sees node 6 near (window from node 4): the belief moves toward it, but one
        // observation does not outweigh the odometry.
        let mut observed = walked.clone();
        observe(&mut observed, 4, &[10.0, 10.0, 1.0, 10.0]);
        assert!((observed.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(observed[6] > walked[6] && mean(&observed) > mean(&walked) && mean(&observed) < 6.0);
        // A prediction that is not a number counts as far (as 10 frames do, past the cap), as
        // do the nodes outside the window.
        let mut odd = walked.clone();
        observe(&mut odd, 4, &[f32::NAN, 10.0, 1.0, 10.0]);
        assert!(odd.iter().zip(&observed).all(|(a, b)| (a - b).abs() < 1e-12), "{odd:?}");
        // Far is far: 8 and 15 frames weigh a node alike, so the head's growing predictions
        // along the graph do not pull the belief back.
        let mut far = walked.clone();
        observe(&mut far, 4, &[8.0, 15.0, 12.0, 20.0]);
        assert!(far.iter().zip(&walked).all(|(a, b)| (a - b).abs() < 1e-12), "{far:?}");
        // Walking back moves it back; a wide belief near the start keeps its most probable
        // node where it was, instead of piling what walks past node 0 onto it.
        let back = predict(&walked, -2.0);
        assert!((mean(&back) - 3.0).abs() < 0.1, "{}", mean(&back));
        let wide = (0..60).fold(walked.clone(), |b, _| predict(&b, 0.0));
        let most_likely = |b: &[f64]| (0..b.len()).max_by(|&x, &y| b[x].total_cmp(&b[y])).unwrap();
        let walked_back = predict(&wide, -1.0);
        assert_eq!(most_likely(&walked_back), 4);
        assert!((walked_back.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_odometry_moves_the_robot_along_the_graph_in_the_graph_frame() {
        let model = fixture_model();
        // Nodes 0.5 m apart along +y: the traversal left its start heading π/2.
        let graph = straight_graph(6, [0.0, 0.5]);
        assert!((graph.start_heading() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let mut navigator = TopologicalNavigator::new(&model, &graph, Localization::Filtered);
        // The robot's odometry has the first node's heading at 0: the graph's +y is its +x.
        navigator.face_start(0.0);
        navigator.report_motion([0.5, 0.0]);
        navigator.report_motion([0.25, 0.0]);
        assert!((navigator.take_advance() - 1.5).abs() < 1e-9);
        // Across the route: no advance; back: a negative one.
        navigator.report_motion([0.0, 0.4]);
        assert!(navigator.take_advance().abs() < 1e-9);
        navigator.report_motion([-0.5, 0.0]);
        assert!((navigator.take_advance() + 1.0).abs() < 1e-9);
        assert_eq!(navigator.take_advance(), 0.0, "taken once");
        // A robot 0.25 m past node 1, the sub-goal node 3: the route goes on 0.75 m along the
        // graph's +y, ahead of the robot facing the odometry's 0, on its right facing π/2.
        let mut navigator = TopologicalNavigator::new(&model, &graph, Localization::Filtered);
        navigator.face_start(0.0);
        navigator.closest = 1;
        navigator.report_motion([0.25, 0.0]);
        let plan = Plan { waypoints: Vec::new(), distance: None, goal_position: None };
        let decision = Decision { plan, closest: 1, subgoal: 3, distance: 0.0, at_goal: false };
        // In waypoint units of 0.125 m: 6 ahead.
        let ahead = navigator.route_ahead(&decision, 0.0, 0.125);
        assert!((ahead[0] - 6.0).abs() < 1e-5 && ahead[1].abs() < 1e-5, "{ahead:?}");
        let right = navigator.route_ahead(&decision, std::f64::consts::FRAC_PI_2, 0.125);
        assert!(right[0].abs() < 1e-5 && (right[1] + 6.0).abs() < 1e-5, "{right:?}");
    }

    #[test]
    fn the_sample_toward_the_goal_is_the_one_passing_nearest_it() {
        let straight: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32, 0.0]).collect();
        let left: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32 * 0.7, i as f32 * 0.7]).collect();
        let mut plan =
            Plan { waypoints: vec![straight.clone(), left.clone()], distance: Some(5.0), goal_position: None };
        // Without the probe's estimate, both follow NoMaD's first sample.
        assert_eq!(SampleChoice::TowardGoal.follow(&plan, [0.0, 0.0], Surroundings::default), straight.as_slice());
        plan.goal_position = Some([3.0, 3.5]);
        assert_eq!(SampleChoice::TowardGoal.follow(&plan, [0.0, 0.0], Surroundings::default), left.as_slice());
        assert_eq!(SampleChoice::First.follow(&plan, [0.0, 0.0], Surroundings::default), straight.as_slice());
        assert_eq!("toward-goal".parse::<SampleChoice>().unwrap(), SampleChoice::TowardGoal);
        assert!("best".parse::<SampleChoice>().is_err());
    }

    #[test]
    fn the_clear_sample_is_the_first_whose_path_keeps_away_from_what_the_scan_saw() {
        let straight: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32, 0.0]).collect();
        let left: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32 * 0.7, i as f32 * 0.7]).collect();
        let plan = Plan { waypoints: vec![straight.clone(), left.clone()], distance: None, goal_position: None };
        // Nothing seen: NoMaD's first sample.
        assert_eq!(SampleChoice::Clear.follow(&plan, [0.0, 0.0], Surroundings::default), straight.as_slice());
        // A wall 0.5 m ahead (0.125 m per unit) blocks the straight path, not the one to the left.
        let wall: Vec<[f64; 2]> = (-2..=2).map(|k| [0.5, f64::from(k) * 0.05]).collect();
        let around = Surroundings::new(&wall, 0.125, 0.25);
        assert_eq!(SampleChoice::Clear.follow(&plan, [0.0, 0.0], || around.clone()), left.as_slice());
        assert_eq!(SampleChoice::First.follow(&plan, [0.0, 0.0], || around.clone()), straight.as_slice());
        // A body too wide for either path: the one keeping most clear.
        let wide = Surroundings::new(&wall, 0.125, 2.0);
        assert_eq!(SampleChoice::Clear.follow(&plan, [0.0, 0.0], || wide.clone()), left.as_slice());
        assert_eq!("clear".parse::<SampleChoice>().unwrap(), SampleChoice::Clear);
    }

    #[test]
    fn the_sample_along_the_route_is_the_clear_one_turning_the_way_the_route_goes() {
        let straight: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32, 0.0]).collect();
        let left: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32 * 0.7, i as f32 * 0.7]).collect();
        let right: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32 * 0.7, -(i as f32) * 0.7]).collect();
        let plan = Plan {
            waypoints: vec![straight.clone(), left.clone(), right.clone()],
            distance: None,
            goal_position: None,
        };
        let choose = |route, around: &Surroundings| SampleChoice::AlongRoute.follow(&plan, route, || around.clone());
        let open = Surroundings::default();
        // The route turns right: the right sample, though NoMaD's first goes straight.
        assert_eq!(choose([2.0, -2.5], &open), right.as_slice());
        assert_eq!(choose([3.0, 0.2], &open), straight.as_slice());
        // Without a way ahead (the robot at the sub-goal), the first clear sample.
        assert_eq!(choose([0.0, 0.0], &open), straight.as_slice());
        assert_eq!(choose([0.5, -0.5], &open), straight.as_slice());
        // A wall on the right, 0.4 m away (0.125 m per unit): the best of the clear ones.
        let wall: Vec<[f64; 2]> = (0..=10).map(|k| [f64::from(k) * 0.1, -0.4]).collect();
        let walled = Surroundings::new(&wall, 0.125, 0.25);
        assert_eq!(choose([2.0, -2.5], &walled), straight.as_slice());
        assert_eq!("along-route".parse::<SampleChoice>().unwrap(), SampleChoice::AlongRoute);
    }

    #[test]
    fn looking_around_turns_once_then_faces_the_view_most_like_the_first_node() {
        // The view at heading h is a grey level that follows h; the first node was seen at 2 rad.
        let view = |h: f64| {
            let level = (h.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * 250.0) as u8;
            RgbImage::from_pixel(8, 8, image::Rgb([level; 3]))
        };
        let graph = TopologicalGraph::from_traversal(&[view(2.0), view(0.0)], &[[0.0, 0.0], [1.0, 0.0]], 1);
        let mut look = LookAround::new(&graph);
        // Headings 0.3 rad apart, none of them the first node's: 1.92 and 2.22 are the nearest.
        let mut yaw = 0.42;
        let mut turns = 0;
        // Turning left on the spot, 0.3 rad per plan, until it has turned once.
        while let Some(target) = look.heading(&view(yaw), yaw) {
            if (target - (yaw + std::f64::consts::FRAC_PI_2)).abs() > 1e-9 {
                // Facing the heading between the two nearest that fits the first node best.
                assert!((target - 2.0).abs() <= 0.05 && turns >= 21, "{target} after {turns} plans");
                assert_eq!(look.chosen_heading(), Some(target));
                // It stops within the tolerance, not on the heading.
                yaw = target + 0.15;
                continue;
            }
            yaw += 0.3;
            turns += 1;
            assert!(turns < 30, "still turning after {yaw} rad");
        }
        assert!(look.is_done() && look.heading(&view(yaw), yaw).is_none(), "done for good");
    }

    #[test]
    fn a_node_every_few_frames_and_always_the_last() {
        let frames: Vec<RgbImage> = (0..10).map(|i| RgbImage::from_pixel(2, 2, image::Rgb([i, 0, 0]))).collect();
        let positions: Vec<[f64; 2]> = (0..10).map(|i| [i as f64, 0.0]).collect();
        let graph = TopologicalGraph::from_traversal(&frames, &positions, 4);
        let firsts: Vec<u8> = graph.images.iter().map(|im| im.get_pixel(0, 0)[0]).collect();
        assert_eq!(firsts, vec![0, 4, 8, 9]);
        assert_eq!(graph.positions.last(), Some(&[9.0, 0.0]));
        assert_eq!(graph.goal(), 3);
        assert_eq!(graph.edge(1), [4.0, 0.0]);
        assert_eq!(graph.edge(3), [1.0, 0.0], "the last node's step is the one into it");
        assert_eq!(graph.start_heading(), 0.0);
        assert_eq!(graph.nearest_node([4.2, 0.1], 0..=3), 1);
        assert_eq!(graph.nearest_node([4.2, 0.1], 2..=3), 2, "only the nodes asked");
        let exact = TopologicalGraph::from_traversal(&frames[..9], &positions[..9], 4);
        assert_eq!(exact.images.len(), 3);
    }

    #[test]
    fn true_position_localization_searches_near_the_last_node_and_plans_for_the_next() {
        use rand::SeedableRng;
        let model = fixture_model();
        let graph = straight_graph(10, [1.0, 0.0]);
        let mut navigator = TopologicalNavigator::new(&model, &graph, Localization::TruePosition);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        navigator.push(&graph.images[0]).unwrap();
        assert!(navigator.decide(2, &mut rng).is_err(), "no position reported");
        navigator.report_position([2.9, 0.3]);
        let decision = navigator.decide(2, &mut rng).unwrap();
        assert_eq!((decision.closest, decision.subgoal, decision.at_goal), (3, 4, false));
        assert_eq!(navigator.trace, vec![[3, 3]], "localized at node 3, nearest to node 3");
        // The goal is further than the search radius from node 3: the nearest node within it.
        navigator.report_position([9.1, 0.0]);
        assert_eq!(navigator.decide(2, &mut rng).unwrap().closest, 3 + SEARCH_RADIUS);
        let decision = navigator.decide(2, &mut rng).unwrap();
        assert_eq!((decision.closest, decision.subgoal, decision.at_goal), (9, 9, true));
    }
}
