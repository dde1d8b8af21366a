//! How a file's joints are read into the canonical convention (docs/design.md §3): abduction about +x,
//! thigh and knee about +y of the base frame, knee flexion negative, knees pointing back.
//!
//! A file may turn any joint the other way (an axis of `0 -1 0` with its range and keyframe
//! negated is the same robot), write every axis as local z in rotated bodies, or mirror the
//! left and right abduction axes. None of that may reach the environment or the policy, so the
//! direction of each joint is read from the model's geometry, never from its numbers: the joint
//! axis is taken in the base frame at the nominal pose, and its sign against the canonical axis
//! is the joint's [`JointMap`] sign. [`crate::RobotSim`] applies the signs to every angle,
//! velocity and torque that crosses between the policy's side and MuJoCo's, and the robot's
//! default pose and joint ranges are stored already mapped; nothing else converts.
//!
//! With the axes canonical, knee flexion is negative exactly when the knee points back, so the
//! one thing the signs cannot make canonical is a knee bent forward (the hind legs of an "X"
//! configuration). That is read from where the knee sits against the hip-to-foot line and
//! handled where the pose is chosen (see [`crate::Robot::describe`]).

use quadnav_physics::math::{Vec3, cross, norm, scale, sub};
use serde::{Deserialize, Serialize};

/// Leg order of the canonical joint layout (docs/design.md §3).
pub const LEGS: [&str; 4] = ["FL", "FR", "RL", "RR"];

/// Joint roles within a leg, in canonical order.
pub const ROLES: [&str; 3] = ["hip", "thigh", "calf"];

/// The canonical joint name for index `i` in 0..12 (`FL_hip`, `FL_thigh`, …, `RR_calf`).
pub fn canonical_joint(i: usize) -> String {
    format!("{}_{}", LEGS[i / 3], ROLES[i % 3])
}

/// The smallest share of a joint's axis that must lie along its canonical axis. A hip whose
/// axis is closer to the base's y or z than to its x is not an abduction joint; refusing it is
/// clearer than walking it with the wrong meaning.
pub const MIN_AXIS_ALIGNMENT: f64 = 0.7;

/// The canonical axis of each joint role in the base frame: abduction about x, thigh and knee
/// about y.
pub const CANONICAL_AXES: [Vec3; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]];

/// Per joint in canonical order, +1 where the file's angle already is the canonical one and −1
/// where it is negated. Zero offsets are not part of the map: the policy sees joint angles
/// relative to the default pose, which is a pose of the file (keyframe or stand search), so a
/// file's zero never matters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointMap {
    pub sign: [f64; 12],
}

impl Default for JointMap {
    fn default() -> Self {
        Self { sign: [1.0; 12] }
    }
}

impl JointMap {
    /// A file's joint angles (or velocities), in canonical order, as canonical ones.
    pub fn to_canonical(&self, file: [f64; 12]) -> [f64; 12] {
        // + 0.0 turns a negated zero into a plain one, for printing.
        std::array::from_fn(|i| self.sign[i] * file[i] + 0.0)
    }

    /// Canonical joint angles, velocities or torques as the file's. The map is its own inverse.
    pub fn to_file(&self, canonical: [f64; 12]) -> [f64; 12] {
        self.to_canonical(canonical)
    }

    /// A file's joint range as a canonical one (negated and swapped where the sign is −1).
    pub fn range_to_canonical(&self, i: usize, range: [f64; 2]) -> [f64; 2] {
        if self.sign[i] > 0.0 { range } else { [-range[1], -range[0]] }
    }

    /// Joints whose sign is −1, by canonical name, for messages and `robot info`.
    pub fn negated(&self) -> Vec<String> {
        (0..12).filter(|&i| self.sign[i] < 0.0).map(canonical_joint).collect()
    }
}

/// Which way a knee bends: back (the knee behind the hip-to-foot line, as on Unitree's robots
/// and every body the policy trained on) or forward.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KneeBend {
    Back,
    Forward,
}

