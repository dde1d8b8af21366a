//! Terrains for quadnav: tiles ([`tile`]), the MJCF that holds one ([`mjcf`]) and the
//! game-inspired curriculum over 10 difficulty levels × 20 columns (paper §4.2.2, docs/design.md §4).

pub mod mjcf;
pub mod tile;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
pub use tile::{TerrainKind, Tile};

/// Walking farther than this in an episode promotes a robot one level (half a tile: it reached
/// the tile's edge from the centre).
pub const PROMOTION_DISTANCE: f64 = 4.0;

/// Which terrain a robot stands on: a kind at a difficulty. Parsed from names such as `flat`,
/// `stairs_up`, `boxes:0.5`, a height in metres for stairs and boxes (`stairs_up:0.20m`, within
/// [`HEIGHT_RANGE_M`]), or the evaluation variants `stairs_eval` and `boxes_eval`, harder than
/// the curriculum's top level (the paper evaluates on higher steps and boxes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TerrainSpec {
    pub kind: TerrainKind,
    pub difficulty: f64,
}

/// Difficulty of the evaluation stairs: 0.26 m steps (the top training level has 0.23 m).
pub const STAIRS_EVAL_DIFFICULTY: f64 = (0.26 - 0.05) / 0.18;
/// Difficulty of the evaluation boxes: 0.30 m obstacles (the top training level has 0.25 m).
pub const BOXES_EVAL_DIFFICULTY: f64 = (0.30 - 0.05) / 0.2;

/// The step and obstacle heights a terrain name may give in metres: the lowest level's up to
/// well beyond the evaluation's (0.26 m steps, 0.30 m boxes).
pub const HEIGHT_RANGE_M: std::ops::RangeInclusive<f64> = 0.05..=0.35;

/// A terrain name that does not parse: the message says whether the name or its difficulty is
/// wrong.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UnknownTerrain(pub String);

impl std::str::FromStr for TerrainSpec {
    type Err = UnknownTerrain;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let unknown = || {
            UnknownTerrain(format!(
                "unknown terrain '{s}': expected flat, slope_up, slope_down, rough, stairs_up, stairs_down, boxes \
                 (optionally :DIFFICULTY in [0, 1], or :HEIGHTm for stairs and boxes), stairs_eval or boxes_eval"
            ))
        };
        match s {
            "stairs_eval" => {
                return Ok(Self { kind: TerrainKind::StairsUp, difficulty: STAIRS_EVAL_DIFFICULTY });
            }
            "stairs_down_eval" => {
                return Ok(Self { kind: TerrainKind::StairsDown, difficulty: STAIRS_EVAL_DIFFICULTY });
            }
            "boxes_eval" => {
                return Ok(Self { kind: TerrainKind::Boxes, difficulty: BOXES_EVAL_DIFFICULTY });
            }
            _ => {}
        }
        let (name, difficulty) = s.split_once(':').unwrap_or((s, "1"));
        let kind = TerrainKind::ALL.into_iter().find(|k| k.name() == name).ok_or_else(unknown)?;
        if let Some(metres) = difficulty.strip_suffix('m') {
            let (low, high) = (HEIGHT_RANGE_M.start(), HEIGHT_RANGE_M.end());
            let height = metres.parse::<f64>().ok().filter(|h| HEIGHT_RANGE_M.contains(h)).ok_or_else(|| {
                UnknownTerrain(format!("terrain '{s}': the height after ':' must be between {low} and {high} m"))
            })?;
            let difficulty = tile::difficulty_for_height(kind, height).ok_or_else(|| {
                UnknownTerrain(format!("terrain '{s}': only stairs and boxes take a height in metres"))
            })?;
            return Ok(Self { kind, difficulty });
        }
        match difficulty.parse::<f64>() {
            Ok(difficulty) if (0.0..=1.0).contains(&difficulty) => Ok(Self { kind, difficulty }),
            _ => Err(UnknownTerrain(format!(
                "terrain '{s}': the difficulty after ':' must be a number in [0, 1], not '{difficulty}'"
            ))),
        }
    }
}

/// How the curriculum's columns are shared among the four terrain types (paper Fig. 2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurriculumConfig {
    pub levels: usize,
    pub columns: usize,
    /// Relative shares of stairs (up and down alternate), boxes, rough and slopes (up and down
    /// alternate).
    pub stairs: f64,
    pub boxes: f64,
    pub rough: f64,
    pub slopes: f64,
    /// New robots start on a level drawn from 0..=max_initial_level.
    pub max_initial_level: usize,
    /// Which distances promote and demote (see [`Progress`]).
    #[serde(default)]
    pub progress: Progress,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            levels: 10,
            columns: 20,
            stairs: 1.0,
            boxes: 1.0,
            rough: 1.0,
            slopes: 1.0,
            max_initial_level: 0,
            progress: Progress::End,
        }
    }
}

