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
#[derive(Clone, Debug, Default)]
pub struct Route {
    pub positions: Vec<[f64; 2]>,
    pub yaws: Vec<f64>,
    /// Frames whose next steps head off the route on purpose ([`excursion_walk`]): not a
    /// way to reach anything, so the planner learns no actions there. Empty: none.
    pub off_course: Vec<bool>,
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
    let yaws = headings(&positions, heading_noise, rng);
    Some(Route { positions, yaws, off_course: Vec::new() })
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
    Route { positions, yaws, off_course: Vec::new() }
}

/// Route points ahead of the nearest one that [`drifting_walk`] steers for (0.5 m at 0.125 m a
/// point).
const LOOKAHEAD: usize = 4;

/// How often an [`excursion_walk`] turns off its route on purpose: metres between turns of each
/// kind on average (0: never).
#[derive(Clone, Copy, Debug, Default)]
pub struct Excursions {
    /// Turns of 0.7–1.4 rad to a random side where a wall or furniture lies within
    /// [`EXCURSION_STEPS`], straight on until it stops there.
    pub to_walls_every_m: f64,
    /// Turns back (π ± 0.4 rad), straight on for 0.5–1.5 m (or to a wall).
    pub back_every_m: f64,
}

/// A walk along `route` that turns off it now and then ([`Excursions`]), goes straight, stops,
/// and takes the shortest path on `planning` back to the route, a metre past where it is
/// nearest, and walks on. The frame where it stopped faces the way it came, as a robot faces the
/// wall it walked into or the way it went wrong. The drifting walk does neither: it turns before
/// walls and never faces away from its goal, and a planner that learnt from it slides along the
/// wall beside a door, or walks on down a corridor the wrong way (docs/planner.md). The
/// excursion's frames are `off_course`; the stop and the way back are labels.
pub fn excursion_walk(
    planning: &OccupancyGrid,
    obstacles: &OccupancyGrid,
    route: &[[f64; 2]],
    spacing: f64,
    excursions: Excursions,
    heading_noise: f64,
    rng: &mut impl Rng,
) -> Route {
    let Some(&start) = route.first() else { return Route::default() };
    let (mut positions, mut off_course, mut stops) = (vec![start], vec![false], Vec::new());
    // Drawn only for the kinds asked for, so each kind alone keeps its random stream.
    let turns = |every_m: f64, rng: &mut _| every_m > 0.0 && Rng::random_bool(rng, (spacing / every_m).min(1.0));
    let mut i = 0;
    while i + 1 < route.len() {
        let along = heading(route[i], route[i + 1]);
        let steps = if turns(excursions.to_walls_every_m, rng) {
            (0..WALL_TRIES).find_map(|_| {
                let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                straight(obstacles, route[i], along + side * rng.random_range(0.7..1.4), spacing, EXCURSION_STEPS)
                    .filter(|(_, stopped)| *stopped)
            })
        } else if turns(excursions.back_every_m, rng) {
            let angle = along + std::f64::consts::PI + rng.random_range(-0.4..0.4);
            straight(obstacles, route[i], angle, spacing, rng.random_range(4..=EXCURSION_STEPS))
        } else {
            None
        };
        if let Some((steps, _)) = steps
            && let Some((back, rejoined)) =
                way_back(planning, obstacles, route, i, *steps.last().expect("steps"), spacing)
        {
            *off_course.last_mut().expect("the walk has a frame") = true;
            off_course.extend((0..steps.len()).map(|k| k + 1 < steps.len()));
            stops.push(positions.len() + steps.len() - 1);
            positions.extend(steps);
            off_course.extend(back.iter().map(|_| false));
            positions.extend(back);
            i = rejoined;
        } else {
            i += 1;
            positions.push(route[i]);
            off_course.push(false);
        }
    }
    let mut yaws = headings(&positions, heading_noise, rng);
    for c in stops {
        yaws[c] += heading(positions[c - 1], positions[c]) - heading(positions[c], positions[c + 1]);
    }
    Route { positions, yaws, off_course }
}

/// Steps of an excursion at most (1.5 m at 0.125 m a step).
pub const EXCURSION_STEPS: usize = 12;

/// Directions tried for a turn to a wall: most turns off the route in a room meet no wall within
/// [`EXCURSION_STEPS`], and such a turn teaches nothing the drifting walk does not.
const WALL_TRIES: usize = 8;

/// Up to `limit` steps from `from` along `angle`, the last at a wall or furniture of
/// `obstacles` (to a tenth of a step) if one stops them first, and whether one did; none if
/// fewer than two.
fn straight(
    obstacles: &OccupancyGrid,
    from: [f64; 2],
    angle: f64,
    spacing: f64,
    limit: usize,
) -> Option<(Vec<[f64; 2]>, bool)> {
    let (sin, cos) = angle.sin_cos();
    let mut at = from;
    let (mut steps, mut stopped) = (Vec::new(), false);
    while steps.len() < limit {
        let reach = |t: f64| [at[0] + t * spacing * cos, at[1] + t * spacing * sin];
        if line_is_free(obstacles, at, reach(1.0)) {
            at = reach(1.0);
            steps.push(at);
            continue;
        }
        if let Some(t) = (1..10).rev().map(|k| f64::from(k) / 10.0).find(|&t| line_is_free(obstacles, at, reach(t))) {
            steps.push(reach(t));
        }
        stopped = true;
        break;
    }
    (steps.len() >= 2).then_some((steps, stopped))
}

/// The points from `at` back to the route, past point `i`, on `planning`'s shortest path, and
/// the route point they end on.
fn way_back(
    planning: &OccupancyGrid,
    obstacles: &OccupancyGrid,
    route: &[[f64; 2]],
    i: usize,
    at: [f64; 2],
    spacing: f64,
) -> Option<(Vec<[f64; 2]>, usize)> {
    let nearest = nearest_point(route, i..route.len(), at).unwrap_or(i);
    let rejoined = (nearest + 2 * LOOKAHEAD).min(route.len() - 1).max(i + 1);
    let mut way = vec![at];
    way.extend(planning.path(at, route[rejoined])?);
    way.push(route[rejoined]);
    let back = resample(&shortcut(obstacles, &way), spacing).split_off(1);
    (!back.is_empty()).then_some((back, rejoined))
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
