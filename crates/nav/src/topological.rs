//! NoMaD's deployment over long routes: a topological graph of camera frames recorded along a
//! prior traversal (`graph`), localization on it with the temporal distance head
//! (`localization`), a turn on the spot before navigating that finds the first node's view
//! (`look_around`), and the choice among the plan's samples (`sample_choice`).
//! `TopologicalNavigator` runs that protocol at each plan; the legged loop (`episode`), the
//! point robot (`point_robot`) and recorded frames (`recorded`) all call it.

pub mod graph;
pub mod localization;
pub mod look_around;
pub mod sample_choice;

use image::RgbImage;
use quadnav_planner::Nomad;
use quadnav_planner::plan::{Plan, StreamingPlanner};
use rand::Rng;

pub use graph::{TopologicalGraph, record_traversal};
pub use localization::{CLOSE_THRESHOLD, Localization, SEARCH_RADIUS};
pub use look_around::LookAround;
pub use sample_choice::{CLEAR_MARGIN_M, SampleChoice, Surroundings};

use crate::NavError;
use localization::Localizer;

/// How the navigator plans.
#[derive(Clone, Copy, Debug)]
pub struct NavigatorSettings {
    pub localization: Localization,
    pub sample_choice: SampleChoice,
    /// Waypoint samples drawn per plan.
    pub samples: usize,
    /// Metres per frame of the planner's training data (its waypoints' unit).
    pub spacing: f64,
    /// Turn on the spot before navigating to face the first node's view (`LookAround`); off
    /// where the robot cannot be turned, as when replaying recorded frames, which then start
    /// facing the way the graph's traversal left.
    pub look_around: bool,
}

/// What the robot does after a plan.
pub enum Action {
    /// Turn on the spot toward `heading` (rad, the odometry's frame) while looking around;
    /// `chosen` once it is the heading the robot will navigate from.
    Turn { heading: f64, chosen: bool },
    /// Follow the chosen sample's waypoints.
    Follow(Decision),
}

/// One planning step's outcome.
pub struct Decision {
    pub plan: Plan,
    /// The sample followed (an index into `plan.waypoints`).
    pub sample: usize,
    /// The node the robot was localized at.
    pub closest: usize,
    pub subgoal: usize,
    /// Predicted distance (frames) to the closest node.
    pub distance: f32,
    /// Localized at the final node, and close to it by the distance head.
    pub at_goal: bool,
}

impl Decision {
    /// The waypoints to follow (x forward, y left, in the planner's units of travel per frame).
    pub fn waypoints(&self) -> &[[f32; 2]] {
        &self.plan.waypoints[self.sample]
    }
}

pub struct TopologicalNavigator<'a> {
    planner: StreamingPlanner<'a>,
    graph: &'a TopologicalGraph,
    localizer: Localizer,
    look_around: Option<LookAround>,
    sample_choice: SampleChoice,
    samples: usize,
    spacing: f64,
    /// Whether the odometry's frame is fixed (`face_start`): after the look-around, at the
    /// first plan that navigates.
    navigating: bool,
    /// The robot's true position, where a simulator knows it (only the trace reads it).
    position: Option<[f64; 2]>,
    /// At each plan, the node localized at and the node taken nearest the true position (where
    /// it was reported): whether the localization runs ahead of the robot or lags behind.
    pub trace: Vec<[usize; 2]>,
    /// The odometry's displacement since the last plan, in the graph's frame (m).
    moved: [f64; 2],
    /// Where the odometry has carried the robot since it was localized at `closest` (m, the
    /// graph's frame): the way to the sub-goal starts there, not at the node.
    off_node: [f64; 2],
    /// The odometry's heading minus the graph's (rad), from `face_start`.
    heading_offset: f64,
    /// The node the robot was last localized at.
    closest: usize,
}

