//! A lobby across the west end, one straight corridor running east from it, and a row of rooms
//! on each side with one doorway each onto the corridor; single-box furniture against the walls;
//! goals just inside doorways and at the reception.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::layout::furniture::against_wall;
use crate::layout::walls::{Axis, DOOR_WIDTH, OUTER_RGB, outer_shell, wall, wall_line};
use crate::layout::{Area, AreaKind, Building, BuildingConfig, GOAL_NAMES, Goal, Rect, Shape, Solid, colour, overlaps};

const LOBBY_WIDTH: f64 = 12.0;
const CORRIDOR_WIDTH: f64 = 3.2;
/// Room widths along the corridor are drawn from this range (m).
const ROOM_WIDTH: [f64; 2] = [5.5, 8.0];

pub fn generate(seed: u64, config: BuildingConfig, rng: &mut ChaCha8Rng) -> Building {
    let (w, d) = (config.width, config.depth);
    let corridor = [LOBBY_WIDTH, (d - CORRIDOR_WIDTH) / 2.0, w, (d + CORRIDOR_WIDTH) / 2.0];
    let mut areas = vec![
        Area {
            name: "lobby".into(),
            kind: AreaKind::Lobby,
            rect: [0.0, 0.0, LOBBY_WIDTH, d],
            floor_rgb: colour(rng, [0.5, 0.8]),
            wall_rgb: colour(rng, [0.6, 0.9]),
        },
        Area {
            name: "corridor".into(),
            kind: AreaKind::Corridor,
            rect: corridor,
            floor_rgb: colour(rng, [0.4, 0.7]),
            wall_rgb: colour(rng, [0.6, 0.9]),
        },
    ];
    let mut solids = Vec::new();
    outer_shell(w, d, &mut solids);
    // Rooms on both sides of the corridor, each with a doorway onto it.
    let mut room = 0;
    for (side, (y_corridor, y_outer)) in [(corridor[1], 0.0), (corridor[3], d)].into_iter().enumerate() {
        let mut x = LOBBY_WIDTH;
        let mut doors = Vec::new();
        let corridor_wall_rgb = areas[1].wall_rgb;
        // The wall between the lobby and this side's rooms.
        solids.push(wall(format!("lobby_wall_{side}"), x, y_corridor, x, y_outer, OUTER_RGB));
        while x < w - 0.5 {
            let mut width = rng.random_range(ROOM_WIDTH[0]..ROOM_WIDTH[1]);
            if w - (x + width) < ROOM_WIDTH[0] {
                width = w - x;
            }
            let rect = [x, y_corridor.min(y_outer), x + width, y_corridor.max(y_outer)];
            let door = rng.random_range(x + 0.6..x + width - 0.6 - DOOR_WIDTH);
            doors.push([door, door + DOOR_WIDTH]);
            let wall_rgb = colour(rng, [0.4, 0.9]);
            if x + width < w - 0.01 {
                solids.push(wall(format!("room_{room}_east"), x + width, y_corridor, x + width, y_outer, wall_rgb));
            }
            areas.push(Area {
                name: format!("room_{room}"),
                kind: AreaKind::Room,
                rect,
                floor_rgb: colour(rng, [0.3, 0.8]),
                wall_rgb,
            });
            room += 1;
            x += width;
        }
        let name = format!("corridor_{side}");
        wall_line(&name, Axis::X, y_corridor, [LOBBY_WIDTH, w], &doors, 0.0, corridor_wall_rgb, &mut solids);
    }
    let openings = doorways(&solids, corridor);
    let mut building = Building { seed, config, areas, solids, goals: Vec::new(), openings, scene: None };
    furnish(&mut building, rng);
    building.goals = goals(&building);
    building
}

/// The doorway openings as small rectangles straddling the corridor walls.
fn doorways(solids: &[Solid], corridor: Rect) -> Vec<Rect> {
    let mut out = Vec::new();
    for y in [corridor[1], corridor[3]] {
        let walls: Vec<Rect> = solids
            .iter()
            .filter(|s| s.is_wall && s.name.starts_with("corridor_") && (s.pos[1] - y).abs() < 1e-6)
            .map(Solid::footprint)
            .collect();
        let mut xs: Vec<[f64; 2]> = walls.iter().map(|r| [r[0], r[2]]).collect();
        xs.sort_by(|a, b| a[0].total_cmp(&b[0]));
        for pair in xs.windows(2) {
            if pair[1][0] - pair[0][1] > 0.5 {
                out.push([pair[0][1], y - 0.3, pair[1][0], y + 0.3]);
            }
        }
        if let Some(first) = xs.first()
            && first[0] - corridor[0] > 0.5
        {
            out.push([corridor[0], y - 0.3, first[0], y + 0.3]);
        }
    }
    out
}

