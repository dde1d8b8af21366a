//! NoMaD's training samples from a dataset in its layout (`<root>/data_splits/<dataset>/<split>/
//! traj_names.txt` naming folders `<root>/<dataset>/<trajectory>/` of numbered JPEG frames with
//! the poses in `traj_data.pkl`, as the authors' datasets keep them, or in our `traj_data.json`),
//! drawn as the authors' `ViNT_Dataset` draws them: a context of past frames,
//! a goal frame up to `max_distance` frames ahead or from another trajectory (a negative), the
//! temporal distance as label, and the next `horizon` positions in the robot's frame as actions.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{NomadConfig, PlannerError, images};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleConfig {
    /// Goal distances (frames) are drawn from 0..=max_distance; negatives are labelled with it.
    pub max_distance: usize,
    /// Actions are learnt only for goals strictly between these distances (or masked goals).
    pub min_action_distance: usize,
    pub max_action_distance: usize,
    pub goal_mask_probability: f64,
    /// How often the goal is a frame up to `max_distance` behind the current one, labelled
    /// `max_distance` with no actions, as a negative is. Deployment asks the distance head
    /// about the nodes behind the robot too, and NoMaD's sampling (0, the default) never shows
    /// it one, so they can look nearest (docs/planner.md).
    #[serde(default)]
    pub behind_probability: f64,
    /// How often the goal is a frame of another trajectory in the same building, taken where
    /// this one passes within `max_distance` frames (within `CROSSING_RADIUS_M`, facing the
    /// same way within `CROSSING_YAW`), labelled with the frames until it passes there. The
    /// deployment's graph is recorded along another walk than the robot's own, which NoMaD's
    /// sampling (0, the default) never shows: every goal there is a frame of the same walk.
    #[serde(default)]
    pub crossing_probability: f64,
}

/// How near (m) and how alike in heading (rad) a frame of another trajectory must be to where
/// this one passes for a crossed goal.
pub const CROSSING_RADIUS_M: f64 = 0.3;
pub const CROSSING_YAW: f64 = 0.5;

impl Default for SampleConfig {
    /// `nomad.yaml`'s.
    fn default() -> Self {
        Self {
            max_distance: 20,
            min_action_distance: 3,
            max_action_distance: 20,
            goal_mask_probability: 0.5,
            behind_probability: 0.0,
            crossing_probability: 0.0,
        }
    }
}

#[derive(Deserialize)]
struct TrajData {
    position: Vec<[f64; 2]>,
    yaw: Vec<f64>,
    /// Ours (`quadnav planner collect`); the authors' datasets have none.
    #[serde(default)]
    building_seed: Option<u64>,
}

impl TrajData {
    /// A trajectory's poses from `dir`: our `traj_data.json` where there is one (it also keeps
    /// the building), else the `traj_data.pkl` of NoMaD's datasets;
    /// with the file read.
    fn read(dir: &Path) -> Result<(Self, PathBuf), PlannerError> {
        let json = dir.join("traj_data.json");
        if json.exists() {
            let text = std::fs::read_to_string(&json).map_err(|e| io_error(&json, e))?;
            return Ok((serde_json::from_str(&text).map_err(|e| io_error(&json, e))?, json));
        }
        let pickle = dir.join(crate::traj_data::FILE);
        if !pickle.exists() {
            return Err(io_error(dir, "no traj_data.json or traj_data.pkl"));
        }
        let poses = crate::traj_data::read(&pickle)?;
        let data = Self { position: poses.position, yaw: poses.yaw, building_seed: None };
        Ok((data, pickle))
    }
}

struct Trajectory {
    dir: PathBuf,
    positions: Vec<[f64; 2]>,
    yaws: Vec<f64>,
    /// The other trajectories walked in the same building (crossed goals).
    neighbours: Vec<usize>,
}

