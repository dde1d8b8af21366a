//! The reward terms, one documented function each (paper Table 2 as docs/design.md §4 reads its
//! misprinted formulas), evaluated on a [`RewardState`] so each can be tested on hand-made
//! states. The environment multiplies each by its weight ([`RewardConfig`]) and by the policy
//! step.

use crate::config::RewardConfig;

/// Names of the terms, in the order of [`terms`]'s output and of per-term episode sums.
pub const TERM_NAMES: [&str; 19] = [
    "tracking_lin_vel",
    "tracking_ang_vel",
    "collision",
    "fall",
    "lin_vel_z",
    "ang_vel_xy",
    "torques",
    "dof_acc",
    "action_rate",
    "action_smoothness",
    "swing_foot_force",
    "stance_foot_velocity",
    "feet_slide",
    "joint_deviation",
    "orientation",
    "feet_air_time",
    "alive",
    "feet_clearance",
    "stumble",
];

pub const NUM_TERMS: usize = TERM_NAMES.len();

/// Index of the fall term, which `only_positive` never clips.
pub const FALL: usize = 3;

/// What the reward terms read after a policy step.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct RewardState {
    /// Command [vx, vy, wz] in the base frame.
    pub command: [f64; 3],
    /// Base linear and angular velocity in the base frame.
    pub lin_vel: [f64; 3],
    pub ang_vel: [f64; 3],
    pub projected_gravity: [f64; 3],
    pub joint_pos: [f64; 12],
    pub default_pose: [f64; 12],
    pub joint_acc: [f64; 12],
    pub torques: [f64; 12],
    /// This action and the two before it.
    pub actions: [[f64; 12]; 3],
    /// Contact force magnitude (N) and xy speed (m/s) of each foot.
    pub foot_force: [f64; 4],
    pub foot_speed_xy: [f64; 4],
    pub foot_contact: [bool; 4],
    /// Desired stance probability of each foot from the gait clock (1 = stance).
    pub desired_contact: [f64; 4],
    /// Seconds each foot had been in the air when it touched down this step (0 otherwise).
    pub air_time_at_touchdown: [f64; 4],
    /// Height of each foot's bottom above the terrain under it, m.
    #[serde(default)]
    pub foot_clearance: [f64; 4],
    /// The clearance `feet_clearance` asks of a swinging foot, m (a share of the leg's length).
    #[serde(default)]
    pub swing_height: f64,
    /// A foot pushed more sideways than down against the terrain (a riser, a box's side).
    #[serde(default)]
    pub foot_stumble: [bool; 4],
    /// A thigh, calf or hip touched the ground.
    pub collision: bool,
    /// The episode ended with the base tilted past 60° or the trunk on the ground.
    pub fell: bool,
}

fn sq(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum()
}

/// exp(-|cmd_xy - v_xy|² / σ²): 1 when the planar velocity matches the command.
pub fn tracking_lin_vel(s: &RewardState, sigma: f64) -> f64 {
    (-(sq(&[s.command[0] - s.lin_vel[0], s.command[1] - s.lin_vel[1]])) / sigma).exp()
}

/// exp(-(cmd_wz - wz)² / σ²).
pub fn tracking_ang_vel(s: &RewardState, sigma: f64) -> f64 {
    (-(s.command[2] - s.ang_vel[2]).powi(2) / sigma).exp()
}

/// 1 on a step where a leg other than at its foot touches the ground.
pub fn collision(s: &RewardState) -> f64 {
    f64::from(u8::from(s.collision))
}

/// 1 on the step the robot falls.
pub fn fall(s: &RewardState) -> f64 {
    f64::from(u8::from(s.fell))
}

/// v_z²: bouncing.
pub fn lin_vel_z(s: &RewardState) -> f64 {
    s.lin_vel[2].powi(2)
}

/// |ω_xy|²: rolling and pitching.
pub fn ang_vel_xy(s: &RewardState) -> f64 {
    sq(&s.ang_vel[..2])
}

/// |τ|².
pub fn torques(s: &RewardState) -> f64 {
    sq(&s.torques)
}

/// |q̈|².
pub fn dof_acc(s: &RewardState) -> f64 {
    sq(&s.joint_acc)
}

/// |a_t - a_{t-1}|².
pub fn action_rate(s: &RewardState) -> f64 {
    let [a, b, _] = &s.actions;
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum()
}

/// |a_t - 2 a_{t-1} + a_{t-2}|².
pub fn action_smoothness(s: &RewardState) -> f64 {
    let [a, b, c] = &s.actions;
    (0..12).map(|i| (a[i] - 2.0 * b[i] + c[i]).powi(2)).sum()
}

/// Σ (1 - C) (1 - exp(-|f|² / 100)): force on feet that the gait wants in the air
/// (walk-these-ways' swing term, read as a penalty).
pub fn swing_foot_force(s: &RewardState) -> f64 {
    (0..4).map(|i| (1.0 - s.desired_contact[i]) * (1.0 - (-s.foot_force[i].powi(2) / 100.0).exp())).sum()
}

