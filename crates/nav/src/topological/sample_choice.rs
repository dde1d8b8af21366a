//! Which of a plan's samples the robot follows: NoMaD's first, the first whose path keeps the
//! body clear of what the depth scan saw, or of the clear ones the one heading the way the
//! recorded traversal goes on.

use quadnav_planner::plan::Plan;
use quadnav_world::sensors::{CameraPose, obstacles_seen};

use crate::NavError;
use crate::controller::to_robot_frame;

/// Which of a plan's samples the robot follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleChoice {
    /// NoMaD's: the first sample, a random draw among the diffusion policy's modes.
    #[default]
    First,
    /// The first sample whose path keeps the body clear of everything the depth scan sees
    /// (`Surroundings`), or the one keeping most clear where none does: NoMaD's choice, made
    /// safe without a map. NoMaD's samples include modes that run into a wall beside the robot,
    /// and the robot that follows one pushes into the wall instead of walking on.
    Clear,
    /// Of the clear samples (as `Clear`), the one whose last waypoint lies most nearly the way
    /// the recorded traversal goes on from the robot to the sub-goal
    /// (`TopologicalNavigator::route_ahead`; not NoMaD's: it reads the traversal's odometry,
    /// which the filter already keeps). NoMaD's first clear sample often misses a turn the
    /// sub-goal's image asks for while another sample takes it.
    AlongRoute,
}

impl SampleChoice {
    /// The index of the sample to follow. `around` is called (the depth scan taken) only for
    /// the choices that read it; `route` is the traversal's way ahead in the robot's frame
    /// (waypoint units; under `MIN_ROUTE_AHEAD`, none).
    pub fn choose(self, plan: &Plan, route: [f32; 2], around: impl FnOnce() -> Surroundings) -> usize {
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
            Self::First => 0,
            Self::Clear => clear_ones(around())[0],
            Self::AlongRoute => {
                let candidates = clear_ones(around());
                let bearing = |a: [f32; 2]| a[1].atan2(a[0]);
                if route[0].hypot(route[1]) > MIN_ROUTE_AHEAD {
                    let miss = |&s: &usize| {
                        let last = plan.waypoints[s].last().copied().unwrap_or([1.0, 0.0]);
                        let turn = bearing(last) - bearing(route);
                        turn.sin().atan2(turn.cos()).abs()
                    };
                    candidates.iter().copied().min_by(|a, b| miss(a).total_cmp(&miss(b))).unwrap_or(0)
                } else {
                    candidates[0]
                }
            }
        }
    }
}

impl std::str::FromStr for SampleChoice {
    type Err = NavError;
    fn from_str(s: &str) -> Result<Self, NavError> {
        match s {
            "first" => Ok(Self::First),
            "clear" => Ok(Self::Clear),
            "along-route" | "along_route" => Ok(Self::AlongRoute),
            other => Err(NavError::Invalid(format!("unknown sample choice '{other}' (first, clear or along-route)"))),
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
        let obstacles: Vec<[f64; 2]> =
            obstacles_seen(sim, pose).into_iter().map(|o| to_robot_frame(o, base, pose.yaw)).collect();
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

#[cfg(test)]
mod tests {
    use super::*;

    fn straight() -> Vec<[f32; 2]> {
        (1..=8).map(|i| [i as f32, 0.0]).collect()
    }

    fn left() -> Vec<[f32; 2]> {
        (1..=8).map(|i| [i as f32 * 0.7, i as f32 * 0.7]).collect()
    }

    #[test]
    fn the_clear_sample_is_the_first_whose_path_keeps_away_from_what_the_scan_saw() {
        let plan = Plan { waypoints: vec![straight(), left()], distance: None, goal_position: None };
        // Nothing seen: NoMaD's first sample.
        assert_eq!(SampleChoice::Clear.choose(&plan, [0.0, 0.0], Surroundings::default), 0);
        // A wall 0.5 m ahead (0.125 m per unit) blocks the straight path, not the one to the left.
        let wall: Vec<[f64; 2]> = (-2..=2).map(|k| [0.5, f64::from(k) * 0.05]).collect();
        let around = Surroundings::new(&wall, 0.125, 0.25);
        assert_eq!(SampleChoice::Clear.choose(&plan, [0.0, 0.0], || around.clone()), 1);
        assert_eq!(SampleChoice::First.choose(&plan, [0.0, 0.0], || around.clone()), 0);
        // A body too wide for either path: the one keeping most clear.
        let wide = Surroundings::new(&wall, 0.125, 2.0);
        assert_eq!(SampleChoice::Clear.choose(&plan, [0.0, 0.0], || wide.clone()), 1);
        assert_eq!("clear".parse::<SampleChoice>().unwrap(), SampleChoice::Clear);
        assert_eq!("first".parse::<SampleChoice>().unwrap(), SampleChoice::First);
        let refused = "toward-goal".parse::<SampleChoice>().unwrap_err().to_string();
        assert_eq!(refused, "unknown sample choice 'toward-goal' (first, clear or along-route)");
    }

    #[test]
    fn the_sample_along_the_route_is_the_clear_one_turning_the_way_the_route_goes() {
        let right: Vec<[f32; 2]> = (1..=8).map(|i| [i as f32 * 0.7, -(i as f32) * 0.7]).collect();
        let plan = Plan { waypoints: vec![straight(), left(), right], distance: None, goal_position: None };
        let choose = |route, around: &Surroundings| SampleChoice::AlongRoute.choose(&plan, route, || around.clone());
        let open = Surroundings::default();
        // The route turns right: the right sample, though NoMaD's first goes straight.
        assert_eq!(choose([2.0, -2.5], &open), 2);
        assert_eq!(choose([3.0, 0.2], &open), 0);
        // Without a way ahead (the robot at the sub-goal), the first clear sample.
        assert_eq!(choose([0.0, 0.0], &open), 0);
        assert_eq!(choose([0.5, -0.5], &open), 0);
        // A wall on the right, 0.4 m away (0.125 m per unit): the best of the clear ones.
        let wall: Vec<[f64; 2]> = (0..=10).map(|k| [f64::from(k) * 0.1, -0.4]).collect();
        let walled = Surroundings::new(&wall, 0.125, 0.25);
        assert_eq!(choose([2.0, -2.5], &walled), 0);
        assert_eq!("along-route".parse::<SampleChoice>().unwrap(), SampleChoice::AlongRoute);
    }
}