/// A short name for four knees' bends, front legs first: `all back`, `X (hind knees forward)`,
/// and so on.
pub fn knee_configuration(knees: &[KneeBend; 4]) -> String {
    use KneeBend::{Back, Forward};
    match knees {
        [Back, Back, Back, Back] => "all knees back".to_string(),
        [Forward, Forward, Forward, Forward] => "all knees forward".to_string(),
        [Back, Back, Forward, Forward] => "X: front knees back, hind knees forward".to_string(),
        [Forward, Forward, Back, Back] => "O: front knees forward, hind knees back".to_string(),
        _ => {
            let forward: Vec<&str> = (0..4).filter(|&l| knees[l] == Forward).map(|l| LEGS[l]).collect();
            format!("mixed: {} knees forward", forward.join(", "))
        }
    }
}

/// Where the default pose came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// The file's keyframe of that name (`home`, else the first).
    Keyframe { name: String },
    /// The stand search: feet under the hips at `height_fraction` of the stretched leg, knees
    /// back, found from the model's geometry whatever the file's zero pose is. `why` says why
    /// no keyframe was used.
    StandSearch { height_fraction: f64, why: String },
}

impl PoseSource {
    pub fn describe(&self) -> String {
        match self {
            PoseSource::Keyframe { name } => format!("keyframe '{name}'"),
            PoseSource::StandSearch { height_fraction, why } => {
                format!("stand search (hips at {height_fraction:.2} of the stretched leg; {why})")
            }
        }
    }
}

/// The sign that maps a joint turning about `axis` (base frame) to the canonical axis of
/// `role` (0 abduction, 1 thigh, 2 knee), or why it cannot be mapped.
pub fn axis_sign(role: usize, axis: Vec3) -> Result<f64, String> {
    let along = dot(axis, CANONICAL_AXES[role]) / norm(axis).max(1e-12);
    if along.abs() < MIN_AXIS_ALIGNMENT {
        let want = if role == 0 { "x (abduction)" } else { "y" };
        return Err(format!(
            "turns about ({:.2}, {:.2}, {:.2}) in the base frame at the nominal pose, not about the base's {want} axis",
            axis[0], axis[1], axis[2]
        ));
    }
    Ok(along.signum())
}

/// The angle from `u` to `v` about `axis` (right-handed), both projected onto the plane normal
/// to it, in (−π, π].
pub fn signed_angle(u: Vec3, v: Vec3, axis: Vec3) -> f64 {
    let n = scale(axis, 1.0 / norm(axis).max(1e-12));
    let (u, v) = (project(u, n), project(v, n));
    dot(cross(u, v), n).atan2(dot(u, v))
}

/// The knee's interior angle as seen about its canonical axis: from the knee-to-hip to the
/// knee-to-foot direction. Positive for a knee that points back (with the canonical +y axis a
/// backward knee opens from the thigh toward the front), negative for one that points forward.
pub fn knee_opening(hip: Vec3, knee: Vec3, foot: Vec3, canonical_knee_axis: Vec3) -> f64 {
    signed_angle(sub(hip, knee), sub(foot, knee), canonical_knee_axis)
}

/// The bend of a knee whose [`knee_opening`] is `opening`.
pub fn knee_bend(opening: f64) -> KneeBend {
    if opening >= 0.0 { KneeBend::Back } else { KneeBend::Forward }
}

/// The rotation `d` about `hip_axis` (file direction, so the hip angle grows by `d`) that turns
/// `thigh_axis` horizontal in the base frame, the smallest of the two. A leg whose thigh axis is
/// horizontal swings in a vertical plane, as every leg the policy trained on does.
pub fn level_thigh_axis(hip_axis: Vec3, thigh_axis: Vec3) -> f64 {
    let u = scale(hip_axis, 1.0 / norm(hip_axis).max(1e-12));
    let t = thigh_axis;
    let ut = dot(u, t);
    // Rodrigues: the z component of t rotated by d about u is A cos d + B sin d + C.
    let a = t[2] - u[2] * ut;
    let b = cross(u, t)[2];
    let c = u[2] * ut;
    let r = a.hypot(b);
    if r < 1e-9 || (c / r).abs() > 1.0 {
        return 0.0;
    }
    let phase = b.atan2(a);
    let spread = (-c / r).acos();
    let (d1, d2) = (wrap_angle(phase + spread), wrap_angle(phase - spread));
    let d = if d1.abs() <= d2.abs() { d1 } else { d2 };
    // A level axis stays where it is, not a rounding error away.
    if d.abs() < 1e-12 { 0.0 } else { d }
}