/// Σ C (1 - exp(-|v_xy|² / 2)): motion of feet the gait wants on the ground.
pub fn stance_foot_velocity(s: &RewardState) -> f64 {
    (0..4).map(|i| s.desired_contact[i] * (1.0 - (-s.foot_speed_xy[i].powi(2) / 2.0).exp())).sum()
}

/// Σ over feet in contact of |v_xy|²: slipping.
pub fn feet_slide(s: &RewardState) -> f64 {
    (0..4).filter(|&i| s.foot_contact[i]).map(|i| s.foot_speed_xy[i].powi(2)).sum()
}

/// |q - q_default|².
pub fn joint_deviation(s: &RewardState) -> f64 {
    s.joint_pos.iter().zip(&s.default_pose).map(|(q, d)| (q - d).powi(2)).sum()
}

/// |g_xy|²: the base not level.
pub fn orientation(s: &RewardState) -> f64 {
    sq(&s.projected_gravity[..2])
}

/// Σ (air time - threshold) at touchdown, when walking is commanded (legged_gym's).
pub fn feet_air_time(s: &RewardState, threshold: f64) -> f64 {
    if (s.command[0].powi(2) + s.command[1].powi(2)).sqrt() < 0.1 {
        return 0.0;
    }
    s.air_time_at_touchdown.iter().filter(|&&t| t > 0.0).map(|t| t - threshold).sum()
}

/// 1 on every step the robot has not fallen: makes living worth more than an early fall when
/// the penalties outweigh the tracking reward early in training.
pub fn alive(s: &RewardState) -> f64 {
    f64::from(u8::from(!s.fell))
}

/// Σ over feet in the air of ((h* - h)⁺ / h*)² tanh(2 |v_xy|): a foot that moves forward lower
/// than the swing height h* above the terrain under it, the toe that catches a step's edge.
/// One-sided, so a higher step costs nothing; zero for a foot at rest.
pub fn feet_clearance(s: &RewardState) -> f64 {
    if s.swing_height <= 0.0 {
        return 0.0;
    }
    (0..4)
        .filter(|&i| !s.foot_contact[i])
        .map(|i| {
            ((s.swing_height - s.foot_clearance[i]).max(0.0) / s.swing_height).powi(2)
                * (2.0 * s.foot_speed_xy[i]).tanh()
        })
        .sum()
}

/// Feet pushing more sideways than down (legged_gym's stumble: |f_xy| > 2 |f_z|).
pub fn stumble(s: &RewardState) -> f64 {
    s.foot_stumble.iter().filter(|&&b| b).count() as f64
}

/// Every term, unweighted, in [`TERM_NAMES`] order.
pub fn terms(s: &RewardState, c: &RewardConfig) -> [f64; NUM_TERMS] {
    [
        tracking_lin_vel(s, c.tracking_sigma),
        tracking_ang_vel(s, c.tracking_sigma),
        collision(s),
        fall(s),
        lin_vel_z(s),
        ang_vel_xy(s),
        torques(s),
        dof_acc(s),
        action_rate(s),
        action_smoothness(s),
        swing_foot_force(s),
        stance_foot_velocity(s),
        feet_slide(s),
        joint_deviation(s),
        orientation(s),
        feet_air_time(s, c.air_time_threshold),
        alive(s),
        feet_clearance(s),
        stumble(s),
    ]
}

/// The weights in [`TERM_NAMES`] order.
pub fn weights(c: &RewardConfig) -> [f64; NUM_TERMS] {
    [
        c.tracking_lin_vel,
        c.tracking_ang_vel,
        c.collision,
        c.fall,
        c.lin_vel_z,
        c.ang_vel_xy,
        c.torques,
        c.dof_acc,
        c.action_rate,
        c.action_smoothness,
        c.swing_foot_force,
        c.stance_foot_velocity,
        c.feet_slide,
        c.joint_deviation,
        c.orientation,
        c.feet_air_time,
        c.alive,
        c.feet_clearance,
        c.stumble,
    ]
}

