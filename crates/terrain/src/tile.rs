//! One 8 × 8 m terrain tile as a height grid, and its generators.
//!
//! Every tile is centred on the origin with a flat platform of [`PLATFORM_HALF_WIDTH`] around
//! the centre, where the robot starts, and its border ring at height 0, where it meets the flat
//! frame around it (see [`crate::mjcf`]). Up and down are as the robot sees them walking out
//! from the centre: on `StairsUp` it climbs, so the centre is the lowest point.
//!
//! Difficulty d in [0, 1] sets the parameters (legged_gym's mapping):
//! - slopes: gradient 0.4 d (rise over run);
//! - stairs: steps 0.31 m deep and 0.05 + 0.18 d m high;
//! - boxes: 20 boxes 0.4–1.2 m wide, heights ± (0.05 + 0.2 d) m and half that;
//! - rough: uniform noise on a 0.2 m grid, peak to peak 0.02 + 0.08 d m, bilinearly
//!   interpolated.
//!
//! Difficulties above 1 extrapolate the same mapping; the evaluation variants use them.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// Side of a tile, metres.
pub const TILE_SIZE: f64 = 8.0;
/// Grid spacing, metres (stairs 0.31 m deep need at least this).
pub const RESOLUTION: f64 = 0.1;
/// Grid points per side.
pub const SAMPLES: usize = 81;
/// Half width of the flat square at the centre where robots start.
pub const PLATFORM_HALF_WIDTH: f64 = 1.0;

pub const STEP_DEPTH: f64 = 0.31;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerrainKind {
    Flat,
    SlopeUp,
    SlopeDown,
    Rough,
    StairsUp,
    StairsDown,
    Boxes,
}

impl TerrainKind {
    pub const ALL: [TerrainKind; 7] =
        [Self::Flat, Self::SlopeUp, Self::SlopeDown, Self::Rough, Self::StairsUp, Self::StairsDown, Self::Boxes];

    pub fn name(self) -> &'static str {
        match self {
            Self::Flat => "flat",
            Self::SlopeUp => "slope_up",
            Self::SlopeDown => "slope_down",
            Self::Rough => "rough",
            Self::StairsUp => "stairs_up",
            Self::StairsDown => "stairs_down",
            Self::Boxes => "boxes",
        }
    }
}

pub fn slope_gradient(d: f64) -> f64 {
    0.4 * d
}

pub fn step_height(d: f64) -> f64 {
    0.05 + 0.18 * d
}

pub fn obstacle_height(d: f64) -> f64 {
    0.05 + 0.2 * d
}

/// The difficulty whose steps (stairs) or obstacles (boxes) are `metres` high; none for the kinds
/// whose difficulty is not a height. Above 1 lies beyond the curriculum's top level.
pub fn difficulty_for_height(kind: TerrainKind, metres: f64) -> Option<f64> {
    match kind {
        TerrainKind::StairsUp | TerrainKind::StairsDown => {
            Some((metres - step_height(0.0)) / (step_height(1.0) - step_height(0.0)))
        }
        TerrainKind::Boxes => Some((metres - obstacle_height(0.0)) / (obstacle_height(1.0) - obstacle_height(0.0))),
        _ => None,
    }
}

pub fn rough_amplitude(d: f64) -> f64 {
    0.02 + 0.08 * d
}

/// A tile's heights on a [`SAMPLES`]² grid, row-major with rows along y from -4 m and columns
/// along x from -4 m (MuJoCo's heightfield order).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tile {
    pub kind: TerrainKind,
    pub difficulty: f64,
    pub heights: Vec<f64>,
}

fn coordinate(index: usize) -> f64 {
    index as f64 * RESOLUTION - TILE_SIZE / 2.0
}

