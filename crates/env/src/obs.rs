//! The actor's and the critic's observations, with their exact layout and scales.
//!
//! One actor frame (docs/design.md §3, paper Eq. 2 plus command, last action and the gait clock):
//!
//! | slice | what | scale |
//! |---|---|---|
//! | 0..3 | base linear velocity, base frame, m/s (the IMU's estimate in a real robot) | 2.0 |
//! | 3..6 | base angular velocity, base frame, rad/s | 0.25 |
//! | 6..9 | projected gravity | 1.0 |
//! | 9..21 | joint positions minus the default pose, rad | 1.0 |
//! | 21..33 | joint velocities, rad/s | 0.05 |
//! | 33..36 | command vx, vy, wz | 2.0, 2.0, 0.25 |
//! | 36..48 | last action | 1.0 |
//! | 48..50 | gait clock sin 2πφ, cos 2πφ | 1.0 |
//!
//! The gait clock is walk-these-ways' own input: the gait rewards follow it, so the policy must
//! see it. The actor observation is the current frame followed by the H previous ones, newest
//! first. The critic sees the current frame without noise, then the privileged part
//! ([`PRIVILEGED`]), which the actor never sees, and, where the config asks for it, the ground
//! ahead of the body ([`HEIGHT_SCAN_AHEAD`]).

use serde::{Deserialize, Serialize};

pub const FRAME: usize = 50;

/// (name, size) of each field of an actor frame, in order.
pub const FRAME_FIELDS: [(&str, usize); 8] = [
    ("base_lin_vel", 3),
    ("base_ang_vel", 3),
    ("projected_gravity", 3),
    ("joint_pos_offset", 12),
    ("joint_vel", 12),
    ("command", 3),
    ("last_action", 12),
    ("gait_clock", 2),
];

pub const LIN_VEL_SCALE: f64 = 2.0;
pub const ANG_VEL_SCALE: f64 = 0.25;
pub const JOINT_VEL_SCALE: f64 = 0.05;
pub const COMMAND_SCALE: [f64; 3] = [LIN_VEL_SCALE, LIN_VEL_SCALE, ANG_VEL_SCALE];

/// The scale of every element of a frame.
pub fn frame_scales() -> Vec<f64> {
    let mut s = Vec::with_capacity(FRAME);
    s.extend([LIN_VEL_SCALE; 3]);
    s.extend([ANG_VEL_SCALE; 3]);
    s.extend([1.0; 3 + 12]);
    s.extend([JOINT_VEL_SCALE; 12]);
    s.extend(COMMAND_SCALE);
    s.extend([1.0; 12 + 2]);
    s
}

/// (name, size) of the privileged critic fields after the current frame.
pub const PRIVILEGED: [(&str, usize); 7] = [
    ("morphology", 12),
    ("friction", 1),
    ("payload_kg", 1),
    ("gain_factors", 2),
    ("foot_contact", 4),
    ("foot_clearance_3x3", 36),
    ("base_height_over_terrain", 1),
];

pub const PRIVILEGED_SIZE: usize = 57;
pub const CRITIC: usize = FRAME + PRIVILEGED_SIZE;

/// The critic's optional view of the ground ahead (`EnvConfig::critic_height_scan`), after the
/// privileged part: points this far ahead of the base and to its left (m, in its heading frame),
/// ahead-major; each the rise of the ground there over the ground under the base, times
/// [`HEIGHT_SCAN_SCALE`] (a 0.2 m step reads 1).
pub const HEIGHT_SCAN_AHEAD: [f64; 6] = [0.15, 0.3, 0.45, 0.6, 0.75, 0.9];
pub const HEIGHT_SCAN_ACROSS: [f64; 3] = [0.25, 0.0, -0.25];
pub const HEIGHT_SCAN_SIZE: usize = HEIGHT_SCAN_AHEAD.len() * HEIGHT_SCAN_ACROSS.len();
pub const HEIGHT_SCAN_SCALE: f64 = 5.0;

/// The critic's observation size, with or without the height scan.
pub fn critic_size(height_scan: bool) -> usize {
    CRITIC + if height_scan { HEIGHT_SCAN_SIZE } else { 0 }
}

