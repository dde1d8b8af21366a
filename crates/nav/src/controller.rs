//! From a waypoint to a velocity command: the layer between the planner (waypoints at ~4 Hz)
//! and the locomotion policy (velocity commands at 50 Hz).

use std::collections::VecDeque;

/// Turns the waypoint to head for, in the robot's frame (x forward, y left, m), into
/// [vx, vy, wz]: a PD on the heading error for the turn rate, and a forward speed proportional to
/// the distance that slows down as the heading error grows (a robot facing away from its
/// waypoint turns on the spot first). No sideways command: NoMaD's own controller has none, and
/// turning keeps the camera on the path; only `Avoidance` steps aside.
#[derive(Clone, Debug)]
pub struct WaypointController {
    /// Forward speed per metre of distance (1/s).
    pub kp_linear: f64,
    /// Turn rate per radian of heading error (1/s), and per rad/s of its change.
    pub kp_angular: f64,
    pub kd_angular: f64,
    /// The body's speed range (the policy's command range times the body's scale).
    pub vx_max: f64,
    pub wz_max: f64,
    previous_heading: Option<f64>,
}

impl WaypointController {
    pub fn new(vx_max: f64, wz_max: f64) -> Self {
        Self { kp_linear: 1.0, kp_angular: 1.5, kd_angular: 0.05, vx_max, wz_max, previous_heading: None }
    }

    /// The command for `waypoint`, called every `dt` seconds.
    pub fn command(&mut self, waypoint: [f64; 2], dt: f64) -> [f64; 3] {
        let distance = waypoint[0].hypot(waypoint[1]);
        if distance < 1e-6 {
            self.previous_heading = None;
            return [0.0; 3];
        }
        let heading = waypoint[1].atan2(waypoint[0]);
        let rate = self.previous_heading.map_or(0.0, |p| (heading - p) / dt.max(1e-6));
        self.previous_heading = Some(heading);
        let wz = (self.kp_angular * heading + self.kd_angular * rate).clamp(-self.wz_max, self.wz_max);
        let vx = (self.kp_linear * distance).min(self.vx_max) * heading.cos().max(0.0);
        [vx, 0.0, wz]
    }
}

/// Keeps the body off the walls and furniture that the depth scan saw while it heads for its
/// waypoint. The planner's waypoints keep the base's path clear, but a walking body's legs and
/// trunk reach beyond it: a robot passing a door frame or cutting a corner brushes it and stops
/// there, pinned. Each obstacle nearer the body's footprint than `margin_m` pushes the body
/// sideways away from it (the nearest on each side: a doorway's two frames balance) and slows
/// it when it lies ahead, so that it turns before it touches. The scan sees 160° ahead, so the
/// scans of the last `MEMORY_S` are kept in the world frame: what the body passes stays known
/// after it leaves the view.
#[derive(Clone, Debug)]
pub struct Avoidance {
    /// How near (m) an obstacle may come to the footprint before it pushes.
    pub margin_m: f64,
    /// The footprint: half its length along the heading and half its width (m).
    half_length: f64,
    half_width: f64,
    /// Obstacles seen by recent scans (world frame, m), with when each scan was taken (s).
    scans: VecDeque<(f64, Vec<[f64; 2]>)>,
}

/// How long a scan's obstacles are remembered (s): at the loop's 0.5 m/s, the body's length.
const MEMORY_S: f64 = 1.0;

impl Avoidance {
    pub fn new(margin_m: f64, half_length: f64, half_width: f64) -> Self {
        Self { margin_m, half_length, half_width, scans: VecDeque::new() }
    }

    /// Adds the obstacles a scan saw at time `t` (s; world frame, m) and forgets old scans.
    pub fn remember(&mut self, t: f64, obstacles: Vec<[f64; 2]>) {
        while self.scans.front().is_some_and(|(seen, _)| t - seen > MEMORY_S) {
            self.scans.pop_front();
        }
        self.scans.push_back((t, obstacles));
    }

    /// `command` ([vx, vy, wz]) for a body at `position` facing `yaw`, with a sideways push
    /// of up to `vy_max` and the forward speed cut near what lies ahead.
    pub fn adjust(&self, command: [f64; 3], position: [f64; 2], yaw: f64, vy_max: f64) -> [f64; 3] {
        if self.margin_m <= 0.0 {
            return command;
        }
        // The strongest push from the left, from the right and from ahead, each in [0, 1].
        let (mut from_left, mut from_right, mut from_ahead) = (0.0f64, 0.0f64, 0.0f64);
        for &o in self.scans.iter().flat_map(|(_, seen)| seen) {
            let [x, y] = to_robot_frame(o, position, yaw);
            let (gx, gy) = ((x.abs() - self.half_length).max(0.0), (y.abs() - self.half_width).max(0.0));
            let gap = gx.hypot(gy);
            if gap >= self.margin_m {
                continue;
            }
            let push = 1.0 - gap / self.margin_m;
            if gy == 0.0 && x > 0.0 && gx > 0.0 {
                // In the footprint's way: slow down, no side to push away from.
                from_ahead = from_ahead.max(push);
                continue;
            }
            // Beside or diagonally ahead, the sideways share of the push; inside the
            // footprint (gap 0) all of it, away from the nearer side.
            let across = if gap > 0.0 { gy / gap } else { 1.0 };
            if y >= 0.0 {
                from_left = from_left.max(push * across);
            } else {
                from_right = from_right.max(push * across);
            }
        }
        let vy = (command[1] + vy_max * (from_right - from_left)).clamp(-vy_max, vy_max);
        [command[0] * (1.0 - from_ahead), vy, command[2]]
    }
}

