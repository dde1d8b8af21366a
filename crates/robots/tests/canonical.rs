//! Files that describe the same robot in other conventions read the same: joints turning the
//! other way, bodies rotated so every axis is local z, zero poses that fold the legs, knees
//! bent forward, contacts too stiff for 5 ms steps, and non-quadrupeds carrying keyframes.

use std::path::{Path, PathBuf};

use mujoco_rs::prelude::{MjSpec, SpecElement};
use quadnav_robots::external::load;
use quadnav_robots::{FLAT_GROUND, KneeBend, PoseSource, Robot, RobotSim, stand_test, twin};

fn menagerie(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/menagerie").join(file)
}

fn write_temp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("quadnav-canonical-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// Canonical joint angles and the base's position over 2 s of the nominal PD tracking a
/// trot-like open-loop swing around the default pose, dropped from 2 cm.
fn trajectory(robot: &Robot) -> Vec<[f64; 15]> {
    let model = robot.compile(FLAT_GROUND).unwrap();
    let mut sim = RobotSim::new(robot, &model).unwrap();
    sim.reset_standing([0.0, 0.0], 0.3, 0.02);
    let default = *sim.default_pose();
    (0..400)
        .map(|step| {
            let phase = step as f64 * 0.005 * 2.0 * std::f64::consts::PI * 2.0;
            let targets: [f64; 12] = std::array::from_fn(|i| {
                let leg_phase = if i / 3 == 0 || i / 3 == 3 { 0.0 } else { std::f64::consts::PI };
                default[i] + [0.05, 0.2, 0.3][i % 3] * (phase + leg_phase).sin()
            });
            sim.step(&targets).unwrap();
            let q = sim.joint_pos();
            let p = sim.base_pos();
            std::array::from_fn(|k| if k < 12 { q[k] } else { p[k - 12] })
        })
        .collect()
}

fn assert_reads_the_same(original: &Robot, twin: &Robot, what: &str) {
    for i in 0..12 {
        assert!((original.default_pose[i] - twin.default_pose[i]).abs() < 1e-9, "{what}: default pose {i}");
        for k in 0..2 {
            assert!((original.joint_range[i][k] - twin.joint_range[i][k]).abs() < 1e-9, "{what}: range {i}");
        }
    }
    assert_eq!(original.torque_limit, twin.torque_limit, "{what}");
    assert_eq!(original.file_knees, twin.file_knees, "{what}");
    assert!((original.standing_height - twin.standing_height).abs() < 1e-9, "{what}");
    let (a, b) = (trajectory(original), trajectory(twin));
    let worst = a.iter().zip(&b).flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs())).fold(0.0, f64::max);
    assert!(worst < 1e-6, "{what}: trajectories differ by up to {worst:.2e}");
    // The drop and the swing really moved the robot.
    let moved = a.iter().map(|s| (s[2] - a[0][2]).abs()).fold(0.0, f64::max);
    assert!(moved > 0.05, "{what}: the knee swung only {moved}");
}

#[test]
fn twins_with_negated_axes_read_and_move_the_same() {
    for file in ["unitree_go2.xml", "unitree_a1.xml"] {
        let original = load(&menagerie(file)).unwrap();
        assert_eq!(original.joint_map.sign, [1.0; 12], "{file}: Unitree's files are canonical");
        for (name, roles) in [("hips", &[0][..]), ("thighs", &[1]), ("knees", &[2]), ("all", &[0, 1, 2])] {
            let what = format!("{file}, {name} negated");
            let text = twin::negated(&menagerie(file), roles).unwrap();
            let twin = load(&write_temp(&format!("{name}_{file}"), &text)).unwrap();
            for i in 0..12 {
                let expected = if roles.contains(&(i % 3)) { -1.0 } else { 1.0 };
                assert_eq!(twin.joint_map.sign[i], expected, "{what}: sign of joint {i}");
            }
            assert_reads_the_same(&original, &twin, &what);
        }
    }
}

#[test]
fn a_twin_with_every_axis_along_local_z_reads_and_moves_the_same() {
    for file in ["unitree_go2.xml", "unitree_a1.xml"] {
        let original = load(&menagerie(file)).unwrap();
        let text = twin::axes_along_z(&menagerie(file)).unwrap();
        let path = write_temp(&format!("z_{file}"), &text);
        // Every hinge of the twin is written along local z.
        let spec = MjSpec::from_xml(&path).unwrap();
        for joint in spec.joint_iter().filter(|j| j.type_() == mujoco_rs::prelude::MjtJoint::mjJNT_HINGE) {
            let a = joint.axis();
            assert!(a[0].abs() < 1e-9 && a[1].abs() < 1e-9 && a[2] > 0.999, "{}: {a:?}", joint.name());
        }
        let twin = load(&path).unwrap();
        assert_eq!(twin.joint_map.sign, [1.0; 12], "{file}");
        assert_reads_the_same(&original, &twin, &format!("{file} with axes along z"));
    }
}