/// How an episode's walk is judged for promotion (more than [`PROMOTION_DISTANCE`]) and
/// demotion (less than half the commanded path).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Progress {
    /// The distance from the start at the episode's end, for both (legged_gym's rule). Commands
    /// change direction every 10 s, so a robot that walked well out and back is demoted.
    #[default]
    End,
    /// Promotion on the farthest the robot got from its start (it reached the tile's edge),
    /// demotion on its path over the ground (a robot trotting in place at a riser is demoted,
    /// one that followed a command out and back is not).
    Farthest,
}

/// The distances of one episode that the curriculum reads, m.
#[derive(Clone, Copy, Debug, Default)]
pub struct Walk {
    /// From the start to where the episode ended.
    pub end: f64,
    /// The farthest from the start the base got.
    pub farthest: f64,
    /// The base's path over the ground.
    pub path: f64,
    /// ∫ |v_cmd,xy| dt.
    pub commanded: f64,
}

/// The grid of tiles: level `l` (difficulty l / (levels - 1)) by column (terrain type).
pub struct Curriculum {
    pub config: CurriculumConfig,
    column_kinds: Vec<TerrainKind>,
    tiles: Vec<Tile>,
}

impl Curriculum {
    pub fn new(config: CurriculumConfig, seed: u64) -> Self {
        let column_kinds = column_kinds(&config);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut tiles = Vec::with_capacity(config.levels * config.columns);
        for level in 0..config.levels {
            let d = level as f64 / (config.levels.max(2) - 1) as f64;
            for &kind in &column_kinds {
                tiles.push(Tile::generate(kind, d, &mut rng));
            }
        }
        Self { config, column_kinds, tiles }
    }

    pub fn tile(&self, level: usize, column: usize) -> &Tile {
        &self.tiles[level * self.config.columns + column]
    }

    pub fn column_kind(&self, column: usize) -> TerrainKind {
        self.column_kinds[column]
    }

    pub fn initial_level(&self, rng: &mut impl Rng) -> usize {
        rng.random_range(0..=self.config.max_initial_level.min(self.config.levels - 1))
    }

    /// The level after an episode: up one when the robot walked more than
    /// [`PROMOTION_DISTANCE`] (past the top: a random level, so robots keep visiting all of
    /// them), down one when it walked less than half of what its commands asked for, both as
    /// the config's [`Progress`] measures them.
    pub fn next_level(&self, level: usize, walk: Walk, rng: &mut impl Rng) -> usize {
        let (out, along) = match self.config.progress {
            Progress::End => (walk.end, walk.end),
            Progress::Farthest => (walk.farthest, walk.path),
        };
        let commanded = walk.commanded;
        if out > PROMOTION_DISTANCE {
            if level + 1 >= self.config.levels { rng.random_range(0..self.config.levels) } else { level + 1 }
        } else if along < 0.5 * commanded {
            level.saturating_sub(1)
        } else {
            level
        }
    }
}

