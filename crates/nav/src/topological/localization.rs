//! Where the robot is on the graph: NoMaD's argmin of the temporal distance head, or the head's
//! predictions as the observations of a Bayes filter moved by the odometry.

use quadnav_planner::plan::{Plan, StreamingPlanner};
use rand::Rng;

use crate::NavError;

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
    /// traversal's step at the robot's node (walking back moves it back, walking across the
    /// route not at all) and weighed by exp(−distance / `FILTER_SCALE`), distances beyond
    /// `FILTER_SATURATION` alike; its most probable node is the robot's, the sub-goal
    /// `FILTERED_SUBGOAL_AHEAD` nodes after it. One wrong argmin no longer moves the robot's
    /// node, which NoMaD's localization lets run ahead of the robot or fall behind it, and a
    /// sub-goal behind the robot turns it around.
    Filtered,
}

impl std::str::FromStr for Localization {
    type Err = NavError;
    fn from_str(s: &str) -> Result<Self, NavError> {
        match s {
            "distance" | "distance_head" => Ok(Self::DistanceHead),
            "filtered" => Ok(Self::Filtered),
            other => Err(NavError::Invalid(format!("unknown localization '{other}' (distance or filtered)"))),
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

/// One localization: the robot's node, the sub-goal planned toward, the predicted distance to
/// the robot's node (frames) and the plan toward the sub-goal.
pub(crate) struct Located {
    pub node: usize,
    pub subgoal: usize,
    pub distance: f32,
    pub plan: Plan,
}

/// A localization's state between plans.
pub(crate) struct Localizer {
    pub localization: Localization,
    /// The probability of each node being the robot's (filtered localization only).
    belief: Vec<f64>,
}

impl Localizer {
    /// Over `nodes` nodes, the robot at the first.
    pub fn new(localization: Localization, nodes: usize) -> Self {
        let mut belief = vec![0.0; nodes];
        belief[0] = 1.0;
        Self { localization, belief }
    }

    /// Localizes among `nodes` (the graph's images, the last the goal) near `closest`, the node
    /// the robot was last localized at, after it moved `advance` nodes along the graph (read by
    /// filtered localization), and plans `samples` samples toward the sub-goal.
    pub fn locate(
        &mut self,
        planner: &mut StreamingPlanner,
        nodes: &[image::RgbImage],
        closest: usize,
        advance: f64,
        samples: usize,
        rng: &mut impl Rng,
    ) -> Result<Located, NavError> {
        let goal = nodes.len() - 1;
        let argmin = |d: &[f32]| (0..d.len()).min_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(0);
        let plan_error = |e: quadnav_planner::PlannerError| NavError::Invalid(e.to_string());
        match self.localization {
            Localization::DistanceHead => {
                let start = closest.saturating_sub(SEARCH_RADIUS);
                let end = (closest + SEARCH_RADIUS).min(goal);
                let pick = |d: &[f32]| {
                    let m = argmin(d);
                    (m + usize::from(d[m] < CLOSE_THRESHOLD)).min(d.len() - 1)
                };
                let (distances, plan) =
                    planner.plan_among(&nodes[start..=end], pick, samples, rng).map_err(plan_error)?;
                let nearest = argmin(&distances);
                Ok(Located {
                    node: start + nearest,
                    subgoal: start + pick(&distances),
                    distance: distances[nearest],
                    plan,
                })
            }
            Localization::Filtered => {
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
                let (_, plan) = planner.plan_among(&nodes[start..=end], pick, samples, rng).map_err(plan_error)?;
                let (node, subgoal, distance) = located;
                Ok(Located { node, subgoal, distance, plan })
            }
        }
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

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
    fn only_the_kept_localizations_parse() {
        assert_eq!("filtered".parse::<Localization>().unwrap(), Localization::Filtered);
        assert_eq!("distance".parse::<Localization>().unwrap(), Localization::DistanceHead);
        let refused = "similarity".parse::<Localization>().unwrap_err().to_string();
        assert_eq!(refused, "unknown localization 'similarity' (distance or filtered)");
    }
}
