//! Bad input gets a one-line error and exit code 2: no panic, no backtrace.

use std::path::PathBuf;
use std::process::Command;

fn quadnav(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_quadnav")).args(args).env("RUST_BACKTRACE", "1").output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn temp_file(name: &str, text: &str) -> String {
    let dir = std::env::temp_dir().join(format!("quadnav-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path: PathBuf = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

fn assert_one_line_error(args: &[&str], expected: &str) {
    let (code, _, stderr) = quadnav(args);
    assert_eq!(code, 2, "{args:?}: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(stderr.contains(expected), "{args:?}: expected '{expected}' in {stderr}");
    assert!(!stderr.contains("panicked") && !stderr.contains("backtrace"), "{stderr}");
}

#[test]
fn a_missing_file() {
    assert_one_line_error(&["robot", "info", "/no/such/robot.xml"], "cannot read /no/such/robot.xml");
}

#[test]
fn malformed_xml() {
    let path = temp_file("broken.xml", "<mujoco><worldbody><body name='a'>");
    assert_one_line_error(&["robot", "info", &path], "XML");
}

#[test]
fn a_robot_with_eight_joints() {
    let mut legs = String::new();
    for (leg, x, y) in [("FL", 0.2, 0.1), ("FR", 0.2, -0.1), ("RL", -0.2, 0.1), ("RR", -0.2, -0.1)] {
        legs += &format!(
            "<body name='{leg}_thigh' pos='{x} {y} 0'><joint name='{leg}_thigh_joint' axis='0 1 0'/>\
             <geom type='capsule' fromto='0 0 0 0 0 -0.2' size='0.02'/>\
             <body name='{leg}_calf' pos='0 0 -0.2'><joint name='{leg}_calf_joint' axis='0 1 0'/>\
             <geom type='sphere' pos='0 0 -0.2' size='0.02'/></body></body>"
        );
    }
    let xml = format!(
        "<mujoco><worldbody><body name='base' pos='0 0 0.4'><freejoint/><geom type='box' size='0.25 0.1 0.05'/>{legs}</body></worldbody></mujoco>"
    );
    let path = temp_file("eight.xml", &xml);
    assert_one_line_error(&["robot", "info", &path], "8 hinge joints; a quadruped has 12, three per leg");
}

#[test]
fn a_negative_mass() {
    let morphology = r#"{"base_length": 0.4, "base_width": 0.28, "base_height": 0.11, "base_mass": -3.0,
        "thigh_radius": 0.02, "thigh_length": 0.21, "thigh_mass": 1.1, "calf_radius": 0.022, "calf_length": 0.21,
        "calf_mass": 0.24, "motor_p_gain": 1.0, "motor_d_gain": 1.0}"#;
    let path = temp_file("negative.json", morphology);
    assert_one_line_error(&["robot", "info", &path], "base_mass = -3 is not a finite positive number");
    let path = temp_file("huge.json", &morphology.replace("-3.0", "40.0"));
    assert_one_line_error(&["robot", "info", &path], "base_mass = 40 kg is outside the training range [4.8, 19.5] kg");
}

#[test]
fn an_unknown_preset() {
    assert_one_line_error(&["robot", "info", "spot"], "unknown robot 'spot'");
    let (code, _, _) = quadnav(&["robot", "info"]);
    assert_eq!(code, 2);
}

#[test]
fn a_sampled_robot_round_trips_through_its_mjcf_file() {
    let dir = std::env::temp_dir().join(format!("quadnav-cli-sample-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("robot.xml").display().to_string();
    let (code, _, stderr) = quadnav(&["robot", "sample", "--seed", "11", "--out", &out]);
    assert_eq!(code, 0, "{stderr}");
    let (code, from_file, _) = quadnav(&["robot", "info", &out, "--json"]);
    assert_eq!(code, 0);
    let (_, from_seed, _) = quadnav(&["robot", "info", "--seed", "11", "--json"]);
    let a: serde_json::Value = serde_json::from_str(&from_file).unwrap();
    let b: serde_json::Value = serde_json::from_str(&from_seed).unwrap();
    assert_eq!(a["joints"], b["joints"]);
    // MuJoCo writes the file back with six significant digits.
    for key in ["total_mass_kg", "thigh_length_m", "calf_length_m", "standing_height_m"] {
        let (x, y) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
        assert!((x - y).abs() < 1e-4 * y, "{key}: {x} vs {y}");
    }
}

#[test]
fn planner_weights_that_are_missing_or_not_weights() {
    let reference = concat!(env!("CARGO_MANIFEST_DIR"), "/../planner/tests/fixtures/nomad_io.safetensors");
    assert_one_line_error(
        &["planner", "verify", "--weights", "/no/such.pth", "--reference", reference],
        "no such file",
    );
    let junk = temp_file("junk.safetensors", "not a weight file");
    assert_one_line_error(&["planner", "verify", "--weights", &junk, "--reference", reference], "junk.safetensors");
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/../planner/tests/fixtures/nomad_weights_f16.safetensors");
    let image = temp_file("not_an_image.png", "text");
    assert_one_line_error(&["planner", "run", "--weights", weights, "--context", &image], "not_an_image.png");
    assert_one_line_error(
        &["planner", "eval", "--weights", weights, "--sample-choice", "best"],
        "unknown sample choice",
    );
    assert_one_line_error(&["planner", "eval", "--weights", weights, "--samples", "0"], "at least one sample");
    assert_one_line_error(&["planner", "eval", "--weights", weights, "--frames-per-plan", "0"], "one frame per plan");
}

#[test]
fn a_navigation_evaluation_with_an_unknown_stuck_test_or_a_negative_clearance() {
    assert_one_line_error(&["nav", "eval", "--stuck", "sometimes", "--episodes", "1"], "unknown stuck test");
    assert_one_line_error(&["nav", "eval", "--clear-margin=-0.1", "--episodes", "1"], "--clear-margin");
    assert_one_line_error(&["nav", "eval", "--stop-within=0", "--episodes", "1"], "--stop-within");
}

#[test]
fn a_world_for_an_unknown_robot_and_a_command_of_two_numbers() {
    assert_one_line_error(
        &["world", "render", "--robot", "/no/such/robot.urdf", "--out", "/tmp/x"],
        "/no/such/robot.urdf",
    );
    let policy = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/policies/loco.safetensors");
    assert_one_line_error(&["loco", "play", "--policy", policy, "--command", "0.5,0"], "three numbers");
}
