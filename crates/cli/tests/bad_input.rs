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
    assert_one_line_error(&["planner", "eval", "--weights", weights, "--samples", "0"], "--samples");
    assert_one_line_error(&["planner", "eval", "--weights", weights, "--frames-per-plan", "0"], "--frames-per-plan");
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

/// A folder of this test's own, empty.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("quadnav-cli-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A file of the repository, as an absolute path.
fn repo(relative: &str) -> String {
    format!("{}/../../{relative}", env!("CARGO_MANIFEST_DIR"))
}

const POLICY: &str = "assets/policies/loco.safetensors";
const NOMAD_WEIGHTS: &str = "crates/planner/tests/fixtures/nomad_weights_f16.safetensors";
const NOMAD_REFERENCE: &str = "crates/planner/tests/fixtures/nomad_io.safetensors";

/// One bad input: the command line, what its message must say, and the paths it must not
/// leave behind (relative ones in the case's own working folder).
struct Case {
    args: Vec<String>,
    expected: String,
    outputs: Vec<PathBuf>,
}

fn case(args: &[&str], expected: &str) -> Case {
    Case { args: args.iter().map(|a| a.to_string()).collect(), expected: expected.into(), outputs: Vec::new() }
}

impl Case {
    fn leaving_no(mut self, path: impl AsRef<std::path::Path>) -> Self {
        self.outputs.push(path.as_ref().to_path_buf());
        self
    }
}

