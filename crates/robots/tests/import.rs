//! Robots from files: Menagerie's Go2 and A1 (whose files list the legs in different orders), a
//! URDF quadruped, and files that are not quadrupeds.

use std::path::PathBuf;

use quadnav_robots::external::load;
use quadnav_robots::{RobotError, canonical_joint, stand_test};

fn menagerie(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/menagerie").join(file)
}

fn write_temp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("quadnav-import-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn menagerie_joints_map_to_the_canonical_order_by_name() {
    for file in ["unitree_go2.xml", "unitree_a1.xml"] {
        let robot = load(&menagerie(file)).unwrap();
        for (i, joint) in robot.joints.iter().enumerate() {
            assert_eq!(*joint, format!("{}_joint", canonical_joint(i)), "{file}");
        }
        // The `home` keyframe: thigh 0.9, knee -1.8 on every leg.
        for leg in 0..4 {
            assert_eq!(robot.default_pose[3 * leg..3 * leg + 3], [0.0, 0.9, -1.8], "{file}");
        }
        assert_eq!(
            robot.feet.iter().map(|f| f.body.as_str()).collect::<Vec<_>>(),
            ["FL_calf", "FR_calf", "RL_calf", "RR_calf"]
        );
    }
}

#[test]
fn menagerie_sizes_limits_and_masses_are_read_from_the_files() {
    let go2 = load(&menagerie("unitree_go2.xml")).unwrap();
    assert!((go2.total_mass - 15.206).abs() < 0.01, "{}", go2.total_mass);
    assert!((go2.thigh_length - 0.213).abs() < 1e-6 && (go2.calf_length - 0.213).abs() < 0.003);
    assert_eq!(go2.torque_limit[..3], [23.7, 23.7, 45.43]);
    // home keyframe: base at 0.27 m with the feet slightly in the ground, so about 0.28 m.
    assert!((go2.standing_height - 0.285).abs() < 0.01, "{}", go2.standing_height);
    assert_eq!(go2.base_body, "base");

    let a1 = load(&menagerie("unitree_a1.xml")).unwrap();
    assert_eq!(a1.base_body, "trunk");
    assert_eq!(a1.torque_limit, [33.5; 12]);
    assert!((a1.total_mass - 12.45).abs() < 0.05, "{}", a1.total_mass);
}

/// The Menagerie files name no timestep (MuJoCo's default is 2 ms) and ask for elliptic cones
/// with impratio 100; the robot is simulated at the stack's options, its joints' own damping and
/// friction loss kept, and domain randomization adds to those (× Kd and × the torque limit).
#[test]
fn files_are_simulated_at_the_stacks_options_with_their_own_joint_losses() {
    let go2 = load(&menagerie("unitree_go2.xml")).unwrap();
    let model = go2.compile(quadnav_robots::FLAT_GROUND).unwrap();
    let opt = model.raw().opt();
    assert_eq!(opt.timestep, quadnav_physics::TIMESTEP);
    assert_eq!(opt.integrator, mujoco_rs::prelude::MjtIntegrator::mjINT_IMPLICITFAST as i32);
    assert_eq!(opt.cone, mujoco_rs::prelude::MjtCone::mjCONE_PYRAMIDAL as i32);
    assert_eq!(opt.impratio, 1.0);
    // The same options as a generated body's (builder.rs writes them into its document).
    let origin = quadnav_robots::Origin::Preset("go2".into());
    let preset = quadnav_robots::external::generated("go2", origin, quadnav_robots::presets::go2()).unwrap();
    let preset = preset.compile(quadnav_robots::FLAT_GROUND).unwrap();
    let generated = preset.raw().opt();
    assert_eq!(
        (generated.timestep, generated.integrator, generated.cone, generated.impratio),
        (opt.timestep, opt.integrator, opt.cone, opt.impratio)
    );
    let knee =
        model.raw().jnt_dofadr()[model.id(quadnav_physics::MjtObjBase::mjOBJ_JOINT, "FL_calf_joint").unwrap()] as usize;
    assert_eq!(model.raw().dof_damping()[knee], 2.0);
    assert_eq!(model.raw().dof_frictionloss()[knee], 0.2);

    let mut sim = quadnav_robots::RobotSim::new(&go2, &model).unwrap();
    sim.set_joint_losses(&go2, 0.5, 0.01);
    let raw = sim.sim().model();
    assert!((raw.dof_damping()[knee] - (2.0 + 0.5 * go2.kd[2])).abs() < 1e-12);
    assert!((raw.dof_frictionloss()[knee] - (0.2 + 0.01 * go2.torque_limit[2])).abs() < 1e-12);
}

