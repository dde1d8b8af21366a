//! The Unitree Go2 and A1 as morphologies, for robots the policy never trains on.
//!
//! Numbers come from Unitree's published robot descriptions as packaged in MuJoCo Menagerie
//! (`unitree_go2/go2.xml`, `unitree_a1/a1.xml`, BSD-3-Clause), read with the conventions of
//! [`Morphology`]: hip-to-hip length, leg-plane to leg-plane width, link masses from the
//! inertials. Two overrides where primitive shapes can't match:
//! - the hip links: ours weigh [`HIP_MASS_FRACTION`] of the thigh, Unitree's more; the
//!   difference goes to the base mass so that the total mass matches (Go2 15.2 kg, A1 12.5 kg);
//! - the A1's thigh capsules (0.015 m) are thinner than the paper's range allows; we use 0.02.
//!
//! Both lie inside paper Table 1a's ranges, so they are bodies the sampler could draw but, with
//! probability zero, never does.

use crate::Morphology;
use crate::morphology::HIP_MASS_FRACTION;

pub const NAMES: [&str; 2] = ["go2", "a1"];

/// Unitree Go2: hips at (±0.1934, ±0.0465) m, thigh plane 0.0955 m further out, trunk box
/// 0.376 × 0.094 × 0.114 m, trunk 6.921 kg, hip links 0.678 kg, thighs 1.152 kg and
/// 0.213 m, calves 0.241 kg and 0.213 m to a 0.022 m foot.
pub fn go2() -> Morphology {
    let (hip, thigh) = (0.678, 1.152);
    Morphology {
        base_length: 2.0 * 0.1934,
        base_width: 2.0 * (0.0465 + 0.0955),
        base_height: 0.114,
        base_mass: 6.921 + 4.0 * (hip - HIP_MASS_FRACTION * thigh),
        thigh_radius: 0.02,
        thigh_length: 0.213,
        thigh_mass: thigh,
        calf_radius: 0.022,
        calf_length: 0.213,
        calf_mass: 0.241,
        motor_p_gain: 1.0,
        motor_d_gain: 1.0,
    }
}

/// Unitree A1: hips at (±0.183, ±0.047) m, thigh plane 0.08505 m further out, trunk box
/// 0.25 × 0.08 × 0.114 m, trunk 4.713 kg, hip links 0.696 kg, thighs 1.013 kg and 0.2 m,
/// calves 0.226 kg and 0.2 m to a 0.02 m foot.
pub fn a1() -> Morphology {
    let (hip, thigh) = (0.696, 1.013);
    Morphology {
        base_length: 2.0 * 0.183,
        base_width: 2.0 * (0.047 + 0.08505),
        base_height: 0.114,
        base_mass: 4.713 + 4.0 * (hip - HIP_MASS_FRACTION * thigh),
        thigh_radius: 0.02,
        thigh_length: 0.2,
        thigh_mass: thigh,
        calf_radius: 0.02,
        calf_length: 0.2,
        calf_mass: 0.226,
        motor_p_gain: 1.0,
        motor_d_gain: 1.0,
    }
}

pub fn by_name(name: &str) -> Option<Morphology> {
    match name {
        "go2" => Some(go2()),
        "a1" => Some(a1()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_lie_in_the_training_ranges_and_weigh_what_the_robots_weigh() {
        go2().validate().unwrap();
        a1().validate().unwrap();
        assert!((go2().total_mass() - 15.2).abs() < 0.1, "{}", go2().total_mass());
        assert!((a1().total_mass() - 12.45).abs() < 0.1, "{}", a1().total_mass());
    }
}
