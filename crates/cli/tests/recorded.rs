//! `planner topomap` and `planner navigate` on a user's own frames, through the binary: a graph
//! from a folder of frames, a JSON line per replayed frame, and the bad inputs' exits.

use std::path::{Path, PathBuf};
use std::process::Command;

fn quadnav(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_quadnav")).args(args).env("RUST_BACKTRACE", "1").output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("quadnav-cli-recorded-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `n` numbered frames of a few colours, as a robot's camera would have saved them.
fn frames(name: &str, n: u8) -> PathBuf {
    let dir = temp_dir(name);
    for i in 0..n {
        let frame = image::RgbImage::from_fn(32, 32, |x, y| image::Rgb([i * 25, (x * 8) as u8, (y * 8) as u8]));
        frame.save(dir.join(format!("{i}.jpg"))).unwrap();
    }
    dir
}

fn text(p: &Path) -> &str {
    p.to_str().unwrap()
}

const WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../planner/tests/fixtures/nomad_weights_f16.safetensors");

#[test]
fn a_graph_from_recorded_frames_and_a_decision_per_replayed_frame() {
    let graph = temp_dir("graph").join("graph");
    let (code, stdout, stderr) =
        quadnav(&["planner", "topomap", "--images", text(&frames("walk", 9)), "--out", text(&graph), "--every", "2"]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("5 nodes from 9 frames"), "{stdout}");
    assert!((0..5).all(|n| graph.join(format!("{n}.png")).exists()) && graph.join("topomap.json").exists());
    let run = frames("run", 3);
    let (code, stdout, stderr) = quadnav(&[
        "planner",
        "navigate",
        "--weights",
        WEIGHTS,
        "--graph",
        text(&graph),
        "--goal-node",
        "3",
        "--frames",
        text(&run),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let lines: Vec<serde_json::Value> = stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    for (i, line) in lines.iter().enumerate() {
        assert_eq!(line["frame"], format!("{i}.jpg"));
        assert!(line["node"].as_u64().unwrap() <= 3 && line["subgoal"].as_u64().unwrap() <= 3, "{line}");
        assert_eq!(line["waypoints"].as_array().unwrap().len(), 8, "{line}");
    }
    assert!(stderr.contains("NoMaD's distance-head localization"), "no poses: NoMaD's own; {stderr}");
}

fn assert_one_line_error(args: &[&str], expected: &str) {
    let (code, stdout, stderr) = quadnav(args);
    assert_eq!(code, 2, "{args:?}: {stderr}");
    assert!(stdout.is_empty(), "{stdout}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr}");
    assert!(stderr.starts_with("error: ") && stderr.contains(expected), "{args:?}: expected '{expected}' in {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn a_folder_without_images_or_a_goal_node_outside_the_graph_exits_2() {
    let empty = temp_dir("empty");
    std::fs::write(empty.join("notes.txt"), "no frames here").unwrap();
    let out = temp_dir("empty-out").join("graph");
    assert_one_line_error(&["planner", "topomap", "--images", text(&empty), "--out", text(&out)], "no images");
    assert!(!out.exists(), "no graph left behind");
    let graph = temp_dir("small").join("graph");
    let (code, _, stderr) =
        quadnav(&["planner", "topomap", "--images", text(&frames("small-walk", 3)), "--out", text(&graph)]);
    assert_eq!(code, 0, "{stderr}");
    assert_one_line_error(
        &["planner", "topomap", "--images", text(&frames("again", 3)), "--out", text(&graph)],
        "exists and is not empty",
    );
    let run = frames("small-run", 1);
    let navigate = |goal: &str, frames: &Path| {
        vec![
            "planner",
            "navigate",
            "--weights",
            WEIGHTS,
            "--graph",
            text(&graph),
            "--goal-node",
            goal,
            "--frames",
            text(frames),
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>()
    };
    let args = navigate("2", &run);
    assert_one_line_error(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "goal node 2 is outside the graph (nodes 0–1)",
    );
    let args = navigate("1", &empty);
    assert_one_line_error(&args.iter().map(String::as_str).collect::<Vec<_>>(), "no images");
    // Poses that do not match the frames.
    std::fs::write(run.join("traj_data.pkl"), b"\x80\x04}\x94.").unwrap();
    let args = navigate("1", &run);
    assert_one_line_error(&args.iter().map(String::as_str).collect::<Vec<_>>(), "traj_data.pkl: no 'position'");
}
