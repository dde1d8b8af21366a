//! Every robot quadnav can build or load must stand: dropped in its default pose with the
//! nominal PD holding the default targets, it stays up on flat ground for 3 s.

use std::path::PathBuf;

use quadnav_physics::math::tilt;
use quadnav_robots::external::{load, resolve, sampled};
use quadnav_robots::{FLAT_GROUND, Robot, RobotSim};

fn menagerie(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/menagerie").join(file)
}

/// Drops the robot from 2 cm and returns the worst height ratio and tilt (degrees) seen after
/// the first 0.5 s, or a reason it failed.
fn stand(robot: &Robot) -> Result<(f64, f64), String> {
    let model = robot.compile(FLAT_GROUND).map_err(|e| e.to_string())?;
    let mut sim = RobotSim::new(robot, &model).map_err(|e| e.to_string())?;
    sim.reset_standing([0.0, 0.0], 0.3, 0.02);
    let targets = *sim.default_pose();
    let (mut worst_ratio, mut worst_tilt) = (1.0f64, 0.0f64);
    for step in 0..600 {
        sim.step(&targets).map_err(|e| e.to_string())?;
        let tilt_deg = tilt(sim.base_quat()).to_degrees();
        worst_tilt = worst_tilt.max(tilt_deg);
        if step >= 100 {
            let ratio = sim.base_pos()[2] / robot.standing_height;
            if (ratio - 1.0).abs() > (worst_ratio - 1.0).abs() {
                worst_ratio = ratio;
            }
        }
    }
    Ok((worst_ratio, worst_tilt))
}

fn assert_stands(robot: &Robot) {
    let (ratio, tilt_deg) = stand(robot).unwrap_or_else(|e| panic!("{}: {e}", robot.name));
    assert!(
        (ratio - 1.0).abs() < 0.15 && tilt_deg < 10.0,
        "{} fell: height ratio {ratio:.3}, tilt {tilt_deg:.1}°",
        robot.name
    );
}

#[test]
fn go2_and_a1_presets_stand() {
    for name in ["go2", "a1"] {
        assert_stands(&resolve(name).unwrap());
    }
}

#[test]
fn menagerie_go2_and_a1_stand() {
    for file in ["unitree_go2.xml", "unitree_a1.xml"] {
        assert_stands(&load(&menagerie(file)).unwrap());
    }
}

#[test]
fn a_hundred_sampled_morphologies_stand() {
    let mut failures = Vec::new();
    for seed in 0..100 {
        let robot = sampled(seed).unwrap();
        match stand(&robot) {
            Ok((ratio, tilt_deg)) if (ratio - 1.0).abs() < 0.15 && tilt_deg < 10.0 => {}
            outcome => failures.push(format!("seed {seed}: {outcome:?}")),
        }
    }
    assert!(failures.is_empty(), "{} of 100 fell:\n{}", failures.len(), failures.join("\n"));
}