impl<'a> TopologicalNavigator<'a> {
    pub fn new(model: &'a Nomad, graph: &'a TopologicalGraph, settings: NavigatorSettings) -> Self {
        Self {
            planner: StreamingPlanner::new(model),
            graph,
            // The robot starts at the first node.
            localizer: Localizer::new(settings.localization, graph.images.len()),
            look_around: settings.look_around.then(|| LookAround::new(graph)),
            sample_choice: settings.sample_choice,
            samples: settings.samples,
            spacing: settings.spacing,
            navigating: false,
            position: None,
            trace: Vec::new(),
            moved: [0.0, 0.0],
            off_node: [0.0, 0.0],
            heading_offset: 0.0,
            closest: 0,
        }
    }

    /// Metres per unit of the waypoints.
    pub fn spacing(&self) -> f64 {
        self.spacing
    }

    /// Whether the robot is still turning on the spot before navigating.
    pub fn looking_around(&self) -> bool {
        self.look_around.as_ref().is_some_and(|look| !look.is_done())
    }

    /// Where the robot truly is: the trace records the localization's error against it.
    pub fn report_position(&mut self, position: [f64; 2]) {
        self.position = Some(position);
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

    /// A camera frame seen between plans: it joins the planner's context.
    pub fn see(&mut self, frame: &RgbImage) -> Result<(), NavError> {
        self.planner.push(frame).map_err(|e| NavError::Invalid(e.to_string()))
    }

    /// One plan for the robot facing odometry heading `yaw` and seeing `frame`: while it looks
    /// around, the heading to turn toward; then the frame joins the context, the navigator
    /// localizes, plans toward the sub-goal and chooses a sample (`around` takes the depth scan,
    /// called only for the choices that read it).
    pub fn plan(
        &mut self,
        frame: &RgbImage,
        yaw: f64,
        rng: &mut impl Rng,
        around: impl FnOnce() -> Surroundings,
    ) -> Result<Action, NavError> {
        if let Some(look) = &mut self.look_around
            && let Some(heading) = look.heading(frame, yaw)
        {
            return Ok(Action::Turn { heading, chosen: look.chosen_heading().is_some() });
        }
        if !self.navigating {
            // The look-around left the robot facing the graph's first view.
            let facing = self.look_around.as_ref().and_then(LookAround::chosen_heading).unwrap_or(yaw);
            self.face_start(facing);
            self.navigating = true;
        }
        self.see(frame)?;
        let mut decision = self.decide(rng)?;
        let route = self.route_ahead(decision.closest, decision.subgoal, yaw);
        decision.sample = self.sample_choice.choose(&decision.plan, route, around);
        Ok(Action::Follow(decision))
    }

    /// The robot, at odometry heading `yaw`, faces the way the traversal left its first node:
    /// this fixes the rotation between its odometry's frame and the graph's.
    fn face_start(&mut self, yaw: f64) {
        self.heading_offset = yaw - self.graph.start_heading();
    }

    /// The way from the robot, localized at node `closest`, to node `subgoal`, as the traversal
    /// and the odometry since the robot reached its node put it, in the frame of the robot
    /// facing odometry heading `yaw` (x forward, y left), in the waypoints' unit. Past the last
    /// node it points back to the goal; without the traversal's positions there is none.
    fn route_ahead(&self, closest: usize, subgoal: usize, yaw: f64) -> [f32; 2] {
        let (Some(node), Some(to)) = (self.graph.positions.get(closest), self.graph.positions.get(subgoal)) else {
            return [0.0, 0.0];
        };
        let from = [node[0] + self.off_node[0], node[1] + self.off_node[1]];
        let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
        let (sin, cos) = (yaw - self.heading_offset).sin_cos();
        [((cos * dx + sin * dy) / self.spacing) as f32, ((-sin * dx + cos * dy) / self.spacing) as f32]
    }

    /// The nodes the robot moved along the graph since the last plan: its displacement along
    /// the traversal's step at its node, in steps.
    fn take_advance(&mut self) -> f64 {
        let edge = self.graph.edge(self.closest);
        let [x, y] = std::mem::take(&mut self.moved);
        (x * edge[0] + y * edge[1]) / (edge[0] * edge[0] + edge[1] * edge[1]).max(1e-9)
    }

    /// Localizes near the last position and plans toward the sub-goal (the first sample chosen
    /// until `plan` chooses).
    fn decide(&mut self, rng: &mut impl Rng) -> Result<Decision, NavError> {
        let goal = self.graph.goal();
        let advance = self.take_advance();
        let located =
            self.localizer.locate(&mut self.planner, &self.graph.images, self.closest, advance, self.samples, rng)?;
        if located.node != self.closest {
            self.off_node = [0.0, 0.0];
        }
        self.closest = located.node;
        if let Some(p) = self.position {
            self.trace.push([located.node, self.graph.nearest_node(p, 0..=goal)]);
        }
        Ok(Decision {
            plan: located.plan,
            sample: 0,
            closest: located.node,
            subgoal: located.subgoal,
            distance: located.distance,
            at_goal: located.node == goal && located.distance < CLOSE_THRESHOLD,
        })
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

    fn settings(localization: Localization, look_around: bool) -> NavigatorSettings {
        NavigatorSettings {
            localization,
            sample_choice: SampleChoice::AlongRoute,
            samples: 2,
            spacing: 0.125,
            look_around,
        }
    }

    #[test]
    fn the_odometry_moves_the_robot_along_the_graph_in_the_graph_frame() {
        let model = fixture_model();
        // Nodes 0.5 m apart along +y: the traversal left its start heading π/2.
        let graph = straight_graph(6, [0.0, 0.5]);
        assert!((graph.start_heading() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let mut navigator = TopologicalNavigator::new(&model, &graph, settings(Localization::Filtered, false));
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
        let mut navigator = TopologicalNavigator::new(&model, &graph, settings(Localization::Filtered, false));
        navigator.face_start(0.0);
        navigator.closest = 1;
        navigator.report_motion([0.25, 0.0]);
        // In waypoint units of 0.125 m: 6 ahead.
        let ahead = navigator.route_ahead(1, 3, 0.0);
        assert!((ahead[0] - 6.0).abs() < 1e-5 && ahead[1].abs() < 1e-5, "{ahead:?}");
        let right = navigator.route_ahead(1, 3, std::f64::consts::FRAC_PI_2);
        assert!(right[0].abs() < 1e-5 && (right[1] + 6.0).abs() < 1e-5, "{right:?}");
    }

    #[test]
    fn the_navigator_looks_around_then_plans_within_its_search_window() {
        use rand::SeedableRng;
        let model = fixture_model();
        let graph = straight_graph(12, [1.0, 0.0]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut navigator = TopologicalNavigator::new(&model, &graph, settings(Localization::DistanceHead, true));
        // Turning on the spot, 0.3 rad per plan, until it has turned once and faces its choice.
        let (mut yaw, mut turns) = (0.0, 0);
        let decision = loop {
            navigator.report_position([0.0, 0.0]);
            match navigator.plan(&graph.images[0], yaw, &mut rng, Surroundings::default).unwrap() {
                Action::Turn { heading, chosen } => {
                    assert!(navigator.looking_around() && navigator.trace.is_empty(), "no plan while turning");
                    yaw = if chosen { heading } else { yaw + 0.3 };
                    turns += 1;
                    assert!(turns < 40, "still turning after {yaw} rad");
                }
                Action::Follow(decision) => break decision,
            }
        };
        assert!(turns > 20 && !navigator.looking_around(), "{turns} plans to look around");
        // NoMaD's argmin among the nodes within the search radius of the start.
        assert!(decision.closest <= SEARCH_RADIUS && decision.subgoal <= SEARCH_RADIUS + 1);
        assert_eq!((decision.waypoints().len(), decision.plan.waypoints.len()), (8, 2));
        assert_eq!(navigator.trace, vec![[decision.closest, 0]], "localized, and nearest to node 0");
        assert!(!decision.at_goal);
        // Without the look-around it plans at once.
        let mut navigator = TopologicalNavigator::new(&model, &graph, settings(Localization::Filtered, false));
        let first = navigator.plan(&graph.images[0], 0.0, &mut rng, Surroundings::default).unwrap();
        assert!(matches!(first, Action::Follow(_)) && !navigator.looking_around());
    }
}
