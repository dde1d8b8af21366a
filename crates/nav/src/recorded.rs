//! NoMaD on a user's own recordings: a topological graph from a folder of frames (what NoMaD's
//! `create_topomap.py` saves: numbered images, one node every few frames), and recorded frames
//! replayed through the navigator, one decision per frame, as a robot-side loop consumes them.
//! Where the frames come with their poses (a `traj_data.pkl` beside them, as in NoMaD's
//! datasets), the graph keeps where each node was taken and the replay reads the odometry:
//! the navigator then runs as in simulation (filtered localization, the sample along the
//! route); without them, as NoMaD's own deployment (the distance head's argmin, the first
//! sample). A replay cannot turn the robot, so it skips the look-around: the recording starts
//! facing the way the graph's traversal left.

use std::path::{Path, PathBuf};

use image::RgbImage;
use quadnav_planner::Nomad;
use quadnav_planner::traj_data::TrajData;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::NavError;
use crate::evaluate::NOMAD_SPACING_M;
use crate::topological::graph::node_frames;
use crate::topological::{
    Action, Localization, NavigatorSettings, SampleChoice, Surroundings, TopologicalGraph, TopologicalNavigator,
};

/// What a topological graph's folder keeps beside its numbered node images.
pub const TOPOMAP_FILE: &str = "topomap.json";

const IMAGE_EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// The image files in `dir` in recording order: numbered names (`0.jpg`, `1.jpg`, …, as NoMaD's
/// datasets and topomaps name them) by their number, any others after them by name.
pub fn frames_in(dir: &Path) -> Result<Vec<PathBuf>, NavError> {
    let io = |e: std::io::Error| NavError::Io(format!("cannot read {}: {e}", dir.display()));
    let mut frames: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .map(|entry| entry.map(|e| e.path()).map_err(io))
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    let number = |p: &PathBuf| p.file_stem().and_then(|s| s.to_str()).and_then(|s| s.parse::<u64>().ok());
    frames.sort_by(|a, b| match (number(a), number(b)) {
        (Some(x), Some(y)) => x.cmp(&y),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => a.cmp(b),
    });
    if frames.is_empty() {
        return Err(NavError::Invalid(format!("{}: no images (.jpg, .jpeg or .png)", dir.display())));
    }
    Ok(frames)
}

fn load(path: &Path) -> Result<RgbImage, NavError> {
    Ok(image::open(path).map_err(|e| NavError::Invalid(format!("{}: {e}", path.display())))?.to_rgb8())
}

/// The poses recorded with `frames` frames in `dir` (its `traj_data.pkl`), if it has them.
fn recorded_poses(dir: &Path, frames: usize) -> Result<Option<TrajData>, NavError> {
    let path = dir.join(quadnav_planner::traj_data::FILE);
    if !path.exists() {
        return Ok(None);
    }
    let poses = quadnav_planner::traj_data::read(&path).map_err(|e| NavError::Invalid(e.to_string()))?;
    if poses.position.len() != frames {
        return Err(NavError::Invalid(format!(
            "{}: {} poses for {frames} frames",
            path.display(),
            poses.position.len()
        )));
    }
    Ok(Some(poses))
}

