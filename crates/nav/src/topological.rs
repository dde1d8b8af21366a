//! NoMaD's deployment over long routes: a topological graph of camera frames recorded along a
//! prior traversal, localization against the nodes near the last position with the temporal
//! distance head, and the next node as the sub-goal until the final image is reached.

use image::RgbImage;
use quadnav_planner::Nomad;
use quadnav_planner::plan::{Plan, StreamingPlanner};
use quadnav_world::Scene;
use quadnav_world::sensors::Fisheye;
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
    /// Where each image was taken (for reports; navigation never reads them).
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
            "similarity" | "image_similarity" => Ok(Self::ImageSimilarity),
            "position" | "true_position" => Ok(Self::TruePosition),
            other => {
                Err(NavError::Invalid(format!("unknown localization '{other}' (distance, similarity or position)")))
            }
        }
    }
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

pub struct TopologicalNavigator<'a> {
    planner: StreamingPlanner<'a>,
    graph: &'a TopologicalGraph,
    localization: Localization,
    /// The nodes' thumbnails (image similarity only) and the newest frame's.
    thumbnails: Vec<Vec<f32>>,
    latest: Vec<f32>,
    /// The robot's true position (true-position localization only).
    position: Option<[f64; 2]>,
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
            Localization::DistanceHead | Localization::TruePosition => Vec::new(),
        };
        let planner = StreamingPlanner::new(model);
        Self { planner, graph, localization, thumbnails, latest: Vec::new(), position: None, closest: 0 }
    }

    /// Where the robot truly is, for true-position localization (the others ignore it).
    pub fn report_position(&mut self, position: [f64; 2]) {
        self.position = Some(position);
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
        };
        self.closest = nearest;
        let at_goal =
            nearest == goal && (self.localization != Localization::DistanceHead || distance < CLOSE_THRESHOLD);
        Ok(Decision { plan, closest: nearest, subgoal, distance, at_goal })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_node_every_few_frames_and_always_the_last() {
        let frames: Vec<RgbImage> = (0..10).map(|i| RgbImage::from_pixel(2, 2, image::Rgb([i, 0, 0]))).collect();
        let positions: Vec<[f64; 2]> = (0..10).map(|i| [i as f64, 0.0]).collect();
        let graph = TopologicalGraph::from_traversal(&frames, &positions, 4);
        let firsts: Vec<u8> = graph.images.iter().map(|im| im.get_pixel(0, 0)[0]).collect();
        assert_eq!(firsts, vec![0, 4, 8, 9]);
        assert_eq!(graph.positions.last(), Some(&[9.0, 0.0]));
        assert_eq!(graph.goal(), 3);
        assert_eq!(graph.nearest_node([4.2, 0.1], 0..=3), 1);
        assert_eq!(graph.nearest_node([4.2, 0.1], 2..=3), 2, "only the nodes asked");
        let exact = TopologicalGraph::from_traversal(&frames[..9], &positions[..9], 4);
        assert_eq!(exact.images.len(), 3);
    }

    #[test]
    fn true_position_localization_searches_near_the_last_node_and_plans_for_the_next() {
        use rand::SeedableRng;
        let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../planner/tests/fixtures/nomad_weights_f16.safetensors");
        let model = Nomad::load(&weights).unwrap();
        let frames: Vec<RgbImage> = (0..10).map(|i| RgbImage::from_pixel(8, 8, image::Rgb([i * 20, 0, 0]))).collect();
        let positions: Vec<[f64; 2]> = (0..10).map(|i| [i as f64, 0.0]).collect();
        let graph = TopologicalGraph::from_traversal(&frames, &positions, 1);
        let mut navigator = TopologicalNavigator::new(&model, &graph, Localization::TruePosition);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        navigator.push(&frames[0]).unwrap();
        assert!(navigator.decide(2, &mut rng).is_err(), "no position reported");
        navigator.report_position([2.9, 0.3]);
        let decision = navigator.decide(2, &mut rng).unwrap();
        assert_eq!((decision.closest, decision.subgoal, decision.at_goal), (3, 4, false));
        // The goal is further than the search radius from node 3: the nearest node within it.
        navigator.report_position([9.1, 0.0]);
        assert_eq!(navigator.decide(2, &mut rng).unwrap().closest, 3 + SEARCH_RADIUS);
        let decision = navigator.decide(2, &mut rng).unwrap();
        assert_eq!((decision.closest, decision.subgoal, decision.at_goal), (9, 9, true));
    }
}