/// One drawn sample: the current frame, the goal (trajectory, frame) and its labels.
struct Draw {
    trajectory: usize,
    frame: usize,
    goal: (usize, usize),
    distance: usize,
    action: bool,
    masked: bool,
    negative: bool,
    behind: bool,
    crossed: bool,
}

pub struct Dataset {
    trajectories: Vec<Trajectory>,
    /// Every usable (trajectory, current frame).
    index: Vec<(usize, usize)>,
    /// Metres between frames (NoMaD's `metric_waypoint_spacing`): the median step.
    pub spacing: f64,
    pub sample: SampleConfig,
    model: NomadConfig,
}

/// One batch, ready for the model.
pub struct Batch {
    /// B × 3(context + 1) × H × W, oldest frame first.
    pub context: Tensor,
    /// B × 3 × H × W.
    pub goal: Tensor,
    /// B × 1, frames.
    pub distance: Tensor,
    /// B × 2: where the goal was taken, in the robot's frame at the current one, in frames of
    /// travel (zero for negatives, which have no position here).
    pub goal_position: Tensor,
    /// B × horizon × 2: waypoint deltas normalized to [−1, 1] (NoMaD's action statistics).
    pub actions: Tensor,
    /// B: 1 where the actions are a label for this goal.
    pub action_mask: Tensor,
    pub goal_masked: Vec<bool>,
    /// Goals drawn from another trajectory.
    pub negative: Vec<bool>,
    /// Goals drawn from the frames behind the current one (`behind_probability`).
    pub behind: Vec<bool>,
    /// Goals drawn from another trajectory where this one passes (`crossing_probability`).
    pub crossed: Vec<bool>,
}

impl Batch {
    /// Random images and labels of the model's shapes (benchmarks and tests): distances spread
    /// evenly over 0–20 as in the data, every action labelled, every other goal masked.
    pub fn random(model: &NomadConfig, size: usize, rng: &mut impl Rng) -> candle_core::Result<Self> {
        let cpu = &Device::Cpu;
        let pixels = model.image_size;
        let mut normal = |shape: &[usize]| {
            let values = (0..shape.iter().product()).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
            Tensor::from_vec(values, shape, cpu)
        };
        let context = normal(&[size, 3 * (model.context + 1), pixels, pixels])?;
        let goal = normal(&[size, 3, pixels, pixels])?;
        let actions = (0..size * model.horizon * 2).map(|_| rng.random_range(-0.5f32..0.5)).collect();
        Ok(Self {
            context,
            goal,
            distance: Tensor::from_vec(
                (0..size).map(|i| 20.0 * (i as f32 + 0.5) / size as f32).collect::<Vec<_>>(),
                (size, 1),
                cpu,
            )?,
            goal_position: Tensor::from_vec(
                (0..size).flat_map(|i| [20.0 * (i as f32 + 0.5) / size as f32, 0.0]).collect::<Vec<_>>(),
                (size, 2),
                cpu,
            )?,
            actions: Tensor::from_vec(actions, (size, model.horizon, 2), cpu)?,
            action_mask: Tensor::ones(size, candle_core::DType::F32, cpu)?,
            goal_masked: (0..size).map(|i| i % 2 == 0).collect(),
            negative: vec![false; size],
            behind: vec![false; size],
            crossed: vec![false; size],
        })
    }
}

fn io_error(path: &Path, e: impl std::fmt::Display) -> PlannerError {
    PlannerError::Data(format!("{}: {e}", path.display()))
}

