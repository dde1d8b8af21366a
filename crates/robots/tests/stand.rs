//! Every robot quadnav can build or load must stand: dropped in its default pose with the
//! nominal PD holding the default targets, it stays up on flat ground for 3 s (base height
//! within 15 % of nominal, tilt under 10°).

use std::path::PathBuf;

use quadnav_robots::external::{load, resolve, sampled};
use quadnav_robots::{Robot, stand_test};

fn menagerie(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/menagerie").join(file)
}

fn assert_stands(robot: &Robot) {
    let report = stand_test(robot, 3.0).unwrap_or_else(|e| panic!("{}: {e}", robot.name));
    assert!(report.stands, "{} fell: {report:?}", robot.name);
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
    let failures: Vec<String> = (0..100)
        .filter_map(|seed| {
            let report = stand_test(&sampled(seed).unwrap(), 3.0).unwrap();
            (!report.stands).then(|| format!("seed {seed}: {report:?}"))
        })
        .collect();
    assert!(failures.is_empty(), "{} of 100 fell:\n{}", failures.len(), failures.join("\n"));
}
