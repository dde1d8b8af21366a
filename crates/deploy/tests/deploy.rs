//! The export against the code it came from: ONNX actions against the policy's own forward pass, the robot-side
//! observation against the environment's, sim-to-sim walking against `loco play`.

use std::path::{Path, PathBuf};

use quadnav_deploy::{Controller, DeployDescription, Imu, OnnxPolicy, export};
use quadnav_env::VecEnv;
use quadnav_loco::eval::{eval_config, policy_env_config};
use quadnav_loco::play::{DEFAULT_VIDEO, PlaySetup};
use quadnav_rl::Policy;

const POLICY: &str = "../../assets/policies/loco.safetensors";

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("quadnav-deploy-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// One Go2 on flat ground as `loco play` sets it up (no noise), driven by the policy's own forward pass.
fn play_env(observation_noise: f64) -> (VecEnv, Policy) {
    let mut config = eval_config(&policy_env_config(Path::new(POLICY)).unwrap(), "go2", "flat", 7, 1);
    config.observation.level = observation_noise;
    config.domain.action_noise = 0.0;
    config.commands.resample_seconds = 1e9;
    let env = VecEnv::new(config).unwrap();
    let policy = Policy::load(Path::new(POLICY), None).unwrap();
    (env, policy)
}

fn max_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn the_onnx_export_acts_as_the_policy_does_on_recorded_observations() {
    let policy = Policy::load(Path::new(POLICY), None).unwrap();
    let onnx = OnnxPolicy::from_bytes(&quadnav_deploy::onnx::export(&policy).unwrap()).unwrap();
    assert_eq!((onnx.input_size(), onnx.output_size()), (300, 12));
    // Observations with training's noise, from a walk: every field away from its mean.
    let (mut env, _) = play_env(1.0);
    env.envs_mut()[0].set_command([0.5, 0.0, 0.3]);
    let mut worst = 0.0f32;
    for _ in 0..40 {
        let native = policy.act(&env.actor_obs);
        let tract = onnx.run(&env.actor_obs).unwrap();
        worst = worst.max(max_difference(&native, &tract));
        env.step(&native).unwrap();
    }
    println!("ONNX against the policy: largest difference {worst:e}");
    assert!(worst < 1e-5, "ONNX and native actions differ by {worst}");
    // Far outside the normalizer's range: both clip.
    let extreme = vec![1e4f32; 300];
    assert!(max_difference(&policy.act(&extreme), &onnx.run(&extreme).unwrap()) < 1e-5);
}

#[test]
fn the_robot_side_observation_is_the_environments() {
    let dir = temp_dir("observation");
    let description = export::write(Path::new(POLICY), "go2", &dir).unwrap();
    assert_eq!(description.joints[0].policy_name, "FL_hip");
    assert_eq!(description.observation.size, 300);
    let mut controller = Controller::load(&dir.join(export::ONNX), &dir.join(export::DEPLOY)).unwrap();
    let (mut env, policy) = play_env(0.0);
    let command = [0.6, 0.1, -0.2];
    // The first observation holds the command the environment drew; every later one this.
    let mut current = env.envs()[0].command();
    controller.set_phase(env.envs()[0].phase());
    let mut worst = 0.0f32;
    for _ in 0..60 {
        let e = &env.envs()[0];
        let sim = e.robot_sim();
        let map = sim.joint_map();
        let imu = Imu {
            orientation: sim.base_quat(),
            angular_velocity: sim.base_ang_vel(),
            linear_velocity: sim.base_lin_vel(),
        };
        let targets =
            controller.step(&imu, &map.to_file(sim.joint_pos()), &map.to_file(sim.joint_vel()), current).unwrap();
        worst = worst.max(max_difference(controller.observation(), &env.actor_obs));
        let actions = policy.act(&env.actor_obs);
        // The targets are the environment's: default + scale × action, in the file's directions.
        let expected: [f64; 12] =
            std::array::from_fn(|i| e.robot().default_pose[i] + 0.25 * f64::from(actions[i].clamp(-10.0, 10.0)));
        let mapped = map.to_file(expected);
        assert!(targets.iter().zip(&mapped).all(|(t, m)| (t - m).abs() < 1e-5), "{targets:?} vs {mapped:?}");
        env.envs_mut()[0].set_command(command);
        current = command;
        env.step(&actions).unwrap();
        assert!(env.finished.is_empty(), "the robot fell");
    }
    println!("robot side against the environment: largest observation difference {worst:e}");
    assert!(worst < 1e-5, "the observations differ by {worst}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn sim_to_sim_walks_as_play_does() {
    let dir = temp_dir("sim2sim");
    // A robot file: the Go2 preset's MJCF, as a user would hand it over.
    let file = dir.join("go2.xml");
    std::fs::write(&file, quadnav_robots::external::resolve("go2").unwrap().mjcf).unwrap();
    let file = file.display().to_string();
    export::write(Path::new(POLICY), &file, &dir).unwrap();
    let mut controller = Controller::load(&dir.join(export::ONNX), &dir.join(export::DEPLOY)).unwrap();
    let robot = quadnav_robots::external::resolve(&file).unwrap();
    let (command, seconds) = ([0.5, 0.0, 0.0], 4.0);
    let deployed = quadnav_deploy::sim2sim::run(&mut controller, &robot, command, seconds, None).unwrap();
    let setup = PlaySetup { policy: Path::new(POLICY), robot: &file, terrain: "flat", command, seconds, seed: 1 };
    let played = quadnav_loco::play::play(&setup, &DEFAULT_VIDEO, &dir.join("walk.gif")).unwrap();
    assert!(!deployed.fell && !played.fell);
    println!("VTE vx: deployed {:.3}, played {:.3}", deployed.vte.vx, played.tracking_error[0]);
    assert!(deployed.vte.vx < 0.25, "the deployed policy does not walk: VTE vx {}", deployed.vte.vx);
    assert!(
        (deployed.vte.vx - played.tracking_error[0]).abs() < 0.05,
        "VTE vx: deployed {}, played {}",
        deployed.vte.vx,
        played.tracking_error[0]
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn descriptions_that_do_not_fit_are_refused_with_the_reason() {
    let dir = temp_dir("mismatch");
    let description = export::write(Path::new(POLICY), "go2", &dir).unwrap();
    let onnx = || OnnxPolicy::load(&dir.join(export::ONNX)).unwrap();
    let refused = |d: DeployDescription| Controller::new(onnx(), d).err().expect("refused").to_string();

    let mut longer = description.clone();
    longer.observation.history = 7;
    longer.observation.size = 50 * 8;
    assert!(refused(longer).contains("different exports"));

    let mut eleven = description.clone();
    eleven.joints.pop();
    assert!(refused(eleven).contains("11 joints"));

    let mut renamed = description.clone();
    renamed.joints[4].file_name = "FR_knee".into();
    let mut controller = Controller::new(onnx(), renamed).unwrap();
    let robot = quadnav_robots::external::resolve("go2").unwrap();
    let err = quadnav_deploy::sim2sim::run(&mut controller, &robot, [0.5, 0.0, 0.0], 0.1, None).unwrap_err();
    assert!(err.to_string().contains("'FR_knee'"), "{err}");

    let garbage = dir.join("garbage.onnx");
    std::fs::write(&garbage, b"not a model").unwrap();
    assert!(OnnxPolicy::load(&garbage).err().expect("refused").to_string().contains("garbage.onnx"));
    std::fs::remove_dir_all(&dir).ok();
}