impl Dataset {
    /// The trajectories of `splits` (e.g. ["train"]) of every dataset under each of `roots`.
    pub fn open(
        roots: &[impl AsRef<Path>],
        splits: &[&str],
        model: &NomadConfig,
        sample: SampleConfig,
    ) -> Result<Self, PlannerError> {
        for (name, p) in [
            ("goal mask", sample.goal_mask_probability),
            ("behind", sample.behind_probability),
            ("crossing", sample.crossing_probability),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(PlannerError::Data(format!("the {name} probability is {p}, not within 0–1")));
            }
        }
        let mut lists = Vec::new();
        for root in roots {
            let split_dir = root.as_ref().join("data_splits");
            let datasets = std::fs::read_dir(&split_dir).map_err(|e| io_error(&split_dir, e))?;
            for entry in datasets {
                let name = entry.map_err(|e| io_error(&split_dir, e))?.file_name();
                for split in splits {
                    lists.push((root.as_ref().join(&name), split_dir.join(&name).join(split).join("traj_names.txt")));
                }
            }
        }
        let split = splits.join("+");
        let (mut trajectories, mut buildings) = (Vec::new(), Vec::new());
        for (dataset, names) in lists {
            let text = std::fs::read_to_string(&names).map_err(|e| io_error(&names, e))?;
            for name in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
                let dir = dataset.join(name);
                let (data, file) = TrajData::read(&dir)?;
                if data.position.len() != data.yaw.len() {
                    return Err(io_error(&file, "positions and yaws differ in length"));
                }
                trajectories.push(Trajectory { dir, positions: data.position, yaws: data.yaw, neighbours: Vec::new() });
                buildings.push(data.building_seed);
            }
        }
        for (k, trajectory) in trajectories.iter_mut().enumerate() {
            trajectory.neighbours = (0..buildings.len())
                .filter(|&other| other != k && buildings[k].is_some() && buildings[other] == buildings[k])
                .collect();
        }
        let index: Vec<(usize, usize)> = trajectories
            .iter()
            .enumerate()
            .flat_map(|(k, t)| (0..t.positions.len().saturating_sub(1)).map(move |i| (k, i)))
            .collect();
        if index.is_empty() {
            let roots: Vec<String> = roots.iter().map(|r| r.as_ref().display().to_string()).collect();
            return Err(PlannerError::Data(format!(
                "{}: no {split} trajectories of two frames or more",
                roots.join(", ")
            )));
        }
        let mut steps: Vec<f64> = trajectories
            .iter()
            .flat_map(|t| t.positions.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])))
            .collect();
        steps.sort_by(f64::total_cmp);
        let spacing = steps[steps.len() / 2];
        Ok(Self { trajectories, index, spacing, sample, model: model.clone() })
    }

    /// Samples per epoch.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    pub fn trajectories(&self) -> usize {
        self.trajectories.len()
    }

    /// Every usable (trajectory, current frame), as batches draw them.
    pub(crate) fn index(&self) -> &[(usize, usize)] {
        &self.index
    }

    /// Frames in `trajectory`.
    pub(crate) fn frames_in(&self, trajectory: usize) -> usize {
        self.trajectories[trajectory].positions.len()
    }

    /// Frame `frame` of `trajectory` (3 × H × W, ImageNet-normalized).
    pub(crate) fn frame(&self, trajectory: usize, frame: usize) -> Result<Tensor, PlannerError> {
        let path = self.trajectories[trajectory].dir.join(format!("{frame}.jpg"));
        images::to_tensor(&images::load(&path)?, self.model.image_size)
    }

    /// Whether a goal `distance` frames on labels the actions: NoMaD's 3 < d < 20.
    fn teaches_actions(&self, distance: usize) -> bool {
        let s = &self.sample;
        distance > s.min_action_distance && distance < s.max_action_distance
    }

    /// Frame `j`'s position in the robot's frame at `i`, in frames of travel.
    fn local(&self, trajectory: &Trajectory, i: usize, j: usize) -> [f64; 2] {
        self.local_point(trajectory, i, trajectory.positions[j])
    }

    /// `point` (world frame) in the robot's frame at frame `i`, in frames of travel.
    fn local_point(&self, trajectory: &Trajectory, i: usize, point: [f64; 2]) -> [f64; 2] {
        let [x0, y0] = trajectory.positions[i];
        let (sin, cos) = trajectory.yaws[i].sin_cos();
        let [x, y] = point;
        let (dx, dy) = (x - x0, y - y0);
        [(cos * dx + sin * dy) / self.spacing, (-sin * dx + cos * dy) / self.spacing]
    }

    /// The `horizon` positions after frame `i` (the last repeated past the end) in the robot's
    /// frame at `i`, in frames of travel, as normalized deltas.
    fn actions(&self, trajectory: &Trajectory, i: usize) -> Vec<f32> {
        let last = trajectory.positions.len() - 1;
        let mut previous = [0.0f64; 2];
        let mut out = Vec::with_capacity(2 * self.model.horizon);
        for k in 1..=self.model.horizon {
            let local = self.local(trajectory, i, (i + k).min(last));
            for axis in 0..2 {
                let (lo, hi) = (f64::from(self.model.delta_min[axis]), f64::from(self.model.delta_max[axis]));
                out.push((2.0 * (local[axis] - previous[axis] - lo) / (hi - lo) - 1.0) as f32);
            }
            previous = local;
        }
        out
    }

    /// The frames of the other trajectories in the same building taken where `trajectory`
    /// passes over `frames` (within `CROSSING_RADIUS_M` of its nearest frame there, facing the
    /// same way within `CROSSING_YAW`, beside it rather than before the first or past the
    /// last): each (other, its frame) with the nearest of `frames`.
    pub(crate) fn crossings(
        &self,
        trajectory: usize,
        frames: std::ops::RangeInclusive<usize>,
    ) -> Vec<((usize, usize), usize)> {
        let own = &self.trajectories[trajectory];
        let mut found = Vec::new();
        for &other in &own.neighbours {
            let theirs = &self.trajectories[other];
            for (j, (&q, &yaw)) in theirs.positions.iter().zip(&theirs.yaws).enumerate() {
                let away = |k: &usize| (own.positions[*k][0] - q[0]).hypot(own.positions[*k][1] - q[1]);
                let Some(k) = frames.clone().min_by(|a, b| away(a).total_cmp(&away(b))) else { continue };
                let turn =
                    (yaw - own.yaws[k] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
                // Along the heading at k, in frames: within half a frame of it.
                let along = self.local_point(own, k, q)[0];
                if away(&k) < CROSSING_RADIUS_M && turn.abs() < CROSSING_YAW && along.abs() <= 0.5 + 1e-9 {
                    found.push(((other, j), k));
                }
            }
        }
        found
    }

    /// A crossed goal for `frame` of `trajectory`, drawn uniformly among the crossings within
    /// `max_distance` frames ahead, labelled with the frames until the robot passes there.
    fn crossed_goal(&self, trajectory: usize, frame: usize, rng: &mut impl Rng) -> Option<((usize, usize), usize)> {
        let reach = self.sample.max_distance.min(self.frames_in(trajectory) - 1 - frame);
        let found = self.crossings(trajectory, frame..=frame + reach);
        (!found.is_empty()).then(|| {
            let (goal, k) = found[rng.random_range(0..found.len())];
            (goal, k - frame)
        })
    }

    /// A batch of `size` samples drawn uniformly over (trajectory, frame).
    pub fn batch(&self, size: usize, rng: &mut impl Rng) -> Result<Batch, PlannerError> {
        let s = &self.sample;
        let draws: Vec<Draw> = (0..size)
            .map(|_| {
                let (trajectory, frame) = self.index[rng.random_range(0..self.index.len())];
                // Drawn only where asked for, so NoMaD's sampling keeps its random stream.
                if s.behind_probability > 0.0 && frame > 0 && rng.random_bool(s.behind_probability) {
                    let goal = frame - rng.random_range(1..=s.max_distance.min(frame));
                    let masked = rng.random_bool(s.goal_mask_probability);
                    let goal = (trajectory, goal);
                    return Draw {
                        trajectory,
                        frame,
                        goal,
                        distance: s.max_distance,
                        action: false,
                        masked,
                        negative: false,
                        behind: true,
                        crossed: false,
                    };
                }
                if s.crossing_probability > 0.0
                    && rng.random_bool(s.crossing_probability)
                    && let Some((goal, distance)) = self.crossed_goal(trajectory, frame, rng)
                {
                    return Draw {
                        trajectory,
                        frame,
                        goal,
                        distance,
                        action: self.teaches_actions(distance),
                        masked: rng.random_bool(s.goal_mask_probability),
                        negative: false,
                        behind: false,
                        crossed: true,
                    };
                }
                let reach = s.max_distance.min(self.trajectories[trajectory].positions.len() - 1 - frame);
                // One extra category beyond 0..=reach stands for a negative (NoMaD's negative mining).
                let offset = rng.random_range(0..=reach + 1);
                let negative = offset == reach + 1 && self.trajectories.len() > 1;
                let (goal, distance) = if negative {
                    let other = (trajectory + rng.random_range(1..self.trajectories.len())) % self.trajectories.len();
                    ((other, rng.random_range(0..self.trajectories[other].positions.len())), s.max_distance)
                } else {
                    let offset = offset.min(reach);
                    ((trajectory, frame + offset), offset)
                };
                let action = !negative && self.teaches_actions(distance);
                let masked = rng.random_bool(s.goal_mask_probability);
                Draw { trajectory, frame, goal, distance, action, masked, negative, behind: false, crossed: false }
            })
            .collect();
        let loaded: Vec<(Tensor, Tensor)> = draws
            .par_iter()
            .map(|d| {
                let frames = context_frames(d.frame, self.model.context)
                    .map(|f| self.frame(d.trajectory, f))
                    .collect::<Result<Vec<_>, _>>()?;
                Ok((Tensor::cat(&frames, 0)?, self.frame(d.goal.0, d.goal.1)?))
            })
            .collect::<Result<_, PlannerError>>()?;
        let (contexts, goals): (Vec<Tensor>, Vec<Tensor>) = loaded.into_iter().unzip();
        let actions: Vec<f32> =
            draws.iter().flat_map(|d| self.actions(&self.trajectories[d.trajectory], d.frame)).collect();
        let goal_positions: Vec<f32> = draws
            .iter()
            .flat_map(|d| {
                let goal = self.trajectories[d.goal.0].positions[d.goal.1];
                let local = if d.negative {
                    [0.0; 2]
                } else {
                    self.local_point(&self.trajectories[d.trajectory], d.frame, goal)
                };
                local.map(|v| v as f32)
            })
            .collect();
        let cpu = &Device::Cpu;
        Ok(Batch {
            context: Tensor::stack(&contexts, 0)?,
            goal: Tensor::stack(&goals, 0)?,
            distance: Tensor::from_vec(draws.iter().map(|d| d.distance as f32).collect::<Vec<_>>(), (size, 1), cpu)?,
            goal_position: Tensor::from_vec(goal_positions, (size, 2), cpu)?,
            actions: Tensor::from_vec(actions, (size, self.model.horizon, 2), cpu)?,
            action_mask: Tensor::from_vec(
                draws.iter().map(|d| f32::from(u8::from(d.action))).collect::<Vec<_>>(),
                size,
                cpu,
            )?,
            goal_masked: draws.iter().map(|d| d.masked).collect(),
            negative: draws.iter().map(|d| d.negative).collect(),
            behind: draws.iter().map(|d| d.behind).collect(),
            crossed: draws.iter().map(|d| d.crossed).collect(),
        })
    }
}