/// A point of the world's floor (m) in the frame of a robot at `position` facing `yaw`.
pub fn to_robot_frame(point: [f64; 2], position: [f64; 2], yaw: f64) -> [f64; 2] {
    let (dx, dy) = (point[0] - position[0], point[1] - position[1]);
    [dx * yaw.cos() + dy * yaw.sin(), -dx * yaw.sin() + dy * yaw.cos()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ahead_walks_aside_turns_behind_turns_on_the_spot() {
        let mut c = WaypointController::new(0.8, 1.0);
        let ahead = c.command([2.0, 0.0], 0.02);
        assert!((ahead[0] - 0.8).abs() < 1e-9 && ahead[2].abs() < 1e-9);
        let mut c = WaypointController::new(0.8, 1.0);
        let left = c.command([1.0, 1.0], 0.02);
        assert!(left[0] > 0.0 && left[0] < 0.8 && left[2] > 0.5);
        let mut c = WaypointController::new(0.8, 1.0);
        let behind = c.command([-1.0, 0.1], 0.02);
        assert_eq!(behind[0], 0.0);
        assert!((behind[2] - 1.0).abs() < 1e-9, "full turn rate toward the waypoint: {behind:?}");
    }

    /// A body 0.6 m long and 0.3 m wide (half 0.3 × 0.15) at the origin facing +x.
    fn avoiding(obstacles: Vec<[f64; 2]>) -> Avoidance {
        let mut a = Avoidance::new(0.2, 0.3, 0.15);
        a.remember(0.0, obstacles);
        a
    }

    #[test]
    fn an_obstacle_beside_pushes_the_body_away_and_one_ahead_slows_it() {
        let forward = [0.5, 0.0, 0.1];
        // A wall along the left, 0.1 m from the body's side: pushed right, half the push.
        let left = avoiding((-5..=5).map(|i| [0.1 * f64::from(i), 0.25]).collect());
        let c = left.adjust(forward, [0.0, 0.0], 0.0, 0.4);
        assert!((c[1] + 0.2).abs() < 1e-9 && c[0] == 0.5 && c[2] == 0.1, "{c:?}");
        // Mirrored: pushed left.
        let right = avoiding((-5..=5).map(|i| [0.1 * f64::from(i), -0.25]).collect());
        assert!((right.adjust(forward, [0.0, 0.0], 0.0, 0.4)[1] - 0.2).abs() < 1e-9);
        // A doorway as wide on both sides: the pushes balance.
        let door = avoiding(vec![[0.0, 0.25], [0.0, -0.25]]);
        assert!(door.adjust(forward, [0.0, 0.0], 0.0, 0.4)[1].abs() < 1e-12);
        // A wall 0.05 m ahead of the front: three quarters of the speed cut.
        let ahead = avoiding(vec![[0.35, 0.0]]);
        let c = ahead.adjust(forward, [0.0, 0.0], 0.0, 0.4);
        assert!((c[0] - 0.125).abs() < 1e-9 && c[1].abs() < 1e-12, "{c:?}");
        // Beyond the margin nothing changes; nor with the margin 0.
        assert_eq!(avoiding(vec![[0.0, 0.4], [0.55, 0.0]]).adjust(forward, [0.0, 0.0], 0.0, 0.4), forward);
        let mut off = Avoidance::new(0.0, 0.3, 0.15);
        off.remember(0.0, vec![[0.0, 0.2]]);
        assert_eq!(off.adjust(forward, [0.0, 0.0], 0.0, 0.4), forward);
    }

    #[test]
    fn the_obstacles_are_read_in_the_body_frame_and_forgotten_after_a_second() {
        // A post at (2, 1.4), north of a body at (2, 1) facing north (+y): ahead of it.
        let mut a = avoiding(vec![[2.0, 1.4]]);
        let c = a.adjust([0.5, 0.0, 0.0], [2.0, 1.0], std::f64::consts::FRAC_PI_2, 0.4);
        assert!(c[0] < 0.5 && c[1].abs() < 1e-9, "{c:?}");
        a.remember(0.5, Vec::new());
        assert!(a.adjust([0.5, 0.0, 0.0], [2.0, 1.0], std::f64::consts::FRAC_PI_2, 0.4)[0] < 0.5);
        a.remember(1.5, Vec::new());
        assert_eq!(a.adjust([0.5, 0.0, 0.0], [2.0, 1.0], std::f64::consts::FRAC_PI_2, 0.4), [0.5, 0.0, 0.0]);
    }
}