/// `topomap.json`: where the nodes came from.
#[derive(Serialize, Deserialize)]
struct TopomapInfo {
    /// A node every this many frames of the recording.
    every: usize,
    /// Each node's frame in the recording.
    frames: Vec<String>,
    /// Where each node was taken (m; empty where the recording has no poses).
    positions: Vec<[f64; 2]>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TopomapSummary {
    pub nodes: usize,
    pub frames: usize,
    /// Whether the nodes keep where they were taken (the recording had a `traj_data.pkl`).
    pub positions: bool,
}

/// Writes the topological graph of the frames in `images` into `out` (which must be new or
/// empty): one node every `every` frames and the last, as `0.png`, `1.png`, … (NoMaD's topomap
/// layout), with `topomap.json`.
pub fn build_topomap(images: &Path, every: usize, out: &Path) -> Result<TopomapSummary, NavError> {
    let frames = frames_in(images)?;
    let poses = recorded_poses(images, frames.len())?;
    if std::fs::read_dir(out).is_ok_and(|mut entries| entries.next().is_some()) {
        return Err(NavError::Invalid(format!("{} exists and is not empty", out.display())));
    }
    let io = |e: &dyn std::fmt::Display| NavError::Io(format!("{}: {e}", out.display()));
    std::fs::create_dir_all(out).map_err(|e| io(&e))?;
    let keep = node_frames(frames.len(), every);
    for (node, &frame) in keep.iter().enumerate() {
        load(&frames[frame])?.save(out.join(format!("{node}.png"))).map_err(|e| io(&e))?;
    }
    let info = TopomapInfo {
        every,
        frames: keep.iter().map(|&f| frames[f].file_name().unwrap_or_default().to_string_lossy().into()).collect(),
        positions: poses.map(|p| keep.iter().map(|&f| p.position[f]).collect()).unwrap_or_default(),
    };
    let text = serde_json::to_string_pretty(&info).map_err(|e| io(&e))?;
    std::fs::write(out.join(TOPOMAP_FILE), text).map_err(|e| io(&e))?;
    Ok(TopomapSummary { nodes: keep.len(), frames: frames.len(), positions: !info.positions.is_empty() })
}

/// The topological graph in `dir`: its numbered node images, and where they were taken from
/// its `topomap.json` where it has one (a NoMaD topomap folder has none).
pub fn load_topomap(dir: &Path) -> Result<TopologicalGraph, NavError> {
    let images = frames_in(dir)?.iter().map(|p| load(p)).collect::<Result<Vec<_>, _>>()?;
    let info_path = dir.join(TOPOMAP_FILE);
    let positions = if info_path.exists() {
        let bad = |e: &dyn std::fmt::Display| NavError::Invalid(format!("{}: {e}", info_path.display()));
        let text = std::fs::read_to_string(&info_path).map_err(|e| bad(&e))?;
        let info: TopomapInfo = serde_json::from_str(&text).map_err(|e| bad(&e))?;
        if !info.positions.is_empty() && info.positions.len() != images.len() {
            return Err(bad(&format!("{} positions for {} nodes", info.positions.len(), images.len())));
        }
        info.positions
    } else {
        Vec::new()
    };
    Ok(TopologicalGraph { images, positions })
}

/// What the navigator decided at one replayed frame: a JSON line of `planner navigate`.
#[derive(Clone, Debug, Serialize)]
pub struct FrameDecision {
    pub frame: String,
    /// The node localized at, the sub-goal planned toward and the predicted distance to the
    /// node (frames).
    pub node: usize,
    pub subgoal: usize,
    pub distance: f32,
    pub at_goal: bool,
    /// The chosen sample's waypoints (x forward, y left, in the planner's units of travel per
    /// frame): where the robot heads.
    pub waypoints: Vec<[f32; 2]>,
}

/// How a replay navigates: as in simulation where both the graph and the frames have poses.
fn replay_settings(graph: &TopologicalGraph, odometry: bool) -> NavigatorSettings {
    let with_poses = odometry && !graph.positions.is_empty();
    NavigatorSettings {
        localization: if with_poses { Localization::Filtered } else { Localization::DistanceHead },
        sample_choice: if with_poses { SampleChoice::AlongRoute } else { SampleChoice::First },
        samples: 8,
        spacing: NOMAD_SPACING_M,
        look_around: false,
    }
}

/// Replays the frames in `frames_dir` through the navigator on `graph` (sampling with `seed`),
/// calling `decided` with each frame's decision.
pub fn replay(
    model: &Nomad,
    graph: &TopologicalGraph,
    frames_dir: &Path,
    seed: u64,
    mut decided: impl FnMut(&FrameDecision) -> Result<(), NavError>,
) -> Result<NavigatorSettings, NavError> {
    let frames = frames_in(frames_dir)?;
    let poses = recorded_poses(frames_dir, frames.len())?;
    let settings = replay_settings(graph, poses.is_some());
    let mut navigator = TopologicalNavigator::new(model, graph, settings);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut last: Option<[f64; 2]> = None;
    for (i, path) in frames.iter().enumerate() {
        let frame = load(path)?;
        let yaw = poses.as_ref().map_or(0.0, |p| p.yaw[i]);
        if let Some(p) = &poses {
            let here = p.position[i];
            if let Some(q) = last.replace(here) {
                navigator.report_motion([here[0] - q[0], here[1] - q[1]]);
            }
        }
        let name = path.file_name().unwrap_or_default().to_string_lossy().into_owned();
        // Recorded frames come with no depth scan: every sample counts as clear.
        let decision = match navigator.plan(&frame, yaw, &mut rng, Surroundings::default)? {
            Action::Follow(d) => FrameDecision {
                frame: name,
                node: d.closest,
                subgoal: d.subgoal,
                distance: d.distance,
                at_goal: d.at_goal,
                waypoints: d.waypoints().to_vec(),
            },
            // Without the look-around the navigator never turns the robot on the spot.
            Action::Turn { .. } => return Err(NavError::Invalid("a replay cannot turn the robot".into())),
        };
        decided(&decision)?;
    }
    Ok(settings)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("quadnav-recorded-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// `n` frames of a walk along +x at 0.125 m a frame, each a different colour, saved as
    /// NoMaD's datasets keep them (`0.jpg`, …; `10.jpg` after `9.jpg`), with their poses if asked.
    fn recording(name: &str, n: usize, poses: bool) -> PathBuf {
        let dir = temp_dir(name);
        for i in 0..n {
            let frame = RgbImage::from_fn(24, 24, |x, y| image::Rgb([(i * 20) as u8, (x * 10) as u8, (y * 10) as u8]));
            frame.save(dir.join(format!("{i}.jpg"))).unwrap();
        }
        std::fs::write(dir.join("notes.txt"), "not a frame").unwrap();
        if poses {
            let positions: Vec<[f64; 2]> = (0..n).map(|i| [0.125 * i as f64, 0.0]).collect();
            std::fs::write(dir.join("traj_data.pkl"), quadnav_planner::traj_data::to_pickle(&positions, &vec![0.0; n]))
                .unwrap();
        }
        dir
    }

    fn fixture_model() -> Nomad {
        let weights =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../planner/tests/fixtures/nomad_weights_f16.safetensors");
        Nomad::load(&weights).unwrap()
    }

    #[test]
    fn frames_are_taken_in_their_numbers_order_and_a_folder_without_any_is_refused() {
        let dir = recording("order", 11, false);
        let names: Vec<String> =
            frames_in(&dir).unwrap().iter().map(|p| p.file_name().unwrap().to_string_lossy().into()).collect();
        assert_eq!(names[8..], ["8.jpg", "9.jpg", "10.jpg"]);
        assert_eq!(names.len(), 11, "only images");
        let empty = temp_dir("empty");
        let refused = frames_in(&empty).unwrap_err().to_string();
        assert_eq!(refused, format!("{}: no images (.jpg, .jpeg or .png)", empty.display()));
    }

    #[test]
    fn a_topomap_keeps_a_node_every_few_frames_and_their_poses() {
        let images = recording("topomap-images", 10, true);
        let out = temp_dir("topomap").join("graph");
        let summary = build_topomap(&images, 4, &out).unwrap();
        assert_eq!((summary.nodes, summary.frames, summary.positions), (4, 10, true));
        let graph = load_topomap(&out).unwrap();
        assert_eq!(graph.images.len(), 4);
        assert_eq!(graph.positions, vec![[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.125, 0.0]], "frames 0, 4, 8, 9");
        // The nodes are the frames themselves (JPEG-decoded, stored losslessly).
        let ninth = load(&images.join("9.jpg")).unwrap();
        assert_eq!(graph.images[3], ninth);
        let again = build_topomap(&images, 4, &out).unwrap_err().to_string();
        assert!(again.ends_with("exists and is not empty"), "{again}");
        // A recording whose poses do not match its frames.
        std::fs::write(images.join("traj_data.pkl"), quadnav_planner::traj_data::to_pickle(&[[0.0, 0.0]], &[0.0]))
            .unwrap();
        let refused = build_topomap(&images, 4, &temp_dir("mismatch")).unwrap_err().to_string();
        assert!(refused.ends_with("traj_data.pkl: 1 poses for 10 frames"), "{refused}");
    }

    #[test]
    fn replayed_frames_get_a_decision_each_and_poses_switch_on_the_filter() {
        let model = fixture_model();
        let images = recording("replay-graph", 9, true);
        let out = temp_dir("replay").join("graph");
        build_topomap(&images, 2, &out).unwrap();
        let graph = load_topomap(&out).unwrap().up_to(3).unwrap();
        // The walk replayed with its odometry: the navigator as in simulation.
        let frames = recording("replay-frames", 3, true);
        let mut decisions = Vec::new();
        let settings = replay(&model, &graph, &frames, 0, |d| {
            decisions.push(d.clone());
            Ok(())
        })
        .unwrap();
        assert_eq!((settings.localization, settings.sample_choice), (Localization::Filtered, SampleChoice::AlongRoute));
        assert_eq!(decisions.iter().map(|d| d.frame.as_str()).collect::<Vec<_>>(), ["0.jpg", "1.jpg", "2.jpg"]);
        for d in &decisions {
            assert!(d.node <= 3 && d.subgoal <= 3 && d.waypoints.len() == 8, "{d:?}");
            assert!(d.waypoints.iter().flatten().all(|v| v.is_finite()) && d.distance.is_finite());
        }
        // Without poses: NoMaD's own localization and its first sample.
        let bare = recording("replay-bare", 2, false);
        let settings = replay(&model, &graph, &bare, 0, |_| Ok(())).unwrap();
        assert_eq!((settings.localization, settings.sample_choice), (Localization::DistanceHead, SampleChoice::First));
        // The same seed, the same decisions.
        let mut first = Vec::new();
        replay(&model, &graph, &frames, 0, |d| {
            first.push(d.waypoints.clone());
            Ok(())
        })
        .unwrap();
        assert_eq!(first, decisions.iter().map(|d| d.waypoints.clone()).collect::<Vec<_>>());
    }
}
