//! Goals for the planned families: the reception in the lobby, three in rooms away from their
//! doorways, two at junctions or in halls; each where a body of 0.6 m radius stands clear of
//! walls and furniture and is reached from the reception.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{AreaKind, Building, GOAL_NAMES, Goal, Rect};
use crate::occupancy::OccupancyGrid;

/// The clearance a goal keeps from walls and furniture (m): the navigation's grids are
/// inflated by up to 0.4 m.
const GOAL_CLEARANCE: f64 = 0.6;
/// A room's goal stands at least this far from every doorway (m).
const AWAY_FROM_DOORS: f64 = 1.6;
/// The body whose reachability counts (m).
const BODY_RADIUS: f64 = 0.3;

pub fn place(building: &Building, spots: &[[f64; 2]], rng: &mut ChaCha8Rng) -> Vec<Goal> {
    let grid = OccupancyGrid::new(building, 0.1);
    let clear = grid.inflated(GOAL_CLEARANCE);
    let body = grid.inflated(BODY_RADIUS);
    let lobby = building.areas[0].rect;
    let centre = |r: Rect| [(r[0] + r[2]) / 2.0, (r[1] + r[3]) / 2.0];
    // The clear cell nearest `target` within `rect` (and reached, once `reached` is known).
    let nearest = |rect: Rect, target: [f64; 2], reached: Option<&[f64]>| -> Option<[f64; 2]> {
        let mut best: Option<(f64, [f64; 2])> = None;
        let res = grid.resolution;
        let (c0, c1) = ((rect[0] / res) as usize, ((rect[2] / res) as usize).min(grid.cols));
        let (r0, r1) = ((rect[1] / res) as usize, ((rect[3] / res) as usize).min(grid.rows));
        for r in r0..r1 {
            for c in c0..c1 {
                let cell = r * grid.cols + c;
                if clear.occupied[cell] || reached.is_some_and(|d| !d[cell].is_finite()) {
                    continue;
                }
                let p = grid.centre(cell);
                let d = (p[0] - target[0]).hypot(p[1] - target[1]);
                if best.is_none_or(|(b, _)| d < b) {
                    best = Some((d, p));
                }
            }
        }
        best.map(|(_, p)| p)
    };
    let reception = nearest(lobby, centre(lobby), None).unwrap_or(centre(lobby));
    let middle = [building.config.width / 2.0, building.config.depth / 2.0];
    let facing = |from: [f64; 2], to: [f64; 2]| (to[1] - from[1]).atan2(to[0] - from[0]);
    let mut goals = vec![Goal { name: GOAL_NAMES[0].into(), pos: reception, yaw: facing(reception, middle) }];
    let dist = body.distances_from(reception[0], reception[1]);
    let route = |p: [f64; 2]| grid.cell(p[0], p[1]).map_or(f64::INFINITY, |c| dist[c]);
    // Rooms: the clear reached point nearest each room's middle, facing away from its nearest
    // doorway; the farthest room, one at three quarters and one at half the farthest route.
    let mut rooms: Vec<([f64; 2], f64)> = building
        .areas
        .iter()
        .filter(|a| a.kind == AreaKind::Room)
        .filter_map(|a| {
            let inner = [a.rect[0] + 0.2, a.rect[1] + 0.2, a.rect[2] - 0.2, a.rect[3] - 0.2];
            let p = nearest(inner, centre(a.rect), Some(&dist))?;
            let apart = |o: &[f64; 2]| (o[0] - p[0]).hypot(o[1] - p[1]);
            let door = building.openings.iter().map(|o| centre(*o)).min_by(|u, v| apart(u).total_cmp(&apart(v)))?;
            (apart(&door) > AWAY_FROM_DOORS).then(|| (p, facing(door, p)))
        })
        .collect();
    rooms.sort_by(|a, b| route(b.0).total_cmp(&route(a.0)));
    let mut spots: Vec<[f64; 2]> =
        spots.iter().filter_map(|&[x, y]| nearest([x - 1.0, y - 1.0, x + 1.0, y + 1.0], [x, y], Some(&dist))).collect();
    spots.sort_by(|a, b| route(*b).total_cmp(&route(*a)));
    let pick = |n: usize, share: f64| ((n as f64 - 1.0) * share).round() as usize;
    let mut chosen: Vec<([f64; 2], f64)> = Vec::new();
    for share in [0.0, 0.25, 0.5] {
        if let Some(&room) = rooms.get(pick(rooms.len(), share)) {
            chosen.push(room);
        }
    }
    // The farthest spot by route, and the spot farthest from it in a straight line, each facing
    // out from the building's middle, so that the two views differ even within one hall.
    if let Some(&first) = spots.first() {
        let apart = |p: &[f64; 2]| (p[0] - first[0]).hypot(p[1] - first[1]);
        let second = spots.iter().copied().max_by(|a, b| apart(a).total_cmp(&apart(b))).unwrap_or(first);
        for spot in [first, second] {
            chosen.push((spot, facing(middle, spot) + rng.random_range(-0.3..0.3)));
        }
    }
    for ((pos, yaw), name) in chosen.into_iter().zip(&GOAL_NAMES[1..]) {
        goals.push(Goal { name: name.to_string(), pos, yaw });
    }
    goals
}