/// The frames of the context at `frame`, oldest first. Before the trajectory's first frame it
/// repeats the first, as for a robot that stood there: NoMaD's loader starts sampling after a
/// full context instead, but its deployment starts from a context of one standing frame
/// repeated, which a planner trained that way has never seen.
pub(crate) fn context_frames(frame: usize, context: usize) -> impl Iterator<Item = usize> {
    (0..=context).map(move |k| (frame + k).saturating_sub(context))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn a_context_before_the_start_repeats_the_first_frame() {
        assert_eq!(context_frames(7, 4).collect::<Vec<_>>(), vec![3, 4, 5, 6, 7]);
        assert_eq!(context_frames(2, 4).collect::<Vec<_>>(), vec![0, 0, 0, 1, 2]);
    }

    /// Two straight trajectories walked along +x at 0.125 m a frame, in NoMaD's layout.
    pub(crate) fn dataset(dir: &Path) {
        for (t, yaw) in [(0, 0.0f64), (1, std::f64::consts::FRAC_PI_2)] {
            let traj = dir.join("sim").join(format!("t{t}"));
            std::fs::create_dir_all(&traj).unwrap();
            let n = 30;
            let (dx, dy) = (0.125 * yaw.cos(), 0.125 * yaw.sin());
            let position: Vec<[f64; 2]> = (0..n).map(|i| [i as f64 * dx, i as f64 * dy]).collect();
            let json = serde_json::json!({ "position": position, "yaw": vec![yaw; n] });
            std::fs::write(traj.join("traj_data.json"), json.to_string()).unwrap();
            for i in 0..n {
                image::RgbImage::from_pixel(16, 16, image::Rgb([i as u8 * 8, t as u8 * 200, 50]))
                    .save(traj.join(format!("{i}.jpg")))
                    .unwrap();
            }
        }
        for split in ["train", "test"] {
            let d = dir.join("data_splits").join("sim").join(split);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("traj_names.txt"), "t0\nt1\n").unwrap();
        }
    }

    /// One of the authors' datasets: numbered frames and the `traj_data.pkl` Python wrote
    /// (three frames, tests/fixtures/traj_data), no `traj_data.json`.
    #[test]
    fn a_dataset_in_nomads_own_layout_reads_its_pickled_poses() {
        let dir = std::env::temp_dir().join(format!("quadnav-nomad-layout-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let traj = dir.join("go_stanford").join("walk_a");
        std::fs::create_dir_all(&traj).unwrap();
        let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/traj_data/protocol4.pkl");
        std::fs::copy(&fixture, traj.join("traj_data.pkl")).unwrap();
        for i in 0..3u8 {
            image::RgbImage::from_pixel(16, 16, image::Rgb([i * 60, 10, 200]))
                .save(traj.join(format!("{i}.jpg")))
                .unwrap();
        }
        let split = dir.join("data_splits/go_stanford/train");
        std::fs::create_dir_all(&split).unwrap();
        std::fs::write(split.join("traj_names.txt"), "walk_a\n").unwrap();
        let model = NomadConfig { image_size: 16, ..NomadConfig::default() };
        let data = Dataset::open(&[&dir], &["train"], &model, SampleConfig::default()).unwrap();
        assert_eq!((data.trajectories(), data.len()), (1, 2));
        // Steps of 0.125 m and 0.177 m: the median is the upper one.
        assert!((data.spacing - 0.125f64.hypot(0.125)).abs() < 1e-9, "{}", data.spacing);
        let batch = data.batch(4, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3)).unwrap();
        assert_eq!(batch.context.dims(), &[4, 3 * (model.context + 1), 16, 16]);
        // A trajectory with neither file is refused by name.
        std::fs::remove_file(traj.join("traj_data.pkl")).unwrap();
        let refused = Dataset::open(&[&dir], &["train"], &model, SampleConfig::default()).err().unwrap().to_string();
        assert!(refused.ends_with("walk_a: no traj_data.json or traj_data.pkl"), "{refused}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn batches_follow_nomads_sampling() {
        let dir = std::env::temp_dir().join(format!("quadnav-data-{}", std::process::id()));
        dataset(&dir);
        let model = NomadConfig { image_size: 16, ..NomadConfig::default() };
        let data = Dataset::open(&[&dir], &["train"], &model, SampleConfig::default()).unwrap();
        assert!((data.spacing - 0.125).abs() < 1e-9);
        assert_eq!(data.len(), 2 * (30 - 1));
        let batch = data.batch(64, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1)).unwrap();
        assert_eq!(batch.context.dims(), &[64, 12, 16, 16]);
        assert_eq!(batch.goal.dims(), &[64, 3, 16, 16]);
        let (distance, mask, positions) = labels(&batch);
        for i in 0..64 {
            assert!((0.0..=20.0).contains(&distance[i]));
            if batch.negative[i] {
                assert_eq!((distance[i], mask[i]), (20.0, 0.0));
            } else {
                assert_eq!(mask[i] > 0.5, distance[i] > 3.0 && distance[i] < 20.0, "sample {i}");
            }
        }
        assert!(batch.negative.iter().any(|&n| n) && batch.goal_masked.iter().any(|&m| m));
        assert!(!batch.behind.iter().any(|&b| b));
        // Walking straight ahead, a goal d frames on is d frames ahead of the robot.
        for (i, position) in positions.iter().enumerate() {
            let expected = if batch.negative[i] { [0.0, 0.0] } else { [distance[i], 0.0] };
            assert!((position[0] - expected[0]).abs() < 1e-4 && position[1].abs() < 1e-4, "sample {i}: {position:?}");
        }
        // Walking straight ahead one frame at a time, whichever way the trajectory faces: every
        // delta is (1, 0) frames except past the end, where positions repeat (delta 0).
        let forward = [2.0 * (1.0 + 2.5) / 7.5 - 1.0, 0.0];
        let still = [2.0 * 2.5 / 7.5 - 1.0, 0.0];
        for sample in batch.actions.to_vec3::<f32>().unwrap() {
            for delta in sample {
                let close = |e: [f64; 2]| {
                    (f64::from(delta[0]) - e[0]).abs() < 1e-5 && (f64::from(delta[1]) - e[1]).abs() < 1e-5
                };
                assert!(close(forward) || close(still), "{delta:?}");
            }
        }
        // Goals behind: labelled as far as a negative, no actions, but their position is known.
        let sample = SampleConfig { behind_probability: 1.0, ..SampleConfig::default() };
        let behind = Dataset::open(&[&dir], &["train"], &model, sample).unwrap();
        let batch = behind.batch(32, &mut rand_chacha::ChaCha8Rng::seed_from_u64(2)).unwrap();
        let (distance, mask, positions) = labels(&batch);
        // Walking straight ahead, a goal k frames behind is at (−k, 0); only a draw at the first
        // frame, which has nothing behind it, is drawn as NoMaD draws.
        let behind: Vec<usize> = (0..32).filter(|&i| positions[i][0] <= -1.0).collect();
        assert!(behind.len() >= 28, "{} of 32 behind", behind.len());
        for i in behind {
            assert!(batch.behind[i] && !batch.negative[i] && mask[i] == 0.0 && distance[i] == 20.0, "sample {i}");
            assert!(positions[i][0] >= -20.0 && positions[i][1].abs() < 1e-4, "sample {i}");
        }
        std::fs::remove_dir_all(&dir).ok();
        let missing = Dataset::open(&[&dir], &["train"], &model, SampleConfig::default());
        assert!(matches!(missing, Err(PlannerError::Data(_))));
    }

    #[test]
    fn folders_read_together_and_a_walk_of_mismatched_lengths_is_refused() {
        let base = std::env::temp_dir().join(format!("quadnav-folders-{}", std::process::id()));
        let (first, second) = (base.join("first"), base.join("second"));
        dataset(&first);
        dataset(&second);
        let model = NomadConfig { image_size: 16, ..NomadConfig::default() };
        let both = Dataset::open(&[&first, &second], &["train"], &model, SampleConfig::default()).unwrap();
        assert_eq!((both.trajectories(), both.len()), (4, 4 * 29));
        let short = second.join("sim").join("t0").join("traj_data.json");
        std::fs::write(&short, r#"{"position": [[0, 0], [1, 0]], "yaw": [0]}"#).unwrap();
        assert!(matches!(
            Dataset::open(&[&second], &["train"], &model, SampleConfig::default()),
            Err(PlannerError::Data(_))
        ));
        std::fs::remove_dir_all(&base).ok();
    }

    /// A batch's distance labels, action mask and goal positions.
    fn labels(batch: &Batch) -> (Vec<f32>, Vec<f32>, Vec<Vec<f32>>) {
        (
            batch.distance.flatten_all().unwrap().to_vec1().unwrap(),
            batch.action_mask.to_vec1().unwrap(),
            batch.goal_position.to_vec2().unwrap(),
        )
    }

    #[test]
    fn crossed_goals_come_from_walks_of_the_same_building_where_this_one_passes() {
        // Along +x at 0.125 m a frame: t0 and t1 (0.1 m to its left, 5 frames further on) in
        // building 0, t2 on t0's very path in building 1, t3 on t1's path facing the other way.
        let dir = std::env::temp_dir().join(format!("quadnav-crossed-{}", std::process::id()));
        let walks =
            [(0, 0.0, 0.0, 0.0), (0, 0.625, 0.1, 0.0), (1, 0.0, 0.0, 0.0), (0, 0.625, 0.1, std::f64::consts::PI)];
        for (t, (building, x0, y, yaw)) in walks.into_iter().enumerate() {
            let traj = dir.join("sim").join(format!("t{t}"));
            std::fs::create_dir_all(&traj).unwrap();
            let n = 30;
            let position: Vec<[f64; 2]> = (0..n).map(|i| [x0 + 0.125 * i as f64, y]).collect();
            let json = serde_json::json!({ "position": position, "yaw": vec![yaw; n], "building_seed": building });
            std::fs::write(traj.join("traj_data.json"), json.to_string()).unwrap();
            for i in 0..n {
                image::RgbImage::new(16, 16).save(traj.join(format!("{i}.jpg"))).unwrap();
            }
        }
        let split = dir.join("data_splits").join("sim").join("train");
        std::fs::create_dir_all(&split).unwrap();
        std::fs::write(split.join("traj_names.txt"), "t0\nt1\nt2\nt3\n").unwrap();
        let model = NomadConfig { image_size: 16, ..NomadConfig::default() };
        let sample = SampleConfig { crossing_probability: 1.0, ..SampleConfig::default() };
        let data = Dataset::open(&[&dir], &["train"], &model, sample).unwrap();
        let batch = data.batch(128, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3)).unwrap();
        let (distance, mask, positions) = labels(&batch);
        let crossed: Vec<usize> = (0..128).filter(|&i| batch.crossed[i]).collect();
        // t3 (reversed) and t2 (alone in its building) have nothing to cross: only t0's and
        // t1's draws can be crossed, and most of theirs are.
        assert!(crossed.len() >= 40, "{} of 128 crossed", crossed.len());
        for i in crossed {
            // The goal is t1's frame seen from t0 (0.8 frames to the left) or t0's from t1
            // (to the right), never t2's (on t0's path) or t3's (facing away), and its label is
            // the frames until the robot is nearest it.
            assert!((positions[i][1].abs() - 0.8).abs() < 1e-4, "sample {i}: {:?}", positions[i]);
            assert!((positions[i][0] - distance[i]).abs() <= 0.5 + 1e-4, "sample {i}: {:?}", positions[i]);
            assert!(!batch.negative[i] && !batch.behind[i] && (0.0..=20.0).contains(&distance[i]));
            assert_eq!(mask[i] > 0.5, distance[i] > 3.0 && distance[i] < 20.0, "sample {i}");
        }
        let bad = SampleConfig { crossing_probability: 1.5, ..SampleConfig::default() };
        assert!(matches!(Dataset::open(&[&dir], &["train"], &model, bad), Err(PlannerError::Data(_))));
        std::fs::remove_dir_all(&dir).ok();
    }
}