/// A hand-written URDF quadruped: the legs listed RR first, joint names in ANYmal's style.
fn urdf_quadruped(legs: &[(&str, f64, f64)]) -> String {
    let mut s = String::from(
        "<robot name=\"urdf_dog\">\n<link name=\"trunk\"><inertial><mass value=\"8\"/>\
        <inertia ixx=\"0.05\" iyy=\"0.2\" izz=\"0.2\" ixy=\"0\" ixz=\"0\" iyz=\"0\"/></inertial>\
        <collision><geometry><box size=\"0.5 0.2 0.12\"/></geometry></collision></link>\n",
    );
    let link = |name: &str, mass: f64, collision: &str| {
        format!(
            "<link name=\"{name}\"><inertial><mass value=\"{mass}\"/><inertia ixx=\"0.002\" iyy=\"0.002\" izz=\"0.001\" \
             ixy=\"0\" ixz=\"0\" iyz=\"0\"/></inertial>{collision}</link>\n"
        )
    };
    for (leg, x, y) in legs {
        let joint = |name: &str, parent: &str, child: &str, xyz: String, axis: &str| {
            format!(
                "<joint name=\"{leg}_{name}\" type=\"revolute\"><parent link=\"{parent}\"/><child link=\"{child}\"/>\
                 <origin xyz=\"{xyz}\"/><axis xyz=\"{axis}\"/><limit lower=\"-3\" upper=\"3\" effort=\"30\" velocity=\"20\"/></joint>\n"
            )
        };
        s += &link(&format!("{leg}_hip"), 0.6, "");
        s += &link(
            &format!("{leg}_upper"),
            1.0,
            "<collision><origin xyz=\"0 0 -0.1\"/><geometry><cylinder radius=\"0.02\" length=\"0.2\"/></geometry></collision>",
        );
        s += &link(
            &format!("{leg}_lower"),
            0.25,
            "<collision><origin xyz=\"0 0 -0.2\"/><geometry><sphere radius=\"0.02\"/></geometry></collision>",
        );
        s += &joint("HAA", "trunk", &format!("{leg}_hip"), format!("{x} {y} 0"), "1 0 0");
        s += &joint(
            "HFE",
            &format!("{leg}_hip"),
            &format!("{leg}_upper"),
            format!("0 {} 0", y.signum() * 0.08),
            "0 1 0",
        );
        s += &joint("KFE", &format!("{leg}_upper"), &format!("{leg}_lower"), "0 0 -0.2".into(), "0 1 0");
    }
    s + "</robot>\n"
}

const LEGS: [(&str, f64, f64); 4] = [("RH", -0.22, -0.1), ("LF", 0.22, 0.1), ("RF", 0.22, -0.1), ("LH", -0.22, 0.1)];

#[test]
fn a_urdf_quadruped_gets_a_floating_base_canonical_joints_and_stands() {
    let path = write_temp("dog.urdf", &urdf_quadruped(&LEGS));
    let robot = load(&path).unwrap();
    assert_eq!(robot.joints[0], "LF_HAA");
    assert_eq!(robot.joints[3], "RF_HAA");
    assert_eq!(robot.joints[8], "LH_KFE");
    assert_eq!(robot.joints[11], "RH_KFE");
    assert_eq!(robot.torque_limit, [30.0; 12], "URDF effort limits become actuator force limits");
    let report = stand_test(&robot, 3.0).unwrap();
    assert!(report.stands, "{report:?}");
}

#[test]
fn files_that_are_not_quadrupeds_are_refused_with_what_is_missing() {
    let three_legs = write_temp("tripod.urdf", &urdf_quadruped(&LEGS[..3]));
    let err = load(&three_legs).unwrap_err().to_string();
    assert_eq!(err, "not a 12-joint quadruped: 9 hinge joints; a quadruped has 12, three per leg");

    let swapped = [LEGS[0], ("LF", -0.22, 0.1), LEGS[2], ("LH", 0.22, 0.1)];
    let err = load(&write_temp("mislabeled.urdf", &urdf_quadruped(&swapped))).unwrap_err().to_string();
    assert!(err.contains("named for the FL leg but its hip sits where the RL leg should be"), "{err}");

    let malformed = write_temp("broken.xml", "<mujoco><worldbody><body>");
    let err = load(&malformed).unwrap_err();
    assert!(matches!(err, RobotError::Physics(_)), "{err}");
    assert!(!err.to_string().contains('\n'));

    let missing = load(&PathBuf::from("/no/such/robot.xml")).unwrap_err().to_string();
    assert!(missing.starts_with("cannot read /no/such/robot.xml"), "{missing}");

    let negative_mass = write_temp(
        "negative.xml",
        "<mujoco><worldbody><body><freejoint/><geom size='0.1' mass='-1'/></body></worldbody></mujoco>",
    );
    assert!(load(&negative_mass).unwrap_err().to_string().contains("negative"));
}