impl Tile {
    pub fn generate(kind: TerrainKind, difficulty: f64, rng: &mut impl Rng) -> Self {
        let d = difficulty.max(0.0);
        let half = TILE_SIZE / 2.0;
        // Distance outward from the platform's edge, along the square rings of a pyramid.
        let ring = |x: f64, y: f64| (half - x.abs().max(y.abs()).max(PLATFORM_HALF_WIDTH)).max(0.0);
        let mut heights = vec![0.0; SAMPLES * SAMPLES];
        let grid = |f: &mut dyn FnMut(f64, f64) -> f64, heights: &mut Vec<f64>| {
            for row in 0..SAMPLES {
                for col in 0..SAMPLES {
                    heights[row * SAMPLES + col] = f(coordinate(col), coordinate(row));
                }
            }
        };
        match kind {
            TerrainKind::Flat => {}
            TerrainKind::SlopeUp | TerrainKind::SlopeDown => {
                let sign = if kind == TerrainKind::SlopeDown { 1.0 } else { -1.0 };
                let g = slope_gradient(d);
                grid(&mut |x, y| sign * g * ring(x, y), &mut heights);
            }
            TerrainKind::StairsUp | TerrainKind::StairsDown => {
                let sign = if kind == TerrainKind::StairsDown { 1.0 } else { -1.0 };
                let h = step_height(d);
                // The outermost step starts a little inside the border so the border ring stays at 0.
                grid(
                    &mut |x, y| sign * h * ((ring(x, y) - 0.5 * RESOLUTION) / STEP_DEPTH).ceil().max(0.0),
                    &mut heights,
                );
            }
            TerrainKind::Rough => {
                let a = rough_amplitude(d);
                let coarse = 0.2;
                let n = (TILE_SIZE / coarse).round() as usize + 1;
                let noise: Vec<f64> = (0..n * n).map(|_| rng.random_range(-a / 2.0..=a / 2.0)).collect();
                grid(
                    &mut |x, y| {
                        let (u, v) = ((x + half) / coarse, (y + half) / coarse);
                        let (i, j) = ((u.floor() as usize).min(n - 2), (v.floor() as usize).min(n - 2));
                        let (fu, fv) = (u - i as f64, v - j as f64);
                        let at = |i: usize, j: usize| noise[j * n + i];
                        (1.0 - fv) * ((1.0 - fu) * at(i, j) + fu * at(i + 1, j))
                            + fv * ((1.0 - fu) * at(i, j + 1) + fu * at(i + 1, j + 1))
                    },
                    &mut heights,
                );
            }
            TerrainKind::Boxes => {
                let h = obstacle_height(d);
                for _ in 0..20 {
                    let (w, l) = (rng.random_range(0.4..1.2), rng.random_range(0.4..1.2));
                    let (cx, cy) = (rng.random_range(-half..half), rng.random_range(-half..half));
                    let height = h * [-1.0, -0.5, 0.5, 1.0][rng.random_range(0..4)];
                    for row in 0..SAMPLES {
                        for col in 0..SAMPLES {
                            let (x, y) = (coordinate(col), coordinate(row));
                            let on_platform = x.abs().max(y.abs()) <= PLATFORM_HALF_WIDTH;
                            if !on_platform && (x - cx).abs() <= w / 2.0 && (y - cy).abs() <= l / 2.0 {
                                heights[row * SAMPLES + col] = height;
                            }
                        }
                    }
                }
            }
        }
        // The border ring meets the frame around the tile at height 0.
        for i in 0..SAMPLES {
            for idx in [i, (SAMPLES - 1) * SAMPLES + i, i * SAMPLES, i * SAMPLES + SAMPLES - 1] {
                heights[idx] = 0.0;
            }
        }
        Self { kind, difficulty, heights }
    }

    /// Terrain height at (x, y), bilinear between grid points; 0 outside the tile (the frame).
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let half = TILE_SIZE / 2.0;
        if x.abs() >= half || y.abs() >= half {
            return 0.0;
        }
        let (u, v) = ((x + half) / RESOLUTION, (y + half) / RESOLUTION);
        let (i, j) = ((u.floor() as usize).min(SAMPLES - 2), (v.floor() as usize).min(SAMPLES - 2));
        let (fu, fv) = (u - i as f64, v - j as f64);
        let at = |i: usize, j: usize| self.heights[j * SAMPLES + i];
        (1.0 - fv) * ((1.0 - fu) * at(i, j) + fu * at(i + 1, j))
            + fv * ((1.0 - fu) * at(i, j + 1) + fu * at(i + 1, j + 1))
    }

    pub fn min_height(&self) -> f64 {
        self.heights.iter().copied().fold(0.0, f64::min)
    }

    pub fn max_height(&self) -> f64 {
        self.heights.iter().copied().fold(0.0, f64::max)
    }
}