/// This plan's pieces: single boxes and cylinders.
fn piece(kind: usize, rng: &mut ChaCha8Rng) -> (&'static str, Shape) {
    match kind {
        0 => ("bed", Shape::Box([1.0, 0.45, 0.3])),
        1 => ("chair", Shape::Box([0.25, 0.25, 0.45])),
        2 => ("table", Shape::Box([rng.random_range(0.5..0.8), 0.4, 0.375])),
        3 => ("counter", Shape::Box([rng.random_range(0.8..1.4), 0.3, 0.5])),
        4 => ("cabinet", Shape::Box([0.4, 0.25, 0.9])),
        _ => ("plant", Shape::Cylinder(0.22, 0.6)),
    }
}

/// Furniture against the walls of rooms and the lobby, clear of doorways and of each other.
fn furnish(building: &mut Building, rng: &mut ChaCha8Rng) {
    let mut placed: Vec<Rect> = Vec::new();
    let mut new = Vec::new();
    for area in &building.areas {
        let (count, kinds): (usize, &[usize]) = match area.kind {
            AreaKind::Room => (rng.random_range(3..7), &[0, 1, 2, 4, 5]),
            AreaKind::Lobby => (10, &[1, 1, 2, 3, 5]),
            AreaKind::Corridor | AreaKind::Hall => (6, &[5, 4]),
        };
        let [x0, y0, x1, y1] = area.rect;
        let mut tries = 0;
        let mut n = 0;
        while n < count && tries < 200 {
            tries += 1;
            let kind = kinds[rng.random_range(0..kinds.len())];
            let (name, shape) = piece(kind, rng);
            // Against one of the area's walls, facing into the area.
            let side = rng.random_range(0..4);
            let [_, [hx, hy, hz]] = shape.local_bounds();
            let (pos, yaw) = against_wall(rng, area.rect, side, hx, hy);
            let solid = Solid {
                name: format!("{}_{}_{n}", area.name, name),
                shape,
                pos: [pos[0], pos[1], hz],
                yaw,
                orientation: None,
                rgb: colour(rng, [0.2, 0.8]),
                is_wall: false,
            };
            let fp = solid.footprint();
            // Keep a metre in front of every doorway and 0.8 m between pieces free; in the
            // corridor keep the middle clear.
            let inside = fp[0] >= x0 && fp[2] <= x1 && fp[1] >= y0 && fp[3] <= y1;
            let clear_doors = building.openings.iter().all(|door| !overlaps(fp, *door, 1.0));
            let clear_others = placed.iter().all(|other| !overlaps(fp, *other, 0.8));
            let corridor_ok = area.kind != AreaKind::Corridor || (fp[3] - fp[1]) < 0.7;
            if inside && clear_doors && clear_others && corridor_ok {
                placed.push(fp);
                new.push(solid);
                n += 1;
            }
        }
    }
    building.solids.extend(new);
}

/// Six goals: the lobby's reception, then rooms chosen to spread along the corridor (the
/// farthest rooms first, so that some routes are long), each facing into its room from a
/// point one metre past the doorway.
fn goals(building: &Building) -> Vec<Goal> {
    let lobby = building.areas[0].rect;
    let mut goals = vec![Goal {
        name: GOAL_NAMES[0].into(),
        pos: [lobby[2] / 2.0, (lobby[1] + lobby[3]) / 2.0],
        yaw: std::f64::consts::PI,
    }];
    let corridor = building.areas[1].rect;
    let rooms: Vec<&Area> = building.areas.iter().filter(|a| a.kind == AreaKind::Room).collect();
    // Rooms sorted from the far (east) end, alternating sides, every other one.
    let mut order: Vec<usize> = (0..rooms.len()).collect();
    order.sort_by(|&a, &b| rooms[b].rect[2].total_cmp(&rooms[a].rect[2]));
    let picks = [order[0], order[1], order[order.len() / 2], order[order.len() / 2 + 1], order[order.len() - 1]];
    for (name, &i) in GOAL_NAMES[1..].iter().zip(&picks) {
        let r = rooms[i].rect;
        let north = r[1] >= corridor[3] - 1e-6;
        let door = building
            .openings
            .iter()
            .filter(|d| {
                d[0] >= r[0] - 1e-6
                    && d[2] <= r[2] + 1e-6
                    && ((d[1] + d[3]) / 2.0 - if north { r[1] } else { r[3] }).abs() < 0.5
            })
            .map(|d| (d[0] + d[2]) / 2.0)
            .next()
            .unwrap_or((r[0] + r[2]) / 2.0);
        let (y, yaw) =
            if north { (r[1] + 1.2, std::f64::consts::FRAC_PI_2) } else { (r[3] - 1.2, -std::f64::consts::FRAC_PI_2) };
        goals.push(Goal { name: name.to_string(), pos: [door, y], yaw });
    }
    goals
}