/// The desired stance probability of each foot for a trot at gait phase `phase` in [0, 1)
/// (FL and RR together, FR and RL half a period later, duty factor 0.5), smoothed as in
/// walk-these-ways with a normal CDF of width κ = 0.07 so that the reward changes continuously.
pub fn trot_contact(phase: f64) -> [f64; 4] {
    const OFFSETS: [f64; 4] = [0.0, 0.5, 0.5, 0.0];
    let kappa = 0.07;
    let cdf = |x: f64| 0.5 * (1.0 + libm::erf(x / (kappa * std::f64::consts::SQRT_2)));
    OFFSETS.map(|offset| {
        let p = (phase + offset).rem_euclid(1.0);
        // Stance on [0, 0.5), swing on [0.5, 1), wrapping around.
        cdf(p) * (1.0 - cdf(p - 0.5)) + cdf(p - 1.0) * (1.0 - cdf(p - 1.5))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn standing() -> RewardState {
        RewardState {
            projected_gravity: [0.0, 0.0, -1.0],
            desired_contact: [1.0; 4],
            foot_contact: [true; 4],
            ..Default::default()
        }
    }

    #[test]
    fn tracking_is_one_on_target_and_falls_with_the_error() {
        let mut s = standing();
        s.command = [0.5, 0.0, 0.3];
        s.lin_vel = [0.5, 0.0, 0.0];
        s.ang_vel = [0.0, 0.0, 0.3];
        assert!((tracking_lin_vel(&s, 0.25) - 1.0).abs() < 1e-12);
        assert!((tracking_ang_vel(&s, 0.25) - 1.0).abs() < 1e-12);
        s.lin_vel = [0.0, 0.0, 0.0];
        // docs/design.md §4: standing still under a 0.5 m/s command still earns exp(-1) = 0.37.
        assert!((tracking_lin_vel(&s, 0.25) - (-1.0f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn regularizers_on_hand_made_states() {
        let mut s = standing();
        s.lin_vel = [0.0, 0.0, 0.5];
        s.ang_vel = [0.3, 0.4, 0.0];
        s.torques[0] = 10.0;
        s.joint_acc[5] = 100.0;
        s.actions = [[1.0; 12], [0.5; 12], [0.5; 12]];
        s.joint_pos[2] = 0.2;
        s.projected_gravity = [0.6, 0.0, -0.8];
        assert!((lin_vel_z(&s) - 0.25).abs() < 1e-12);
        assert!((ang_vel_xy(&s) - 0.25).abs() < 1e-12);
        assert_eq!(torques(&s), 100.0);
        assert_eq!(dof_acc(&s), 10000.0);
        assert!((action_rate(&s) - 12.0 * 0.25).abs() < 1e-12);
        assert!((action_smoothness(&s) - 12.0 * 0.25).abs() < 1e-12);
        assert!((joint_deviation(&s) - 0.04).abs() < 1e-12);
        assert!((orientation(&s) - 0.36).abs() < 1e-12);
    }

    #[test]
    fn gait_terms_punish_loaded_swing_feet_and_moving_stance_feet() {
        let mut s = standing();
        s.desired_contact = [1.0, 0.0, 0.0, 1.0];
        s.foot_force = [100.0, 100.0, 0.0, 100.0];
        s.foot_speed_xy = [0.0, 0.0, 2.0, 1.0];
        // Only FR carries load while the gait wants it up.
        assert!((swing_foot_force(&s) - (1.0 - (-100.0f64).exp())).abs() < 1e-12);
        // Only RR moves while the gait wants it down.
        assert!((stance_foot_velocity(&s) - (1.0 - (-0.5f64).exp())).abs() < 1e-12);
        s.foot_contact = [true, true, false, true];
        assert!((feet_slide(&s) - 1.0).abs() < 1e-12);
        s.command = [0.5, 0.0, 0.0];
        s.air_time_at_touchdown = [0.5, 0.0, 0.0, 0.1];
        assert!((feet_air_time(&s, 0.25) - (0.25 - 0.15)).abs() < 1e-12);
        s.command = [0.05, 0.0, 0.0];
        assert_eq!(feet_air_time(&s, 0.25), 0.0, "no air time is asked of a robot told to stand");
    }

    #[test]
    fn low_swinging_feet_and_feet_against_a_riser_are_penalized() {
        let mut s = standing();
        s.swing_height = 0.1;
        s.foot_contact = [true, false, false, false];
        s.foot_clearance = [0.0, 0.05, 0.2, 0.0];
        s.foot_speed_xy = [1.0, 1.0, 1.0, 0.0];
        // FL stands (not counted), FR swings at half the height, RL above it, RR in the air at rest.
        assert!((feet_clearance(&s) - 0.25 * 2.0f64.tanh()).abs() < 1e-12, "{}", feet_clearance(&s));
        s.swing_height = 0.0;
        assert_eq!(feet_clearance(&s), 0.0);
        s.foot_stumble = [false, true, true, false];
        assert_eq!(stumble(&s), 2.0);
    }

    #[test]
    fn collision_and_fall_are_indicators() {
        let mut s = standing();
        assert_eq!(collision(&s) + fall(&s), 0.0);
        s.collision = true;
        s.fell = true;
        assert_eq!(collision(&s), 1.0);
        assert_eq!(fall(&s), 1.0);
    }

    #[test]
    fn the_trot_clock_alternates_diagonal_pairs() {
        let c = trot_contact(0.25);
        assert!(c[0] > 0.99 && c[3] > 0.99 && c[1] < 0.01 && c[2] < 0.01, "{c:?}");
        let c = trot_contact(0.75);
        assert!(c[0] < 0.01 && c[1] > 0.99, "{c:?}");
        let c = trot_contact(0.0);
        assert!((c[0] - 0.5).abs() < 0.05, "smoothed at the switch: {c:?}");
    }
}