/// The Go2 file through `edit` and saved, its keyframes dropped where `keep_keys` is false.
fn edited_go2(name: &str, keep_keys: bool, edit: impl FnOnce(&mut MjSpec)) -> PathBuf {
    // MuJoCo's log hook is installed when the first model is compiled; other tests' threads
    // may be compiling, so this thread compiles one before it touches MuJoCo another way.
    quadnav_physics::Model::from_mjcf("<mujoco/>").unwrap();
    let mut spec = MjSpec::from_xml(menagerie("unitree_go2.xml")).unwrap();
    edit(&mut spec);
    spec.compile().unwrap();
    let mut text = spec.save_xml_string(1 << 22).unwrap();
    if !keep_keys && let (Some(a), Some(b)) = (text.find("<keyframe>"), text.find("</keyframe>")) {
        text.replace_range(a..b + "</keyframe>".len(), "");
        text = text.replace("<size nkey=\"1\"/>", "");
    }
    write_temp(name, &text)
}

#[test]
fn without_a_keyframe_the_stand_search_stands_any_zero_pose() {
    let straight = load(&edited_go2("go2_no_key.xml", false, |_| {})).unwrap();
    assert!(matches!(straight.pose_source, PoseSource::StandSearch { .. }), "{:?}", straight.pose_source);
    assert_eq!(straight.file_knees, None);
    assert!(stand_test(&straight, 3.0).unwrap().stands);
    // Knee bent back, hip at 0.7 of the stretched leg, foot under the thigh joint.
    assert!(straight.default_pose[2] < -0.5 && straight.default_pose[0].abs() < 1e-6, "{:?}", straight.default_pose);

    // At q = 0 the thighs swung back by 1.2 rad and the calves folded up by 2.6 rad under
    // them, the joint ranges shifted to match: the same robot, other angles.
    let folded = load(&edited_go2("go2_folded_zero.xml", false, |spec| {
        for body in spec.world_body_mut().body_iter_mut() {
            for hip in body.body_iter_mut() {
                for thigh in hip.body_iter_mut() {
                    *thigh.quat_mut() = [(0.6f64).cos(), 0.0, (0.6f64).sin(), 0.0];
                    for calf in thigh.body_iter_mut() {
                        *calf.quat_mut() = [(-1.3f64).cos(), 0.0, (-1.3f64).sin(), 0.0];
                    }
                }
            }
        }
        for joint in spec.joint_iter_mut() {
            let shift = if joint.name().ends_with("calf_joint") {
                2.6
            } else if joint.name().ends_with("thigh_joint") {
                -1.2
            } else {
                continue;
            };
            let r = *joint.range();
            *joint.range_mut() = [r[0] + shift, r[1] + shift];
        }
    }))
    .unwrap();
    // To the precision MuJoCo writes the edited quaternions with.
    assert!((folded.standing_height - straight.standing_height).abs() < 1e-5);
    for leg in 0..4 {
        let i = 3 * leg;
        assert!((folded.default_pose[i + 1] - (straight.default_pose[i + 1] - 1.2)).abs() < 1e-5);
        assert!((folded.default_pose[i + 2] - (straight.default_pose[i + 2] + 2.6)).abs() < 1e-5);
    }
    assert!(stand_test(&folded, 3.0).unwrap().stands);
}

/// Hind knees bent forward in the keyframe (thigh −0.9, knee +1.8), an "X" robot.
fn x_go2(name: &str, knee_range: [f64; 2]) -> PathBuf {
    edited_go2(name, true, |spec| {
        for joint in spec.joint_iter_mut() {
            if joint.name().starts_with('R') && joint.name().ends_with("calf_joint") {
                *joint.range_mut() = knee_range;
            }
            if joint.name().starts_with('R') && joint.name().ends_with("thigh_joint") {
                *joint.range_mut() = [-std::f64::consts::FRAC_PI_2, 4.5379];
            }
        }
        for key in spec.key_iter_mut() {
            let mut q = key.qpos().to_vec();
            for leg in 2..4 {
                q[7 + 3 * leg + 1] = -0.9;
                q[7 + 3 * leg + 2] = 1.8;
            }
            key.set_qpos(&q);
        }
    })
}