/// Everything a checkpoint must agree with to drive this environment: saved with it, compared
/// when it is loaded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationLayout {
    pub frame: Vec<(String, usize)>,
    pub frame_scales: Vec<f64>,
    pub history: usize,
    pub actor_size: usize,
    pub critic_size: usize,
    pub action_size: usize,
    pub action_scale: f64,
    pub joint_order: Vec<String>,
}

impl ObservationLayout {
    pub fn new(history: usize, action_scale: f64, critic_height_scan: bool) -> Self {
        Self {
            frame: FRAME_FIELDS.iter().map(|(n, s)| (n.to_string(), *s)).collect(),
            frame_scales: frame_scales(),
            history,
            actor_size: FRAME * (history + 1),
            critic_size: critic_size(critic_height_scan),
            action_size: 12,
            action_scale,
            joint_order: (0..12).map(quadnav_robots::canonical_joint).collect(),
        }
    }
}

/// The raw quantities of one frame, before scaling and noise.
pub struct FrameInput<'a> {
    pub lin_vel: [f64; 3],
    pub ang_vel: [f64; 3],
    pub gravity: [f64; 3],
    pub joint_offset: [f64; 12],
    pub joint_vel: [f64; 12],
    pub command: [f64; 3],
    pub last_action: &'a [f64; 12],
    pub phase: f64,
}

/// Writes one scaled frame. `noise` gives, per field kind, a draw in [-1, 1] times the noise
/// scale in physical units (zero for the critic).
pub fn write_frame(out: &mut [f32], f: &FrameInput, noise: &mut impl FnMut(NoiseKind) -> f64) {
    let mut i = 0;
    let mut put = |v: f64| {
        out[i] = v as f32;
        i += 1;
    };
    for v in f.lin_vel {
        put((v + noise(NoiseKind::LinVel)) * LIN_VEL_SCALE);
    }
    for v in f.ang_vel {
        put((v + noise(NoiseKind::AngVel)) * ANG_VEL_SCALE);
    }
    for v in f.gravity {
        put(v + noise(NoiseKind::Gravity));
    }
    for v in f.joint_offset {
        put(v + noise(NoiseKind::JointPos));
    }
    for v in f.joint_vel {
        put((v + noise(NoiseKind::JointVel)) * JOINT_VEL_SCALE);
    }
    for (v, s) in f.command.iter().zip(COMMAND_SCALE) {
        put(v * s);
    }
    for &v in f.last_action {
        put(v);
    }
    let angle = 2.0 * std::f64::consts::PI * f.phase;
    put(angle.sin());
    put(angle.cos());
}

#[derive(Clone, Copy, Debug)]
pub enum NoiseKind {
    LinVel,
    AngVel,
    Gravity,
    JointPos,
    JointVel,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_layout_adds_up() {
        assert_eq!(FRAME_FIELDS.iter().map(|f| f.1).sum::<usize>(), FRAME);
        assert_eq!(frame_scales().len(), FRAME);
        assert_eq!(PRIVILEGED.iter().map(|f| f.1).sum::<usize>(), PRIVILEGED_SIZE);
        let layout = ObservationLayout::new(5, 0.25, false);
        assert_eq!(layout.actor_size, 300);
        assert_eq!(layout.joint_order[0], "FL_hip");
    }

    #[test]
    fn a_frame_is_scaled_as_documented() {
        let action = [0.5; 12];
        let input = FrameInput {
            lin_vel: [1.0, 0.0, 0.0],
            ang_vel: [0.0, 0.0, 2.0],
            gravity: [0.0, 0.0, -1.0],
            joint_offset: [0.1; 12],
            joint_vel: [10.0; 12],
            command: [0.5, 0.0, 1.0],
            last_action: &action,
            phase: 0.25,
        };
        let mut out = [0f32; FRAME];
        write_frame(&mut out, &input, &mut |_| 0.0);
        assert_eq!(out[0], 2.0);
        assert_eq!(out[5], 0.5);
        assert_eq!(out[8], -1.0);
        assert!((out[9] - 0.1).abs() < 1e-7);
        assert_eq!(out[21], 0.5);
        assert_eq!(out[33], 1.0);
        assert_eq!(out[35], 0.25);
        assert_eq!(out[36], 0.5);
        assert!((out[48] - 1.0).abs() < 1e-7 && out[49].abs() < 1e-7);
    }
}
