//! From a waypoint to a velocity command: the layer between the planner (waypoints at ~4 Hz)
//! and the locomotion policy (velocity commands at 50 Hz).

/// Turns the waypoint to head for, in the robot's frame (x forward, y left, m), into
/// [vx, vy, wz]: a PD on the heading error for the turn rate, and a forward speed proportional to
/// the distance that slows down as the heading error grows (a robot facing away from its
/// waypoint turns on the spot first). No sideways command: NoMaD's own controller has none, and
/// turning keeps the camera on the path.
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
}