/// The angle equivalent to `q` (whole turns apart) that lies in `range` and is nearest to
/// `near`, if any lies in it: a file may place its zero anywhere on the circle, and a joint
/// with several turns of range should stand near where the file starts it, not a turn away.
/// Without limits (equal bounds), the equivalent nearest to `near`.
pub fn into_range(q: f64, range: [f64; 2], near: f64) -> Option<f64> {
    let nearest = near + wrap_angle(q - near);
    if range[0] >= range[1] {
        return Some(nearest);
    }
    let turn = 2.0 * std::f64::consts::PI;
    (-3..=3)
        .map(|k| nearest + k as f64 * turn)
        .filter(|&x| (range[0] - 1e-9..=range[1] + 1e-9).contains(&x))
        .min_by(|a, b| (a - near).abs().total_cmp(&(b - near).abs()))
}

/// `x` as an angle in (−π, π].
pub fn wrap_angle(x: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let w = (x + pi).rem_euclid(2.0 * pi) - pi;
    if w <= -pi { w + 2.0 * pi } else { w }
}

fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn project(v: Vec3, unit_normal: Vec3) -> Vec3 {
    sub(v, scale(unit_normal, dot(v, unit_normal)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signs_follow_the_axis_in_the_base_frame() {
        assert_eq!(axis_sign(0, [1.0, 0.0, 0.0]), Ok(1.0));
        assert_eq!(axis_sign(0, [-0.99, 0.1, 0.0]), Ok(-1.0));
        assert_eq!(axis_sign(2, [0.0, -1.0, 0.0]), Ok(-1.0));
        assert!(axis_sign(1, [0.0, 0.0, 1.0]).unwrap_err().contains("not about the base's y axis"));
    }

    #[test]
    fn a_unitree_knee_opens_positive_and_a_forward_knee_negative() {
        // Go2 `home`: thigh 0.9, knee -1.8 about +y, 0.213 m links.
        let (t, k) = (0.9f64, -1.8f64);
        let knee = [-0.213 * t.sin(), 0.0, -0.213 * t.cos()];
        let foot = [knee[0] - 0.213 * (t + k).sin(), 0.0, knee[2] - 0.213 * (t + k).cos()];
        let opening = knee_opening([0.0; 3], knee, foot, [0.0, 1.0, 0.0]);
        assert!((opening - (std::f64::consts::PI + k)).abs() < 1e-9, "{opening}");
        assert_eq!(knee_bend(opening), KneeBend::Back);
        let mirrored = |p: Vec3| [-p[0], p[1], p[2]];
        let forward = knee_opening([0.0; 3], mirrored(knee), mirrored(foot), [0.0, 1.0, 0.0]);
        assert_eq!(knee_bend(forward), KneeBend::Forward);
    }

    #[test]
    fn a_tilted_thigh_axis_is_levelled_by_the_hip() {
        let tilt = 0.3f64;
        let thigh = [0.0, tilt.cos(), tilt.sin()];
        let d = level_thigh_axis([1.0, 0.0, 0.0], thigh);
        assert!((d + tilt).abs() < 1e-9, "{d}");
        assert_eq!(level_thigh_axis([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), 0.0);
    }

    #[test]
    fn angles_shift_by_whole_turns_into_their_range() {
        let turn = 2.0 * std::f64::consts::PI;
        let q = into_range(-1.8 + turn, [-2.7, -0.8], 0.0).unwrap();
        assert!((q + 1.8).abs() < 1e-9);
        assert_eq!(into_range(1.8, [-2.7, -0.8], 0.0), None);
        // Three turns of range: the equivalent nearest the start, not the lowest.
        let q = into_range(0.87 - turn, [-9.42, 9.42], 0.0).unwrap();
        assert!((q - 0.87).abs() < 1e-9, "{q}");
        assert!((into_range(0.87 + 2.0 * turn, [0.0, 0.0], 0.0).unwrap() - 0.87).abs() < 1e-9);
    }

    #[test]
    fn the_map_negates_angles_and_ranges() {
        let mut map = JointMap::default();
        map.sign[2] = -1.0;
        let q = map.to_canonical([0.5; 12]);
        assert_eq!((q[1], q[2]), (0.5, -0.5));
        assert_eq!(map.to_file(q), [0.5; 12]);
        assert_eq!(map.range_to_canonical(2, [0.8, 2.7]), [-2.7, -0.8]);
        assert_eq!(map.negated(), ["FL_calf"]);
    }
}