/// Columns per type in proportion to the shares (largest remainders), then interleaved so that
/// neighbouring columns differ.
fn column_kinds(config: &CurriculumConfig) -> Vec<TerrainKind> {
    let shares = [config.stairs, config.boxes, config.rough, config.slopes];
    let total: f64 = shares.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let exact: Vec<f64> = shares.iter().map(|s| s / total * config.columns as f64).collect();
    let mut counts: Vec<usize> = exact.iter().map(|e| e.floor() as usize).collect();
    let mut order: Vec<usize> = (0..4).collect();
    order.sort_by(|&a, &b| (exact[b] - exact[b].floor()).total_cmp(&(exact[a] - exact[a].floor())));
    for &i in order.iter().cycle().take(config.columns - counts.iter().sum::<usize>()) {
        counts[i] += 1;
    }
    let mut kinds = Vec::with_capacity(config.columns);
    let mut used = [0usize; 4];
    while kinds.len() < config.columns {
        for t in 0..4 {
            if used[t] < counts[t] {
                let alternate = used[t] % 2 == 1;
                kinds.push(match (t, alternate) {
                    (0, false) => TerrainKind::StairsUp,
                    (0, true) => TerrainKind::StairsDown,
                    (1, _) => TerrainKind::Boxes,
                    (2, _) => TerrainKind::Rough,
                    (_, false) => TerrainKind::SlopeUp,
                    (_, true) => TerrainKind::SlopeDown,
                });
                used[t] += 1;
            }
        }
    }
    kinds
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_hundred_tiles_with_the_four_types_sharing_the_columns() {
        let c = Curriculum::new(CurriculumConfig::default(), 1);
        assert_eq!(c.tiles.len(), 200);
        let count = |k: TerrainKind| (0..20).filter(|&col| c.column_kind(col) == k).count();
        assert_eq!(count(TerrainKind::StairsUp) + count(TerrainKind::StairsDown), 5);
        assert_eq!(count(TerrainKind::Boxes), 5);
        assert_eq!(count(TerrainKind::Rough), 5);
        assert_eq!(count(TerrainKind::SlopeUp) + count(TerrainKind::SlopeDown), 5);
        assert_eq!(c.tile(0, 0).difficulty, 0.0);
        assert_eq!(c.tile(9, 0).difficulty, 1.0);
    }

    #[test]
    fn promotion_and_demotion() {
        let c = Curriculum::new(CurriculumConfig::default(), 1);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let at_end = |end: f64, commanded: f64| Walk { end, farthest: end, path: end, commanded };
        assert_eq!(c.next_level(3, at_end(4.5, 10.0), &mut rng), 4, "walked past the tile edge");
        assert_eq!(c.next_level(3, at_end(3.0, 10.0), &mut rng), 2, "less than half of the commanded 10 m");
        assert_eq!(c.next_level(0, at_end(1.0, 10.0), &mut rng), 0, "level 0 is the floor");
        assert_eq!(
            c.next_level(3, at_end(3.9, 6.0), &mut rng),
            3,
            "between half the command and the promotion distance"
        );
        // Out to the tile's edge and back along a 9 m path: the end rule demotes, the farthest rule promotes.
        let out_and_back = Walk { end: 0.5, farthest: 4.5, path: 9.0, commanded: 10.0 };
        assert_eq!(c.next_level(3, out_and_back, &mut rng), 2);
        let farthest = Curriculum::new(CurriculumConfig { progress: Progress::Farthest, ..c.config.clone() }, 1);
        assert_eq!(farthest.next_level(3, out_and_back, &mut rng), 4);
        // Trotting in place at a riser: 1 m of path where 10 m were asked for.
        let in_place = Walk { end: 0.3, farthest: 0.6, path: 1.0, commanded: 10.0 };
        assert_eq!(farthest.next_level(3, in_place, &mut rng), 2);
        assert_eq!(farthest.next_level(3, Walk { path: 6.0, ..in_place }, &mut rng), 3);
        let past_top: Vec<usize> = (0..50).map(|_| c.next_level(9, at_end(5.0, 10.0), &mut rng)).collect();
        assert!(past_top.iter().all(|&l| l < 10) && past_top.iter().any(|&l| l < 9));
    }

    #[test]
    fn terrain_names_parse_and_evaluation_variants_are_harder_than_training() {
        let s: TerrainSpec = "stairs_eval".parse().unwrap();
        assert!(tile::step_height(s.difficulty) > tile::step_height(1.0));
        let b: TerrainSpec = "boxes_eval".parse().unwrap();
        assert!(tile::obstacle_height(b.difficulty) > tile::obstacle_height(1.0));
        assert_eq!("rough:0.5".parse::<TerrainSpec>().unwrap().difficulty, 0.5);
        assert!("lava".parse::<TerrainSpec>().is_err());
        assert!("rough:7".parse::<TerrainSpec>().is_err());
    }

    #[test]
    fn stairs_and_boxes_take_their_height_in_metres() {
        let height = |name: &str| {
            let spec: TerrainSpec = name.parse().unwrap();
            match spec.kind {
                TerrainKind::Boxes => tile::obstacle_height(spec.difficulty),
                _ => tile::step_height(spec.difficulty),
            }
        };
        for (name, metres) in [("stairs_up:0.26m", 0.26), ("stairs_down:0.05m", 0.05), ("boxes:0.3m", 0.3)] {
            assert!((height(name) - metres).abs() < 1e-12, "{name}: {}", height(name));
        }
        // The evaluation stairs are the 0.26 m steps.
        let eval: TerrainSpec = "stairs_eval".parse().unwrap();
        assert!((eval.difficulty - "stairs_up:0.26m".parse::<TerrainSpec>().unwrap().difficulty).abs() < 1e-12);
        for bad in ["stairs_up:0.5m", "stairs_up:0.01m", "boxes:m", "rough:0.2m", "slope_up:0.1m"] {
            assert!(bad.parse::<TerrainSpec>().is_err(), "{bad} parsed");
        }
    }
}