/// Runs every case, each in an empty working folder of its own that must stay empty (outputs
/// named by relative paths and MuJoCo's log file included), and reports every case that did not
/// end in exit code 2 with one `error: ` line naming what was wrong, no panic and none of its
/// outputs made. Four cases run at a time: most are little more than a process start.
fn check_cases(name: &str, cases: &[Case]) {
    let root = scratch(&format!("{name}-work"));
    let failures: Vec<String> = std::thread::scope(|scope| {
        let chunks: Vec<_> = cases.chunks(cases.len().div_ceil(4).max(1)).enumerate().collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|(chunk, cases)| {
                let root = &root;
                scope.spawn(move || {
                    let mut failures = Vec::new();
                    for (i, c) in cases.iter().enumerate() {
                        let cwd = root.join(format!("{chunk}-{i}"));
                        std::fs::create_dir_all(&cwd).unwrap();
                        let (code, stderr) = run_with_deadline(&c.args, &cwd);
                        let mut wrong = Vec::new();
                        if code != Some(2) {
                            wrong.push(format!("exit {code:?}"));
                        }
                        if stderr.trim_end().lines().count() != 1 || !stderr.starts_with("error: ") {
                            wrong.push("not one `error: ` line".into());
                        }
                        if !stderr.contains(&c.expected) {
                            wrong.push(format!("no '{}' in the message", c.expected));
                        }
                        if stderr.contains("panicked") || stderr.contains("backtrace") {
                            wrong.push("a panic".into());
                        }
                        for path in &c.outputs {
                            let path = cwd.join(path);
                            if path.exists() {
                                wrong.push(format!("left {}", path.display()));
                            }
                        }
                        let left: Vec<String> = std::fs::read_dir(&cwd)
                            .unwrap()
                            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                            .collect();
                        if !left.is_empty() {
                            wrong.push(format!("left {left:?} in the working folder"));
                        }
                        if !wrong.is_empty() {
                            failures.push(format!("{:?}: {}\n    stderr: {stderr}", c.args, wrong.join(", ")));
                        }
                    }
                    failures
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    assert!(failures.is_empty(), "{} of {} cases failed:\n{}", failures.len(), cases.len(), failures.join("\n"));
    std::fs::remove_dir_all(&root).ok();
}

/// Every bad input is refused at once; one that runs this long was taken as good input.
const CASE_DEADLINE: std::time::Duration = std::time::Duration::from_secs(60);

/// Runs the binary in `cwd` and returns its exit code (none if it ran past [`CASE_DEADLINE`]
/// and was killed) and standard error.
fn run_with_deadline(args: &[String], cwd: &std::path::Path) -> (Option<i32>, String) {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_quadnav"))
        .args(args)
        .current_dir(cwd)
        .env("RUST_BACKTRACE", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut pipe = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        pipe.read_to_string(&mut text).ok();
        text
    });
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if started.elapsed() > CASE_DEADLINE {
            child.kill().ok();
            child.wait().ok();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    let stderr = reader.join().unwrap();
    (
        status.and_then(|s| s.code()),
        if status.is_some() { stderr } else { format!("still running after {CASE_DEADLINE:?}: {stderr}") },
    )
}

/// A copy of a safetensors file with the first value of `tensor` replaced by `new(old)` (float16
/// tensors take only NaN).
fn with_first_value(src: &str, dst: &std::path::Path, tensor: &str, new: impl Fn(f64) -> f64) -> String {
    let mut bytes = std::fs::read(src).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let at = 8 + n + header[tensor]["data_offsets"][0].as_u64().unwrap() as usize;
    let encoded = match header[tensor]["dtype"].as_str().unwrap() {
        "F64" => new(f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap())).to_le_bytes().to_vec(),
        "F32" => (new(f32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as f64) as f32).to_le_bytes().to_vec(),
        "F16" => {
            assert!(new(0.0).is_nan(), "float16 values other than NaN are not written here");
            0x7e00u16.to_le_bytes().to_vec()
        }
        other => panic!("{other}"),
    };
    bytes[at..at + encoded.len()].copy_from_slice(&encoded);
    std::fs::write(dst, bytes).unwrap();
    dst.display().to_string()
}

/// `planner verify` passes the reference it was built for and fails, naming the output, where
/// one number is far off or NaN.
#[test]
fn planner_verify_fails_above_its_tolerance_and_on_nan() {
    let dir = scratch("verify");
    let (weights, reference) = (repo(NOMAD_WEIGHTS), repo(NOMAD_REFERENCE));
    let (code, stdout, stderr) = quadnav(&["planner", "verify", "--weights", &weights, "--reference", &reference]);
    assert_eq!(code, 0, "{stderr}");
    let result: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(result["max_rel_error"].as_f64().unwrap() < 1e-4, "{result}");

    let off = with_first_value(&reference, &dir.join("off.safetensors"), "distance", |d| 1.5 * d);
    let nan = with_first_value(&reference, &dir.join("nan.safetensors"), "actions", |_| f64::NAN);
    let verify = |reference: &str, expected: &str| {
        case(&["planner", "verify", "--weights", &weights, "--reference", reference, "--json", "verify.json"], expected)
            .leaving_no("verify.json")
    };
    check_cases(
        "verify",
        &[
            verify(&off, "distance: relative error"),
            verify(&nan, "actions: ours or the reference holds a non-finite value"),
            case(
                &["planner", "verify", "--weights", &weights, "--reference", &reference, "--tolerance", "nan"],
                "--tolerance",
            ),
        ],
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Counts, durations and commands outside their bounds are refused before any work, by flag.
#[test]
fn numbers_out_of_bounds_are_refused_naming_the_flag() {
    let dir = scratch("bounds");
    let (policy, weights) = (repo(POLICY), repo(NOMAD_WEIGHTS));
    let image = dir.join("frame.png");
    image::RgbImage::from_pixel(96, 96, image::Rgb([90, 120, 150])).save(&image).unwrap();
    let image = image.display().to_string();
    let gif = PathBuf::from("walk.gif");
    let gif_arg = gif.display().to_string();
    let data = PathBuf::from("data");
    let data_arg = data.display().to_string();
    let mut cases = Vec::new();
    // Values as `--flag=value`: clap reads a separate `-1` as an unknown flag.
    for samples in ["0", "1025", "100000000", "-1"] {
        cases.push(case(
            &["planner", "run", "--weights", &weights, "--context", &image, &format!("--samples={samples}")],
            "--samples",
        ));
    }
    for seconds in ["1e30", "inf", "0", "nan", "-1", "0.5"] {
        cases.push(case(&["robot", "stand", "go2", &format!("--seconds={seconds}")], "--seconds"));
    }
    for seconds in ["0", "nan", "inf", "1e30", "0.01"] {
        cases.push(
            case(&["loco", "play", "--policy", &policy, "--seconds", seconds, "--out", &gif_arg], "--seconds")
                .leaving_no(&gif),
        );
    }
    for command in ["nan,0,0", "0,inf,0", "0,0,-6", "6,0,0"] {
        cases.push(
            case(&["loco", "play", "--policy", &policy, "--command", command, "--out", &gif_arg], "--command")
                .leaving_no(&gif),
        );
    }
    for (flag, value) in [
        ("--episodes", "0"),
        ("--buildings", "0"),
        ("--first-episode", "18446744073709551615"),
        ("--odometry-scale", "nan"),
        ("--clear-margin", "inf"),
        ("--stop-within", "-1"),
    ] {
        cases.push(case(&["nav", "eval", "--policy", &policy, &format!("{flag}={value}")], flag));
    }
    cases.push(case(&["loco", "eval", "--policy", &policy, "--episodes", "0"], "--episodes"));
    for (flag, value) in [
        ("--buildings", "0"),
        ("--episodes-per-building", "0"),
        ("--offline-batches", "0"),
        ("--localization-frames", "0"),
        ("--samples", "2000"),
    ] {
        cases.push(case(&["planner", "eval", "--weights", &weights, flag, value], flag));
    }
    for (flag, value) in [
        ("--buildings", "0"),
        ("--trajectories", "0"),
        ("--heading-noise", "nan"),
        ("--drift", "-1"),
        ("--wall-approach-every", "inf"),
    ] {
        cases.push(
            case(&["planner", "collect", "--out", &data_arg, &format!("{flag}={value}")], flag).leaving_no(&data),
        );
    }
    for (flag, value) in [
        ("--epochs", "0"),
        ("--batch", "0"),
        ("--lr", "nan"),
        ("--dropout", "2"),
        ("--behind-probability", "1.5"),
        ("--checkpoint-every", "0"),
    ] {
        cases.push(
            case(&["planner", "train", "--data", &data_arg, "--out", &data_arg, flag, value], flag).leaving_no(&data),
        );
    }
    for args in [
        &["bench", "env", "--envs", "0"][..],
        &["bench", "env", "--steps", "0"],
        &["bench", "ppo", "--iterations", "0"],
        &["bench", "planner", "--runs", "0"],
        &["bench", "planner-train", "--batch", "0"],
        &["bench", "camera", "--frames", "0"],
        &["bench", "physics", "--steps", "0"],
    ] {
        cases.push(case(args, args[2]));
    }
    // Usage errors are one line too, tips included.
    cases.push(case(&["robot", "stand", "go2", "--secnds", "1"], "a similar argument exists: '--seconds'"));
    cases.push(case(&["loco", "play"], "--policy"));
    check_cases("bounds", &cases);
    std::fs::remove_dir_all(&dir).ok();
}

/// Output paths that cannot be written are refused before any input is read, and a failed
/// command leaves none of its outputs.
#[test]
fn outputs_are_checked_before_any_work() {
    let dir = scratch("outputs");
    let policy = repo(POLICY);
    let missing = "/no/such/input.safetensors";
    let walk_png = dir.join("walk.png");
    let blocked = dir.join("blocked");
    std::fs::create_dir_all(blocked.join("walk.png")).unwrap();
    let blocked_gif = blocked.join("walk.gif");
    let missing_dir = dir.join("no/such/folder/out.json");
    let s = |p: &PathBuf| p.display().to_string();
    let cases = [
        case(
            &["loco", "play", "--policy", &policy, "--seconds", "0.1", "--out", &s(&walk_png)],
            "neither .gif nor .mp4",
        )
        .leaving_no(&walk_png),
        case(&["loco", "play", "--policy", &policy, "--seconds", "0.1", "--out", &s(&blocked_gif)], "walk.png")
            .leaving_no(&blocked_gif)
            .leaving_no(blocked.join("walk.csv")),
        case(&["loco", "play", "--policy", missing, "--out", "/proc/walk.gif"], "/proc/walk.gif"),
        case(&["loco", "eval", "--policy", missing, "--json", "/proc/x.json"], "/proc/x.json"),
        case(&["loco", "eval", "--policy", missing, "--markdown", "/proc/x.md"], "/proc/x.md"),
        case(&["loco", "eval", "--policy", missing, "--json", &s(&missing_dir)], "no/such/folder"),
        case(&["loco", "export", "--checkpoint", missing, "--out", "/proc/policy.safetensors"], "/proc/policy"),
        case(&["nav", "eval", "--policy", missing, "--json", "/proc/x.json"], "/proc/x.json"),
        case(&["nav", "eval", "--policy", missing, "--markdown", "/proc/x.md"], "/proc/x.md"),
        case(&["nav", "eval", "--policy", missing, "--maps", "/proc/maps"], "/proc/maps"),
        case(&["planner", "run", "--weights", missing, "--context", missing, "--json", "/proc/x.json"], "/proc/x.json"),
        case(
            &["planner", "verify", "--weights", missing, "--reference", missing, "--json", "/proc/x.json"],
            "/proc/x.json",
        ),
        case(&["planner", "eval", "--weights", missing, "--json", "/proc/x.json"], "/proc/x.json"),
        case(&["planner", "eval", "--weights", missing, "--maps", "/proc/maps"], "/proc/maps"),
        case(&["planner", "eval", "--weights", missing, "--cache", "/proc/cache"], "/proc/cache"),
        case(&["planner", "convert", missing, "/proc/nomad.safetensors"], "/proc/nomad.safetensors"),
        case(&["planner", "train", "--data", missing, "--out", "/proc/run"], "/proc/run"),
        case(&["planner", "collect", "--out", "/proc/data"], "/proc/data"),
        case(&["world", "render", "--robot", "/no/such/robot.xml", "--out", "/proc/world"], "/proc/world"),
    ];
    check_cases("outputs", &cases);
    std::fs::remove_dir_all(&dir).ok();
}

/// Messages say what is wrong: a difficulty out of range is not an unknown terrain, a run
/// without metrics cannot be read (not written), a folder is not a robot file.
#[test]
fn messages_say_what_is_wrong() {
    let dir = scratch("messages");
    let policy = repo(POLICY);
    let empty_run = dir.join("empty_run");
    std::fs::create_dir_all(&empty_run).unwrap();
    let gif = PathBuf::from("walk.gif");
    let difficulty = "the difficulty after ':' must be a number in [0, 1], not '5'";
    let cases = [
        case(
            &["loco", "play", "--policy", &policy, "--terrain", "stairs_up:5", "--out", &gif.display().to_string()],
            difficulty,
        )
        .leaving_no(&gif),
        case(&["loco", "eval", "--policy", &policy, "--terrain", "stairs_up:5", "--episodes", "1"], difficulty),
        case(
            &["loco", "eval", "--policy", &policy, "--terrain", "stairs:0.5", "--episodes", "1"],
            "unknown terrain 'stairs:0.5'",
        ),
        case(&["loco", "curve", "--run", &empty_run.display().to_string()], "cannot read")
            .leaving_no(empty_run.join("learning_curve.png")),
        case(&["robot", "info", &dir.display().to_string()], "it is a directory"),
    ];
    check_cases("messages", &cases);
    std::fs::remove_dir_all(&dir).ok();
}

/// A user's scene that is no scene, or whose goals cannot be used, is refused naming what is
/// wrong, by `nav eval` and `world render` alike, before anything is written.
#[test]
fn scenes_and_goals_that_cannot_be_used() {
    let dir = scratch("scenes");
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    };
    let fixture = |name: &str| format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    let (two_rooms, two_rooms_goals) = (fixture("two_rooms.xml"), fixture("two_rooms_goals.json"));
    let goal_at = |x: f64, y: f64| format!(r#"[{{"name": "a", "pos": [{x}, {y}], "yaw": 0}}]"#);
    let no_floor = write(
        "no_floor.xml",
        "<mujoco><worldbody><geom type='box' pos='1 1 0.5' size='0.5 0.5 0.5'/></worldbody></mujoco>",
    );
    let tiny_floor = write(
        "tiny_floor.xml",
        "<mujoco><worldbody><geom type='box' pos='0 0 -0.05' size='0.3 0.3 0.05'/></worldbody></mujoco>",
    );
    // A closed square of walls on an unbounded floor: inside it is out of reach from outside.
    let walled = write(
        "walled.xml",
        "<mujoco><worldbody><geom type='plane' size='0 0 1'/>\
         <geom type='box' pos='0 1.5 0.5' size='1.6 0.1 0.5'/><geom type='box' pos='0 -1.5 0.5' size='1.6 0.1 0.5'/>\
         <geom type='box' pos='1.5 0 0.5' size='0.1 1.6 0.5'/><geom type='box' pos='-1.5 0 0.5' size='0.1 1.6 0.5'/>\
         </worldbody></mujoco>",
    );
    let inside_and_out = write(
        "inside_and_out.json",
        r#"[{"name": "outside", "pos": [-3, 0], "yaw": 0}, {"name": "inside", "pos": [0, 0], "yaw": 0}]"#,
    );
    let urdf = write("robot.urdf", "<?xml version='1.0'?><robot name='r'><link name='base'/></robot>");
    let text = write("notes.xml", "a scene, somewhere");
    let malformed = write("malformed.json", r#"{"name": "a", "pos": [1, 2]}"#);
    let truncated = write("truncated.json", r#"[{"name": "a", "pos": [1, "#);
    let centre = write("centre.json", &goal_at(0.0, 0.0));
    let far = write("far.json", &goal_at(20.0, 20.0));
    let in_crate = write("in_crate.json", &goal_at(2.5, 1.2));
    let bad: [(&str, &str, &str); 10] = [
        (&no_floor, &centre, "no floor"),
        (&tiny_floor, &centre, "no free space"),
        (&two_rooms, &far, "goal 'a' at (20, 20) is not in the free space"),
        (&two_rooms, &in_crate, "goal 'a' at (2.5, 1.2) is not in the free space"),
        (&walled, &inside_and_out, "goal 'inside' cannot be reached from goal 'outside'"),
        (&two_rooms, &malformed, "not a list of goals"),
        (&two_rooms, &truncated, "not a list of goals"),
        (&urdf, &two_rooms_goals, "is not an MJCF file"),
        (&text, &two_rooms_goals, "is not an MJCF file"),
        ("/no/such/scene.xml", &two_rooms_goals, "cannot read /no/such/scene.xml"),
    ];
    let mut cases = Vec::new();
    for (scene, goals, expected) in bad {
        cases.push(
            case(
                &[
                    "nav",
                    "eval",
                    "--world",
                    scene,
                    "--goals",
                    goals,
                    "--episodes",
                    "1",
                    "--json",
                    "nav.json",
                    "--maps",
                    "maps",
                ],
                expected,
            )
            .leaving_no("nav.json")
            .leaving_no("maps"),
        );
        cases.push(
            case(&["world", "render", "--world", scene, "--goals", goals, "--out", "world"], expected)
                .leaving_no("world"),
        );
    }
    cases.push(case(&["nav", "eval", "--family", "castle", "--episodes", "1"], "unknown building family 'castle'"));
    cases.push(
        case(&["world", "render", "--family", "castle", "--out", "world"], "unknown building family 'castle'")
            .leaving_no("world"),
    );
    cases.push(case(&["planner", "eval", "--weights", "w", "--family", "castle"], "unknown building family 'castle'"));
    for command in [
        &["world", "render", "--out", "world"][..],
        &["nav", "eval", "--episodes", "1"],
        &["planner", "collect"],
        &["planner", "eval", "--weights", "w"],
    ] {
        let mut args = command.to_vec();
        args.extend(["--views", "photoreal"]);
        cases.push(case(&args, "unknown views 'photoreal' (one of: plain, rich)").leaving_no("world"));
    }
    cases
        .push(case(&["nav", "eval", "--world", &two_rooms, "--goals", &two_rooms_goals, "--views", "rich"], "--views"));
    cases.push(case(&["nav", "eval", "--world", &two_rooms, "--episodes", "1"], "--goals"));
    cases.push(case(
        &["nav", "eval", "--world", &two_rooms, "--goals", &two_rooms_goals, "--family", "ring"],
        "--family",
    ));
    cases.push(case(&["world", "render", "--world", &two_rooms, "--goals", &two_rooms_goals, "--seed", "3"], "--seed"));
    check_cases("scenes", &cases);
    std::fs::remove_dir_all(&dir).ok();
}

/// A hand-written URDF quadruped of `legs` legs (three hinges each) whose trunk weighs `mass`.
fn urdf(legs: usize, mass: &str) -> String {
    let mut s = format!(
        "<robot name='dog'><link name='trunk'><inertial><mass value='{mass}'/><inertia ixx='0.05' iyy='0.2' \
         izz='0.2' ixy='0' ixz='0' iyz='0'/></inertial><collision><geometry><box size='0.5 0.2 0.12'/></geometry>\
         </collision></link>"
    );
    for (leg, x, y) in
        [("LF", 0.22, 0.1), ("RF", 0.22, -0.1), ("LH", -0.22, 0.1), ("RH", -0.22, -0.1f64)].into_iter().take(legs)
    {
        for (part, parent, xyz, axis) in [
            ("hip", "trunk".to_string(), format!("{x} {y} 0"), "1 0 0"),
            ("upper", format!("{leg}_hip"), format!("0 {} 0", 0.08 * y.signum()), "0 1 0"),
            ("lower", format!("{leg}_upper"), "0 0 -0.2".into(), "0 1 0"),
        ] {
            s += &format!(
                "<link name='{leg}_{part}'><inertial><mass value='0.5'/><inertia ixx='0.002' iyy='0.002' \
                 izz='0.001' ixy='0' ixz='0' iyz='0'/></inertial><collision><origin xyz='0 0 -0.1'/><geometry>\
                 <sphere radius='0.02'/></geometry></collision></link><joint name='{leg}_{part}_joint' \
                 type='revolute'><parent link='{parent}'/><child link='{leg}_{part}'/><origin xyz='{xyz}'/>\
                 <axis xyz='{axis}'/><limit lower='-3' upper='3' effort='30' velocity='20'/></joint>"
            );
        }
    }
    s + "</robot>"
}

/// Missing, empty, garbage and truncated files of every kind the commands read, and files
/// with NaN or out-of-range values, are refused in one line, leaving no output.
#[test]
fn bad_files_are_refused_in_one_line() {
    let dir = scratch("files");
    let write = |name: &str, bytes: &[u8]| {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        path.display().to_string()
    };
    let half = |bytes: &[u8]| bytes[..bytes.len() / 2].to_vec();
    let (policy, weights) = (repo(POLICY), repo(NOMAD_WEIGHTS));

    // Robots: MJCF, URDF and morphology JSON.
    let sampled = dir.join("sampled.xml");
    let (code, _, stderr) = quadnav(&["robot", "sample", "--seed", "3", "--out", &sampled.display().to_string()]);
    assert_eq!(code, 0, "{stderr}");
    let mjcf = std::fs::read_to_string(&sampled).unwrap();
    let calf_pos = "<body name=\"FL_calf\" pos=\"";
    let calf = mjcf.find(calf_pos).expect("the sampler's calf body") + calf_pos.len();
    let nan_offset = format!("{}nan 0 0{}", &mjcf[..calf], &mjcf[mjcf[calf..].find('"').unwrap() + calf..]);
    let nan_range = mjcf.replacen("range=\"-2.7 -0.5\"", "range=\"nan -0.5\"", 1);
    assert_ne!(nan_range, mjcf);
    let morphology = r#"{"base_length": 0.4, "base_width": 0.28, "base_height": 0.11, "base_mass": 6.0,
        "thigh_radius": 0.02, "thigh_length": 0.21, "thigh_mass": 1.1, "calf_radius": 0.022, "calf_length": 0.21,
        "calf_mass": 0.24, "motor_p_gain": 1.0, "motor_d_gain": 1.0}"#;
    let world = PathBuf::from("world");
    let mut cases = vec![
        case(&["robot", "info", &write("empty.xml", b"")], "empty file"),
        case(&["robot", "info", &write("garbage.xml", b"\x00\xffnot xml")], "XML"),
        case(&["robot", "info", &write("truncated.xml", &half(mjcf.as_bytes()))], "XML"),
        case(
            &["robot", "info", &write("nan_offset.xml", nan_offset.as_bytes())],
            "the pos of body 'FL_calf' is not a finite",
        ),
        case(&["robot", "stand", &write("nan_range.xml", nan_range.as_bytes())], "the range of joint 'FL_calf_joint'"),
        case(&["robot", "info", &write("empty.urdf", b"")], "empty file"),
        case(&["robot", "info", &write("garbage.urdf", b"<robot><link")], "XML"),
        case(&["robot", "info", &write("truncated.urdf", &half(urdf(4, "8").as_bytes()))], "XML"),
        case(&["robot", "info", &write("tripod.urdf", urdf(3, "8").as_bytes())], "9 hinge joints"),
        case(&["robot", "info", &write("nan_mass.urdf", urdf(4, "nan").as_bytes())], "mass"),
        case(&["robot", "info", &write("empty.json", b"")], "not a morphology"),
        case(&["robot", "info", &write("garbage.json", b"[1, 2")], "not a morphology"),
        case(&["robot", "info", &write("truncated.json", &half(morphology.as_bytes()))], "not a morphology"),
        case(&["robot", "info", &write("nan.json", morphology.replace("6.0", "NaN").as_bytes())], "not a morphology"),
        case(&["robot", "info", &write("huge.json", morphology.replace("6.0", "1e300").as_bytes())], "base_mass"),
        case(
            &["robot", "info", &write("text.json", morphology.replace("6.0", "\"heavy\"").as_bytes())],
            "invalid type",
        ),
        case(
            &[
                "world",
                "render",
                "--robot",
                &dir.join("empty.xml").display().to_string(),
                "--out",
                &world.display().to_string(),
            ],
            "empty file",
        )
        .leaving_no(&world),
    ];

    // Policies: loco eval, play and export read them.
    let gif = PathBuf::from("walk.gif");
    let exported = PathBuf::from("exported.safetensors");
    let policy_bytes = std::fs::read(&policy).unwrap();
    let nan_weight =
        with_first_value(&policy, &dir.join("nan_weight.safetensors"), "policy.actor.0.weight", |_| f64::NAN);
    let nan_var = with_first_value(&policy, &dir.join("nan_var.safetensors"), "actor_norm.var", |_| f64::NAN);
    for (path, expected) in [
        ("/no/such/policy.safetensors".to_string(), "/no/such/policy.safetensors"),
        (write("empty.safetensors", b""), "not a quadnav checkpoint"),
        (write("garbage.safetensors", b"garbage, not tensors"), "not a quadnav checkpoint"),
        (write("truncated.safetensors", &half(&policy_bytes)), "not a quadnav checkpoint"),
        (nan_weight, "policy.actor.0.weight holds a non-finite value"),
        (nan_var, "actor_norm"),
    ] {
        cases.push(case(&["loco", "eval", "--policy", &path, "--episodes", "1"], expected));
        cases.push(
            case(
                &["loco", "play", "--policy", &path, "--seconds", "0.1", "--out", &gif.display().to_string()],
                expected,
            )
            .leaving_no(&gif)
            .leaving_no(gif.with_extension("png"))
            .leaving_no(gif.with_extension("csv")),
        );
    }
    cases.push(
        case(
            &[
                "loco",
                "export",
                "--checkpoint",
                &dir.join("truncated.safetensors").display().to_string(),
                "--out",
                &exported.display().to_string(),
            ],
            "truncated.safetensors",
        )
        .leaving_no(&exported),
    );

    // Planner weights and images: planner run and convert read them.
    let frame = dir.join("frame.png");
    image::RgbImage::from_pixel(96, 96, image::Rgb([90, 120, 150])).save(&frame).unwrap();
    let frame_bytes = std::fs::read(&frame).unwrap();
    let frame = frame.display().to_string();
    let weight_bytes = std::fs::read(&weights).unwrap();
    let nan_nomad =
        with_first_value(&weights, &dir.join("nan_nomad.safetensors"), "dist_pred_net.network.0.weight", |_| f64::NAN);
    let plan = PathBuf::from("plan.json");
    let converted = PathBuf::from("converted.safetensors");
    for (path, expected) in [
        ("/no/such/nomad.safetensors".to_string(), "no such file"),
        (write("empty_nomad.safetensors", b""), "empty_nomad.safetensors"),
        (write("garbage_nomad.safetensors", b"garbage, not tensors"), "garbage_nomad.safetensors"),
        (write("truncated_nomad.safetensors", &half(&weight_bytes)), "truncated_nomad.safetensors"),
        (nan_nomad.clone(), "dist_pred_net.network.0.weight holds a non-finite value"),
    ] {
        cases.push(
            case(
                &["planner", "run", "--weights", &path, "--context", &frame, "--json", &plan.display().to_string()],
                expected,
            )
            .leaving_no(&plan),
        );
    }
    cases.push(
        case(&["planner", "convert", &nan_nomad, &converted.display().to_string()], "non-finite")
            .leaving_no(&converted),
    );
    for (path, expected) in [
        ("/no/such/frame.png".to_string(), "/no/such/frame.png"),
        (write("empty.png", b""), "empty.png"),
        (write("garbage.png", b"not an image"), "garbage.png"),
        (write("truncated.png", &half(&frame_bytes)), "truncated.png"),
    ] {
        let plan_arg = plan.display().to_string();
        cases.push(
            case(&["planner", "run", "--weights", &weights, "--context", &path, "--json", &plan_arg], expected)
                .leaving_no(&plan),
        );
        cases.push(
            case(
                &["planner", "run", "--weights", &weights, "--context", &frame, "--goal", &path, "--json", &plan_arg],
                expected,
            )
            .leaving_no(&plan),
        );
    }

    // Environment configs: loco train reads them before it makes its run folder.
    let run = PathBuf::from("run");
    let env_toml = std::fs::read_to_string(repo("configs/env.toml")).unwrap();
    let rewards = env_toml.find("[rewards]").unwrap();
    for (path, expected) in [
        ("/no/such/env.toml".to_string(), "/no/such/env.toml"),
        (write("garbage.toml", b"[rewards\nfall = "), "bad environment config"),
        (write("truncated.toml", &env_toml.as_bytes()[..rewards + 5]), "bad environment config"),
        (write("episode_nan.toml", b"episode_seconds = nan"), "episode_seconds"),
        (write("decimation_0.toml", b"decimation = 0"), "decimation"),
        (write("action_inf.toml", b"action_scale = inf"), "action_scale"),
        (write("fall_nan.toml", b"[rewards]\nfall = nan"), "rewards.fall"),
        (write("unknown_key.toml", b"no_such_setting = 1"), "no_such_setting"),
    ] {
        // One environment and one iteration: a case the library wrongly took would train briefly.
        let run_arg = run.display().to_string();
        cases.push(
            case(
                &["loco", "train", "--env-config", &path, "--out", &run_arg, "--envs", "1", "--iterations", "1"],
                expected,
            )
            .leaving_no(&run),
        );
    }
    check_cases("files", &cases);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn deploy_files_that_do_not_fit_the_policy_or_the_robot() {
    let dir = scratch("deploy");
    let out = dir.join("go2").display().to_string();
    let policy = repo(POLICY);
    let (code, _, stderr) =
        quadnav(&["loco", "export", "--policy", &policy, "--format", "onnx", "--robot", "go2", "--out", &out]);
    assert_eq!(code, 0, "{stderr}");
    let onnx = format!("{out}/policy.onnx");
    let deploy = format!("{out}/deploy.json");
    let description: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&deploy).unwrap()).unwrap();
    let edited = |name: &str, edit: &dyn Fn(&mut serde_json::Value)| {
        let mut d = description.clone();
        edit(&mut d);
        let path = dir.join(name);
        std::fs::write(&path, d.to_string()).unwrap();
        path.display().to_string()
    };
    let longer_history = edited("history.json", &|d| {
        d["observation"]["history"] = 7.into();
        d["observation"]["size"] = 400.into();
    });
    let eleven_joints = edited("eleven.json", &|d| {
        d["joints"].as_array_mut().unwrap().pop();
    });
    let renamed = edited("renamed.json", &|d| d["joints"][4]["file_name"] = "FR_knee".into());
    let deploy_with = |onnx: &str, deploy: &str| -> Vec<String> {
        ["loco", "deploy", "--onnx", onnx, "--deploy", deploy, "--robot", "go2", "--seconds", "0.1"]
            .map(String::from)
            .to_vec()
    };
    for (args, expected) in [
        (deploy_with(&onnx, &longer_history), "different exports"),
        (deploy_with(&onnx, &eleven_joints), "11 joints"),
        (deploy_with(&onnx, &renamed), "'FR_knee'"),
        (deploy_with(&deploy, &deploy), "deploy.json"),
        (deploy_with(&onnx, &onnx), "policy.onnx"),
    ] {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        assert_one_line_error(&args, expected);
    }
    let elsewhere = dir.join("none").display().to_string();
    assert_one_line_error(
        &["loco", "export", "--policy", &policy, "--format", "onnx", "--out", &elsewhere],
        "needs --robot",
    );
    assert_one_line_error(&["loco", "play", "--policy", &policy, "--out", "walk.mp4", "--size", "321x240"], "even");
    assert_one_line_error(&["loco", "play", "--policy", &policy, "--out", "walk.avi"], ".gif nor .mp4");
    std::fs::remove_dir_all(&dir).ok();
}

/// The default build has no viewer; `--viewer` says how to get one.
#[cfg(not(feature = "viewer"))]
#[test]
fn the_viewer_is_refused_where_it_was_not_built() {
    assert_one_line_error(&["loco", "play", "--policy", &repo(POLICY), "--viewer"], "--features viewer");
}
