//! Expert routes through the building: a shortest path on the occupancy grid with clearance,
//! shortened where the straight line is free, and sampled at a fixed spacing with a heading
//! that follows the route plus slowly wandering noise.

use quadnav_world::OccupancyGrid;
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// Whether the straight segment between two points stays on free cells.
pub fn line_is_free(grid: &OccupancyGrid, a: [f64; 2], b: [f64; 2]) -> bool {
    let length = (b[0] - a[0]).hypot(b[1] - a[1]);
    // A tenth of a cell: a line that clips only a corner of an occupied cell is still caught.
    let steps = (length / (grid.resolution / 10.0)).ceil().max(1.0) as usize;
    (0..=steps).all(|i| {
        let t = i as f64 / steps as f64;
        grid.is_free(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
    })
}

/// The path with every corner dropped that a straight free line can skip (greedy string
/// pulling).
pub fn shortcut(grid: &OccupancyGrid, path: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let Some(&first) = path.first() else { return Vec::new() };
    let mut out = vec![first];
    let mut i = 0;
    while i + 1 < path.len() {
        let mut j = path.len() - 1;
        while j > i + 1 && !line_is_free(grid, path[i], path[j]) {
            j -= 1;
        }
        out.push(path[j]);
        i = j;
    }
    out
}

/// Points every `spacing` metres along a polyline (the last point included).
pub fn resample(path: &[[f64; 2]], spacing: f64) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    let Some(&first) = path.first() else { return out };
    out.push(first);
    let mut carried = 0.0;
    for pair in path.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let length = (b[0] - a[0]).hypot(b[1] - a[1]);
        let mut s = spacing - carried;
        while s <= length {
            let t = s / length;
            out.push([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]);
            s += spacing;
        }
        carried = length - (s - spacing);
    }
    if let (Some(last), Some(&end)) = (out.last(), path.last())
        && (last[0] - end[0]).hypot(last[1] - end[1]) > 1e-6
    {
        out.push(end);
    }
    out
}

/// A route: positions (m) and headings (rad), one per camera frame.
#[derive(Clone, Debug)]
pub struct Route {
    pub positions: Vec<[f64; 2]>,
    pub yaws: Vec<f64>,
}

/// The expert's route from `start` to `goal` on `grid` (already inflated by the body's
/// clearance), one point every `spacing` metres, its heading the direction of travel plus noise
/// of `heading_noise` radians that wanders (a random walk pulled back toward zero).
pub fn route(
    grid: &OccupancyGrid,
    start: [f64; 2],
    goal: [f64; 2],
    spacing: f64,
    heading_noise: f64,
    rng: &mut impl Rng,
) -> Option<Route> {
    let cells = grid.path(start, goal)?;
    let positions = resample(&shortcut(grid, &cells), spacing);
    if positions.len() < 2 {
        return None;
    }
    let step = Normal::new(0.0, heading_noise.max(1e-9) * 0.5).expect("a valid deviation");
    let mut wander = 0.0;
    let yaws = (0..positions.len())
        .map(|i| {
            let (a, b) = if i + 1 < positions.len() {
                (positions[i], positions[i + 1])
            } else {
                (positions[i - 1], positions[i])
            };
            wander = 0.8 * wander + step.sample(rng);
            (b[1] - a[1]).atan2(b[0] - a[0]) + wander.clamp(-2.0 * heading_noise, 2.0 * heading_noise)
        })
        .collect();
    Some(Route { positions, yaws })
}

/// A route between two cells drawn from those connected to `anchor`, at least `min_length` m
/// long (100 tries).
pub fn random_route(
    grid: &OccupancyGrid,
    anchor: [f64; 2],
    spacing: f64,
    heading_noise: f64,
    min_length: f64,
    rng: &mut impl Rng,
) -> Option<Route> {
    let cells = grid.connected_cells(anchor);
    if cells.is_empty() {
        return None;
    }
    (0..100).find_map(|_| {
        let start = grid.centre(cells[rng.random_range(0..cells.len())]);
        let goal = grid.centre(cells[rng.random_range(0..cells.len())]);
        route(grid, start, goal, spacing, heading_noise, rng)
            .filter(|r| r.positions.len() as f64 * spacing >= min_length)
    })
}
