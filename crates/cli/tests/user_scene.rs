//! A user's own scene: `nav eval` and `world render` on the hand-written two-room fixture.

use std::path::PathBuf;
use std::process::Command;

fn fixture(name: &str) -> String {
    format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("quadnav-cli-{name}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn quadnav(args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_quadnav")).args(args).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn a_navigation_evaluation_in_a_scene_of_ones_own() {
    let dir = scratch("scene-eval");
    let (json, maps) = (dir.join("nav.json"), dir.join("maps"));
    let (scene, goals) = (fixture("two_rooms.xml"), fixture("two_rooms_goals.json"));
    let s = |p: &PathBuf| p.display().to_string();
    // Seed 1 starts in the west room with the east room as goal: through the doorway.
    #[rustfmt::skip]
    quadnav(&["nav", "eval", "--world", &scene, "--goals", &goals, "--robot", "random", "--episodes", "1",
        "--seed", "1", "--json", &s(&json), "--maps", &s(&maps)]);
    let result: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let spl = result["spl"].as_f64().unwrap();
    assert!((0.0..=result["success_rate"].as_f64().unwrap()).contains(&spl), "{spl}");
    let record = &result["records"][0];
    assert_eq!(record["scene"].as_str(), Some(scene.as_str()));
    assert!(record.get("building_seed").is_none() && record.get("family").is_none(), "{record}");
    assert!(["west_room", "doorway", "east_room"].contains(&record["goal"].as_str().unwrap()));
    let (route_m, path_m) = (record["route_m"].as_f64().unwrap(), record["result"]["path_m"].as_f64().unwrap());
    // The doorway is at x = 5 m: a start west of it and a goal east (or the reverse) is a route
    // across the dividing wall.
    let start_x = record["start"][0].as_f64().unwrap();
    assert!(route_m > 1.0 && route_m < 15.0 && (start_x - 5.0).abs() > 0.2, "{record}");
    assert!(path_m > 0.0 && path_m < 60.0, "{path_m}");
    assert!(maps.join("episode_000.png").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_scene_of_ones_own_renders_its_map_and_goal_images() {
    let dir = scratch("scene-render");
    let out = dir.join("world");
    let (scene, goals) = (fixture("two_rooms.xml"), fixture("two_rooms_goals.json"));
    quadnav(&["world", "render", "--world", &scene, "--goals", &goals, "--out", &out.display().to_string()]);
    for file in ["map.png", "goal_0.png", "goal_1.png", "goal_2.png", "goals.json"] {
        assert!(out.join(file).exists(), "{file}");
    }
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("goals.json")).unwrap()).unwrap();
    assert_eq!(written["goals"].as_array().unwrap().len(), 3);
    let extent: Vec<f64> = written["extent_m"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    // The 10 m × 5 m floor with half a metre round it.
    assert_eq!(extent, [-0.5, -0.5, 10.5, 5.5]);
    // The map is the extent at 20 pixels per metre; the two rooms' goal images differ.
    let map = image::open(out.join("map.png")).unwrap();
    assert_eq!((map.width(), map.height()), (220, 120));
    let (a, b) = (image::open(out.join("goal_0.png")).unwrap(), image::open(out.join("goal_2.png")).unwrap());
    assert_ne!(a.as_bytes(), b.as_bytes());
    std::fs::remove_dir_all(&dir).ok();
}