#[test]
fn forward_knees_are_turned_back_where_their_range_allows_and_refused_where_not() {
    let turned = load(&x_go2("go2_x_turnable.xml", [-2.7227, 2.7227])).unwrap();
    use KneeBend::{Back, Forward};
    assert_eq!(turned.file_knees, Some([Back, Back, Forward, Forward]));
    let PoseSource::StandSearch { why, .. } = &turned.pose_source else { panic!("{:?}", turned.pose_source) };
    assert!(why.contains("bends the RL, RR knees forward"), "{why}");
    assert!(turned.default_pose[8] < -0.5 && turned.default_pose[11] < -0.5, "{:?}", turned.default_pose);
    assert!(stand_test(&turned, 3.0).unwrap().stands);

    let err = load(&x_go2("go2_x.xml", [0.83776, 2.7227])).unwrap_err().to_string();
    assert!(
        err.starts_with("unsupported quadruped: keyframe 'home' bends the RL, RR knees forward (X: front"),
        "{err}"
    );
    assert!(err.contains("the policy walks on knees that point back"), "{err}");
}

#[test]
fn contacts_too_stiff_for_5_ms_get_a_smaller_step_and_stand() {
    let stiff = edited_go2("go2_stiff.xml", true, |spec| {
        for geom in spec.geom_iter_mut() {
            geom.solref_mut()[0] = 0.004;
        }
    });
    let robot = load(&stiff).unwrap();
    assert_eq!(robot.timestep, 0.002);
    let reason = robot.timestep_reason.as_deref().unwrap();
    assert_eq!(reason, "a contact time constant of 0.004 s needs steps of at most 2 ms");
    let model = robot.compile(FLAT_GROUND).unwrap();
    assert_eq!(model.timestep(), 0.002);
    // Still 5 ms per RobotSim step: 3 and 2 physics steps in turn.
    let mut sim = RobotSim::new(&robot, &model).unwrap();
    let pose = *sim.default_pose();
    for n in 1..=4 {
        sim.step(&pose).unwrap();
        assert!((sim.sim().time() - n as f64 * 0.005).abs() < 0.0011, "{}", sim.sim().time());
    }
    assert!((sim.sim().time() - 0.02).abs() < 1e-12);
    assert!(stand_test(&robot, 3.0).unwrap().stands);
    // The shipped file keeps the stack's step.
    let go2 = load(&menagerie("unitree_go2.xml")).unwrap();
    assert_eq!((go2.timestep, go2.timestep_reason), (0.005, None));
}

/// A legged body of `legs` × `per_leg` hinges with a keyframe, optionally without a free joint.
fn legged(legs: usize, per_leg: usize, free: bool) -> String {
    let mut bodies = String::new();
    for l in 0..legs {
        let x = 0.2 - 0.4 * (l / 2) as f64 / ((legs / 2).max(2) - 1) as f64;
        let y = if l % 2 == 0 { 0.1 } else { -0.1 };
        let mut leg = String::new();
        for j in (0..per_leg).rev() {
            let pos = if j == 0 { format!("{x} {y} 0") } else { "0 0 -0.1".to_string() };
            leg = format!(
                "<body name='l{l}_{j}' pos='{pos}'><joint name='l{l}_j{j}' axis='0 1 0'/>\
                 <geom type='capsule' size='0.02' fromto='0 0 0 0 0 -0.1'/>{leg}</body>"
            );
        }
        bodies += &leg;
    }
    let nq = legs * per_leg;
    let joints = vec!["0"; nq].join(" ");
    let (joint, base) = if free { ("<freejoint/>", "0 0 0.4 1 0 0 0 ") } else { ("", "") };
    format!(
        "<mujoco><worldbody><body name='base' pos='0 0 0.4'>{joint}<geom type='box' size='0.25 0.1 0.05'/>{bodies}\
         </body></worldbody><keyframe><key name='home' qpos='{base}{joints}'/></keyframe></mujoco>"
    )
}

#[test]
fn non_quadrupeds_with_keyframes_are_refused_as_such() {
    for (name, legs, per_leg, hinges) in [("eight", 4, 2, 8), ("biped", 2, 3, 6), ("hexapod", 6, 3, 18)] {
        for free in [true, false] {
            let path = write_temp(&format!("{name}_{free}.xml"), &legged(legs, per_leg, free));
            let err = load(&path).unwrap_err().to_string();
            assert_eq!(
                err,
                format!("not a 12-joint quadruped: {hinges} hinge joints; a quadruped has 12, three per leg"),
                "{name}, free joint: {free}"
            );
        }
    }
}

#[test]
fn twins_are_made_only_of_files_that_load_as_quadrupeds() {
    let err = twin::negated(Path::new("/no/such/robot.xml"), &[2]).unwrap_err().to_string();
    assert!(err.starts_with("cannot read /no/such/robot.xml"), "{err}");
    let biped = write_temp("biped_for_twin.xml", &legged(2, 3, true));
    let err = twin::axes_along_z(&biped).unwrap_err().to_string();
    assert!(err.starts_with("not a 12-joint quadruped"), "{err}");
}
