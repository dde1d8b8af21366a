//! Expert routes through the building: a path on the occupancy grid that keeps to the middle
//! of corridors and rounds corners wide (`ClearanceMap::centred_path`), straightened where a
//! line keeps as clear, and sampled at a fixed spacing with a heading that follows the route
//! plus slowly wandering noise.

use quadnav_world::OccupancyGrid;
use quadnav_world::occupancy::{ClearanceMap, PREFERRED_CLEARANCE_M};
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

/// The path with every corner dropped that a straight line can skip without coming closer to
/// an obstacle than the stretch of path it replaces does, or closer than
/// [`PREFERRED_CLEARANCE_M`] (greedy string pulling). Where the path squeezes through a door
/// the line may too; where it keeps to a corridor's middle the line keeps clear of the walls.
pub fn shortcut(clearance: &ClearanceMap, path: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let Some(&first) = path.first() else { return Vec::new() };
    let margins: Vec<f64> = path.iter().map(|p| clearance.at(p[0], p[1])).collect();
    // A tenth of a cell between samples, as in `line_is_free`.
    let step = clearance.grid.resolution / 10.0;
    let keeps = |a: [f64; 2], b: [f64; 2], margin: f64| {
        let steps = ((b[0] - a[0]).hypot(b[1] - a[1]) / step).ceil().max(1.0) as usize;
        (0..=steps).all(|k| {
            let t = k as f64 / steps as f64;
            clearance.at(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t) >= margin
        })
    };
    let mut out = vec![first];
    let mut i = 0;
    while i + 1 < path.len() {
        // The least margin of the path from i to each point after it.
        let mut least = vec![f64::INFINITY; path.len()];
        for k in i..path.len() {
            least[k] = margins[k].min(if k > i { least[k - 1] } else { f64::INFINITY });
        }
        let mut j = path.len() - 1;
        while j > i + 1 && !keeps(path[i], path[j], least[j].min(PREFERRED_CLEARANCE_M)) {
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
#[derive(Clone, Debug, Default)]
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
    route_on(&ClearanceMap::new(grid), start, goal, spacing, heading_noise, rng)
}

/// [`route`] on a grid's clearance map, made once for many routes.
fn route_on(
    clearance: &ClearanceMap,
    start: [f64; 2],
    goal: [f64; 2],
    spacing: f64,
    heading_noise: f64,
    rng: &mut impl Rng,
) -> Option<Route> {
    let cells = clearance.centred_path(start, goal)?;
    let positions = resample(&shortcut(clearance, &cells), spacing);
    if positions.len() < 2 {
        return None;
    }
    let yaws = headings(&positions, heading_noise, rng);
    Some(Route { positions, yaws })
}

/// The heading at each point: the direction to the next point plus noise of `heading_noise`
/// radians that wanders (a random walk pulled back toward zero, clamped at twice the noise).
fn headings(positions: &[[f64; 2]], heading_noise: f64, rng: &mut impl Rng) -> Vec<f64> {
    let mut wander = Wander::new(heading_noise);
    (0..positions.len())
        .map(|i| {
            let (a, b) = if i + 1 < positions.len() {
                (positions[i], positions[i + 1])
            } else {
                (positions[i - 1], positions[i])
            };
            heading(a, b) + wander.next(rng)
        })
        .collect()
}

/// The direction from `a` to `b` (rad).
fn heading(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[1] - a[1]).atan2(b[0] - a[0])
}

/// The point of `route` among `range` nearest `p`.
fn nearest_point(route: &[[f64; 2]], range: std::ops::Range<usize>, p: [f64; 2]) -> Option<usize> {
    let distance = |k: usize| (route[k][0] - p[0]).hypot(route[k][1] - p[1]);
    range.min_by(|&a, &b| distance(a).total_cmp(&distance(b)))
}

/// Slowly wandering angular noise: a random walk pulled back toward zero, clamped at twice
/// its deviation.
struct Wander {
    step: Normal<f64>,
    limit: f64,
    value: f64,
}

impl Wander {
    fn new(deviation: f64) -> Self {
        Self {
            step: Normal::new(0.0, deviation.max(1e-9) * 0.5).expect("a valid deviation"),
            limit: 2.0 * deviation,
            value: 0.0,
        }
    }

    fn next(&mut self, rng: &mut impl Rng) -> f64 {
        self.value = 0.8 * self.value + self.step.sample(rng);
        self.value.clamp(-self.limit, self.limit)
    }
}

/// Points along a poorly steered walk that keeps coming back to `route`: each step of
/// `spacing` m heads for the route point [`LOOKAHEAD`] points past the nearest one, plus a
/// wandering error of `drift` radians, so the walk leaves the route and recovers (at 0.5 rad:
/// 0.14 m off on average, up to about 0.5 m). Where the error would step onto an occupied cell
/// of `obstacles` the step goes straight for the lookahead point instead (or, blocked too,
/// back onto the route). The headings are the direction of travel plus `heading_noise`, as in
/// [`route`]. This gives the planner's data actions that depend on where the robot is, which
/// the route alone never shows (every frame on it).
pub fn drifting_walk(
    obstacles: &OccupancyGrid,
    route: &[[f64; 2]],
    spacing: f64,
    drift: f64,
    heading_noise: f64,
    rng: &mut impl Rng,
) -> Route {
    let Some(&goal) = route.last() else { return Route::default() };
    let mut wander = Wander::new(drift);
    let mut position = route[0];
    let mut positions = vec![position];
    let mut nearest = 0;
    // Three times the route's frames: a walk that cannot finish (pinned by the wander) stops.
    for _ in 0..3 * route.len() {
        if (goal[0] - position[0]).hypot(goal[1] - position[1]) <= spacing {
            break;
        }
        nearest =
            nearest_point(route, nearest..(nearest + 2 * LOOKAHEAD).min(route.len()), position).unwrap_or(nearest);
        let direction = heading(position, route[(nearest + LOOKAHEAD).min(route.len() - 1)]);
        let step = |angle: f64| [position[0] + spacing * angle.cos(), position[1] + spacing * angle.sin()];
        let drifted = step(direction + wander.next(rng));
        let direct = step(direction);
        position = if line_is_free(obstacles, position, drifted) {
            drifted
        } else if line_is_free(obstacles, position, direct) {
            direct
        } else {
            route[(nearest + 1).min(route.len() - 1)]
        };
        positions.push(position);
    }
    let yaws = headings(&positions, heading_noise, rng);
    Route { positions, yaws }
}

/// Route points ahead of the nearest one that [`drifting_walk`] steers for (0.5 m at 0.125 m a
/// point).
const LOOKAHEAD: usize = 4;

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
    let clearance = ClearanceMap::new(grid);
    (0..100).find_map(|_| {
        let start = grid.centre(cells[rng.random_range(0..cells.len())]);
        let goal = grid.centre(cells[rng.random_range(0..cells.len())]);
        route_on(&clearance, start, goal, spacing, heading_noise, rng)
            .filter(|r| r.positions.len() as f64 * spacing >= min_length)
    })
}
