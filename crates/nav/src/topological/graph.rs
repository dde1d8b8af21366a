//! The topological graph of NoMaD's deployment: camera frames along a prior traversal, one node
//! every few frames, the goal image last, with where each was taken where the recording knows.

use image::RgbImage;
use quadnav_world::Scene;
use quadnav_world::sensors::Fisheye;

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
    /// filtered localization reads the steps between them, the sample along the route the way
    /// ahead, the reports the positions. Empty where the recording has no odometry (a user's
    /// folder of frames): then there is no step and no way ahead to read.
    pub positions: Vec<[f64; 2]>,
}

impl TopologicalGraph {
    /// One node every `every` frames of a traversal, its last frame always a node (the goal).
    /// `positions` is empty or has one position per frame.
    pub fn from_traversal(frames: &[RgbImage], positions: &[[f64; 2]], every: usize) -> Self {
        let keep = node_frames(frames.len(), every);
        Self {
            images: keep.iter().map(|&i| frames[i].clone()).collect(),
            positions: keep.iter().filter_map(|&i| positions.get(i).copied()).collect(),
        }
    }

    pub fn goal(&self) -> usize {
        self.images.len() - 1
    }

    /// The graph from its start to `goal_node`, which becomes its goal (NoMaD's `--goal-node`).
    pub fn up_to(mut self, goal_node: usize) -> Result<Self, NavError> {
        if goal_node >= self.images.len() {
            return Err(NavError::Invalid(format!(
                "goal node {goal_node} is outside the graph (nodes 0–{})",
                self.images.len() - 1
            )));
        }
        self.images.truncate(goal_node + 1);
        self.positions.truncate(goal_node + 1);
        Ok(self)
    }

    /// The traversal's heading at its first node (rad, the recording walk's odometry frame).
    pub fn start_heading(&self) -> f64 {
        match (self.positions.first(), self.positions.get(1)) {
            (Some(first), Some(next)) => (next[1] - first[1]).atan2(next[0] - first[0]),
            _ => 0.0,
        }
    }

    /// The traversal's step from `node` to the next one (from the one before, at the last).
    pub(crate) fn edge(&self, node: usize) -> [f64; 2] {
        let last = self.positions.len().saturating_sub(1);
        let from = node.min(last.saturating_sub(1));
        match (self.positions.get(from), self.positions.get(from + 1)) {
            (Some(a), Some(b)) => [b[0] - a[0], b[1] - a[1]],
            _ => [0.0, 0.0],
        }
    }

    /// The node among `nodes` taken nearest `position` (the first where positions are unknown).
    pub fn nearest_node(&self, position: [f64; 2], nodes: std::ops::RangeInclusive<usize>) -> usize {
        let away = |n: &usize| {
            self.positions.get(*n).map_or(f64::INFINITY, |q| (q[0] - position[0]).hypot(q[1] - position[1]))
        };
        nodes.min_by(|a, b| away(a).total_cmp(&away(b))).unwrap_or(0)
    }
}

/// The frames of a traversal of `frames` that become nodes: every `every`th and the last.
pub(crate) fn node_frames(frames: usize, every: usize) -> Vec<usize> {
    let last = frames.saturating_sub(1);
    let mut keep: Vec<usize> = (0..frames).step_by(every.max(1)).collect();
    if frames > 0 && keep.last() != Some(&last) {
        keep.push(last);
    }
    keep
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
        assert_eq!(graph.edge(1), [4.0, 0.0]);
        assert_eq!(graph.edge(3), [1.0, 0.0], "the last node's step is the one into it");
        assert_eq!(graph.start_heading(), 0.0);
        assert_eq!(graph.nearest_node([4.2, 0.1], 0..=3), 1);
        assert_eq!(graph.nearest_node([4.2, 0.1], 2..=3), 2, "only the nodes asked");
        let exact = TopologicalGraph::from_traversal(&frames[..9], &positions[..9], 4);
        assert_eq!(exact.images.len(), 3);
        assert_eq!(node_frames(0, 4), Vec::<usize>::new());
    }

    #[test]
    fn a_graph_without_odometry_has_no_steps_and_ends_where_asked() {
        let frames: Vec<RgbImage> = (0..10).map(|i| RgbImage::from_pixel(2, 2, image::Rgb([i, 0, 0]))).collect();
        let graph = TopologicalGraph::from_traversal(&frames, &[], 2);
        assert_eq!((graph.images.len(), graph.positions.len()), (6, 0));
        assert_eq!((graph.edge(2), graph.start_heading()), ([0.0, 0.0], 0.0));
        assert_eq!(graph.nearest_node([1.0, 1.0], 0..=5), 0);
        let cut = graph.up_to(2).unwrap();
        assert_eq!((cut.goal(), cut.images[2].get_pixel(0, 0)[0]), (2, 4));
        let refused = cut.up_to(3).err().unwrap().to_string();
        assert_eq!(refused, "goal node 3 is outside the graph (nodes 0–2)");
    }
}
