//! A floor plan on a grid of cut lines, and the building it makes. A family names its open
//! areas (the lobby, corridors, halls: no walls between them) and some cut lines; the cells the
//! lines leave outside the open areas become rooms, thin ones merged with a neighbour and some
//! others joined in pairs. Walls stand on every edge between a room and anything else, with a
//! doorway onto an open area (or, for a room behind another, onto that one) and sometimes a
//! second one.

use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::furniture::{Kind, Piece, Placer, against_wall};
use super::walls::{Axis, DOOR_WIDTH, OUTER_RGB, WALL_THICKNESS, outer_shell, wall, wall_line};
use super::{Area, AreaKind, Building, BuildingConfig, Rect, Solid, colour, goals};

/// What a family lays out; `realize` does the rest.
#[derive(Default)]
pub struct Plan {
    /// Name, kind and rectangle of each open area, the lobby first.
    pub open: Vec<(String, AreaKind, Rect)>,
    /// Cut lines (m) besides the open areas' edges.
    pub xs: Vec<f64>,
    pub ys: Vec<f64>,
    /// Junctions and places in halls where goals may stand.
    pub spots: Vec<[f64; 2]>,
    /// Solids of the family's own (partitions, furniture in bays).
    pub fixtures: Vec<Solid>,
    /// Parts of the rectangle outside the building (where wings leave courtyards), filled as
    /// solid blocks.
    pub outside: Vec<Rect>,
}

/// A room edge shorter than this takes no doorway (m).
const MIN_DOOR_EDGE: f64 = DOOR_WIDTH + 0.8;
/// A room cell narrower than this is merged with a neighbour (m).
const MIN_ROOM: f64 = 3.0;
/// Joined rooms are at most this long and large (m, m²).
const MAX_ROOM: f64 = 11.0;
const MAX_ROOM_AREA: f64 = 70.0;
/// How often a room gets a second doorway.
const SECOND_DOOR: f64 = 0.25;
/// Half the width of the strip an opening or doorway keeps clear across its wall line (m).
const OPENING_HALF_WIDTH: f64 = 0.3;

/// Cells [i0, j0, i1, j1) of the cut grid.
type Cells = [usize; 4];

/// The rectangle two cell blocks make together, if they make one.
fn joined(a: Cells, b: Cells) -> Option<Cells> {
    if a[1] == b[1] && a[3] == b[3] && (a[2] == b[0] || b[2] == a[0]) {
        Some([a[0].min(b[0]), a[1], a[2].max(b[2]), a[3]])
    } else if a[0] == b[0] && a[2] == b[2] && (a[3] == b[1] || b[3] == a[1]) {
        Some([a[0], a[1].min(b[1]), a[2], a[3].max(b[3])])
    } else {
        None
    }
}

/// The edge two rectangles share: the wall line's axis, where it is and its span.
fn shared_edge(a: Rect, b: Rect) -> Option<(Axis, f64, [f64; 2])> {
    let near = |p: f64, q: f64| (p - q).abs() < 1e-6;
    let (axis, at, span) = if near(a[2], b[0]) || near(a[0], b[2]) {
        (Axis::Y, if near(a[2], b[0]) { a[2] } else { a[0] }, [a[1].max(b[1]), a[3].min(b[3])])
    } else if near(a[3], b[1]) || near(a[1], b[3]) {
        (Axis::X, if near(a[3], b[1]) { a[3] } else { a[1] }, [a[0].max(b[0]), a[2].min(b[2])])
    } else {
        return None;
    };
    (span[1] - span[0] > 0.05).then_some((axis, at, span))
}

/// The strip across a wall line along `span`.
fn across(axis: Axis, at: f64, span: [f64; 2]) -> Rect {
    match axis {
        Axis::X => [span[0], at - OPENING_HALF_WIDTH, span[1], at + OPENING_HALF_WIDTH],
        Axis::Y => [at - OPENING_HALF_WIDTH, span[0], at + OPENING_HALF_WIDTH, span[1]],
    }
}

/// Cut lines dividing [from, to] into rooms `widths` wide (the last one up to twice the least).
pub fn divide(cuts: &mut Vec<f64>, [from, to]: [f64; 2], widths: [f64; 2], rng: &mut ChaCha8Rng) {
    let mut x = from;
    while to - x > 2.0 * widths[0] {
        x += rng.random_range(widths[0]..widths[1].min(to - x - widths[0]));
        cuts.push(x);
    }
}

/// The open areas' edges and the building's, and of the family's own cut lines those at least
/// `MIN_ROOM` from every other line, sorted.
fn sorted_cuts(edges: impl Iterator<Item = f64>, extra: &[f64]) -> Vec<f64> {
    let mut cuts: Vec<f64> = edges.collect();
    for &cut in extra {
        if cuts.iter().all(|c| (c - cut).abs() >= MIN_ROOM) {
            cuts.push(cut);
        }
    }
    cuts.sort_by(f64::total_cmp);
    cuts.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    cuts
}

/// The rooms: the cells outside the open areas (and inside the building), thin ones merged with
/// a neighbour, some others joined in pairs.
fn rooms(xs: &[f64], ys: &[f64], open: &[Rect], rng: &mut ChaCha8Rng) -> Vec<Rect> {
    let inside = |r: &Rect, x: f64, y: f64| x > r[0] && x < r[2] && y > r[1] && y < r[3];
    let mut blocks: Vec<Cells> = Vec::new();
    for j in 0..ys.len() - 1 {
        for i in 0..xs.len() - 1 {
            let centre = ((xs[i] + xs[i + 1]) / 2.0, (ys[j] + ys[j + 1]) / 2.0);
            if !open.iter().any(|r| inside(r, centre.0, centre.1)) {
                blocks.push([i, j, i + 1, j + 1]);
            }
        }
    }
    let size = |c: Cells| [xs[c[2]] - xs[c[0]], ys[c[3]] - ys[c[1]]];
    // Thin cells first, each with the neighbour that makes the smallest room across its thin side.
    loop {
        let thin = blocks.iter().enumerate().find_map(|(a, &block)| {
            let [w, h] = size(block);
            (w < MIN_ROOM || h < MIN_ROOM).then_some(a).and_then(|a| {
                (0..blocks.len())
                    .filter(|&b| b != a)
                    .filter_map(|b| joined(block, blocks[b]).map(|j| (b, j)))
                    .filter(|(_, j)| {
                        let [jw, jh] = size(*j);
                        (w < MIN_ROOM && jw > w) || (h < MIN_ROOM && jh > h)
                    })
                    .min_by(|x, y| {
                        let (sx, sy) = (size(x.1), size(y.1));
                        (sx[0] * sx[1]).total_cmp(&(sy[0] * sy[1]))
                    })
                    .map(|(b, j)| (a, b, j))
            })
        });
        let Some((a, b, j)) = thin else { break };
        blocks[a] = j;
        blocks.remove(b);
    }
    let mut order: Vec<usize> = (0..blocks.len()).collect();
    order.shuffle(rng);
    let mut gone = vec![false; blocks.len()];
    for a in order {
        if gone[a] || !rng.random_bool(0.3) {
            continue;
        }
        let fits = |j: Cells| {
            let [w, h] = size(j);
            w <= MAX_ROOM && h <= MAX_ROOM && w * h <= MAX_ROOM_AREA
        };
        let partners: Vec<(usize, Cells)> = (0..blocks.len())
            .filter(|&b| b != a && !gone[b])
            .filter_map(|b| joined(blocks[a], blocks[b]).filter(|j| fits(*j)).map(|j| (b, j)))
            .collect();
        if let Some(&(b, j)) = partners.get(rng.random_range(0..partners.len().max(1))) {
            blocks[a] = j;
            gone[b] = true;
        }
    }
    blocks.iter().zip(&gone).filter(|(_, g)| !**g).map(|(c, _)| [xs[c[0]], ys[c[1]], xs[c[2]], ys[c[3]]]).collect()
}

struct Edge {
    a: usize,
    b: usize,
    axis: Axis,
    at: f64,
    span: [f64; 2],
    doors: Vec<[f64; 2]>,
}

impl Edge {
    fn add_door(&mut self, rng: &mut ChaCha8Rng) {
        let start = rng.random_range(self.span[0] + 0.4..self.span[1] - 0.4 - DOOR_WIDTH);
        self.doors.push([start, start + DOOR_WIDTH]);
    }

    fn long_enough(&self) -> bool {
        self.span[1] - self.span[0] > MIN_DOOR_EDGE && self.doors.is_empty()
    }
}

/// Doorways so that every room is reached from the open areas: onto an open area where the room
/// has one beside it, else onto a neighbouring room already reached; then second doorways.
fn place_doors(edges: &mut [Edge], areas: &[Area], rng: &mut ChaCha8Rng) {
    let open = |i: usize| areas[i].kind != AreaKind::Room;
    let mut reached: Vec<bool> = (0..areas.len()).map(open).collect();
    loop {
        let mut changed = false;
        for room in (0..areas.len()).filter(|&i| !open(i)) {
            if reached[room] {
                continue;
            }
            let onto_open = |e: &Edge| {
                let other = if e.a == room { e.b } else { e.a };
                (e.a == room || e.b == room) && e.long_enough() && reached[other]
            };
            let mut choices: Vec<usize> = (0..edges.len())
                .filter(|&e| onto_open(&edges[e]) && open(if edges[e].a == room { edges[e].b } else { edges[e].a }))
                .collect();
            if choices.is_empty() {
                choices = (0..edges.len()).filter(|&e| onto_open(&edges[e])).collect();
            }
            if let Some(&e) = choices.get(rng.random_range(0..choices.len().max(1))) {
                edges[e].add_door(rng);
                reached[room] = true;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    for room in (0..areas.len()).filter(|&i| !open(i)) {
        if !rng.random_bool(SECOND_DOOR) {
            continue;
        }
        let choices: Vec<usize> = (0..edges.len())
            .filter(|&e| (edges[e].a == room || edges[e].b == room) && edges[e].long_enough())
            .collect();
        if let Some(&e) = choices.get(rng.random_range(0..choices.len().max(1))) {
            edges[e].add_door(rng);
        }
    }
}

/// The building a family's plan describes.
pub fn realize(
    seed: u64,
    config: BuildingConfig,
    family: fn(f64, f64, &mut ChaCha8Rng) -> Plan,
    rng: &mut ChaCha8Rng,
) -> Building {
    let (w, d) = (config.width, config.depth);
    let plan = family(w, d, rng);
    let open_rects: Vec<Rect> = plan.open.iter().map(|(_, _, r)| *r).collect();
    let edges: Vec<Rect> = open_rects.iter().chain(&plan.outside).copied().collect();
    let xs = sorted_cuts(edges.iter().flat_map(|r| [r[0], r[2]]).chain([0.0, w]), &plan.xs);
    let ys = sorted_cuts(edges.iter().flat_map(|r| [r[1], r[3]]).chain([0.0, d]), &plan.ys);
    let mut areas: Vec<Area> = plan
        .open
        .iter()
        .map(|(name, kind, rect)| Area {
            name: name.clone(),
            kind: *kind,
            rect: *rect,
            floor_rgb: colour(rng, [0.4, 0.8]),
            wall_rgb: colour(rng, [0.6, 0.9]),
        })
        .collect();
    for (i, rect) in rooms(&xs, &ys, &edges, rng).into_iter().enumerate() {
        areas.push(Area {
            name: format!("room_{i}"),
            kind: AreaKind::Room,
            rect,
            floor_rgb: colour(rng, [0.3, 0.8]),
            wall_rgb: colour(rng, [0.4, 0.9]),
        });
    }
    let mut edges = Vec::new();
    for a in 0..areas.len() {
        for b in a + 1..areas.len() {
            if let Some((axis, at, span)) = shared_edge(areas[a].rect, areas[b].rect) {
                edges.push(Edge { a, b, axis, at, span, doors: Vec::new() });
            }
        }
    }
    place_doors(&mut edges, &areas, rng);
    let mut solids = Vec::new();
    outer_shell(w, d, &mut solids);
    for (i, &[x0, y0, x1, y1]) in plan.outside.iter().enumerate() {
        solids.push(wall(format!("outer_block_{i}"), x0, y0, x1, y1, OUTER_RGB));
    }
    let mut openings = Vec::new();
    for e in &edges {
        let both_open = areas[e.a].kind != AreaKind::Room && areas[e.b].kind != AreaKind::Room;
        if both_open {
            openings.push(across(e.axis, e.at, e.span));
            continue;
        }
        let name = format!("wall_{}_{}", areas[e.a].name, areas[e.b].name);
        let rgb = areas[if areas[e.a].kind == AreaKind::Room { e.a } else { e.b }].wall_rgb;
        wall_line(&name, e.axis, e.at, e.span, &e.doors, WALL_THICKNESS / 2.0, rgb, &mut solids);
        openings.extend(e.doors.iter().map(|&door| across(e.axis, e.at, door)));
    }
    let mut building = Building { seed, config, areas, solids, goals: Vec::new(), openings, scene: None };
    furnish(&mut building, &plan, rng);
    building.solids.extend(plan.fixtures);
    building.goals = goals::place(&building, &plan.spots, rng);
    building
}

/// Furniture in every area: against room walls, with a free-standing piece in larger rooms;
/// seats, a counter and bench rows in the lobby; islands in halls; pieces along corridors, some
/// standing out into them.
fn furnish(building: &mut Building, plan: &Plan, rng: &mut ChaCha8Rng) {
    // Goal spots and the family's fixtures stay clear.
    let mut keep_clear: Vec<Rect> = plan.spots.iter().map(|&[x, y]| [x - 0.8, y - 0.8, x + 0.8, y + 0.8]).collect();
    keep_clear.extend(plan.fixtures.iter().map(Solid::footprint));
    let mut placer = Placer::new(&building.openings, &keep_clear);
    for area in &building.areas {
        let [x0, y0, x1, y1] = area.rect;
        let (width, depth) = (x1 - x0, y1 - y0);
        match area.kind {
            AreaKind::Room => {
                let count = ((width * depth / 9.0) as usize).clamp(2, 6);
                let kinds = [Kind::Bed, Kind::Chair, Kind::Desk, Kind::Cabinet, Kind::Plant, Kind::Cart];
                placer.along_walls(&area.name, area.rect, &kinds, count, rng);
                if width.min(depth) >= 5.5 {
                    let middle = [x0 + 1.5, y0 + 1.5, x1 - 1.5, y1 - 1.5];
                    placer.islands(&area.name, middle, &[Kind::Desk, Kind::Bed, Kind::Counter], 1, 1.2, rng);
                }
            }
            AreaKind::Lobby => {
                let kinds = [Kind::Counter, Kind::Chair, Kind::Plant, Kind::Bench, Kind::Chair];
                placer.along_walls(&area.name, area.rect, &kinds, 7, rng);
                let middle = [x0 + 1.5, y0 + 1.5, x1 - 1.5, y1 - 1.5];
                placer.islands(&area.name, middle, &[Kind::BenchRow], 1, 1.3, rng);
                placer.islands(&area.name, middle, &[Kind::Plant, Kind::Cart], 1, 1.3, rng);
            }
            AreaKind::Hall => {
                let kinds = [Kind::Bench, Kind::Plant, Kind::Cabinet, Kind::Counter, Kind::Chair];
                placer.along_walls(&area.name, area.rect, &kinds, 8, rng);
                let middle = [x0 + 2.0, y0 + 2.0, x1 - 2.0, y1 - 2.0];
                let islands = [Kind::BenchRow, Kind::Counter, Kind::Plant, Kind::Bed, Kind::Desk, Kind::Cart];
                placer.islands(&area.name, middle, &islands, 7, 1.3, rng);
            }
            AreaKind::Corridor => along_corridor(&mut placer, area, rng),
        }
    }
    building.solids.extend(placer.solids);
}

/// The passage a piece standing in a corridor leaves beside it (m).
const CORRIDOR_PASSAGE: f64 = 1.1;
/// How far a piece standing out into a corridor stands off its wall (m): small bodies pass
/// behind it.
const STAND_OFF: f64 = 0.4;

/// A piece every 7 m or so along a corridor: against a wall, or every other one standing off it
/// and in the way, always leaving `CORRIDOR_PASSAGE` beside it and 1.2 m between pieces.
fn along_corridor(placer: &mut Placer, area: &Area, rng: &mut ChaCha8Rng) {
    let [x0, y0, x1, y1] = area.rect;
    let along_x = x1 - x0 >= y1 - y0;
    let (length, width) = if along_x { (x1 - x0, y1 - y0) } else { (y1 - y0, x1 - x0) };
    let count = (length / 7.0) as usize;
    let (mut n, mut tries) = (0, 0);
    while n < count && tries < 60 {
        tries += 1;
        let piece = Piece::new([Kind::Plant, Kind::Cart, Kind::Bench, Kind::Cabinet][rng.random_range(0..4)], rng);
        let side = if along_x { rng.random_range(0..2) } else { rng.random_range(2..4) };
        let stand_off = if rng.random_bool(0.5) { STAND_OFF } else { 0.0 };
        let taken = WALL_THICKNESS / 2.0 + 0.05 + stand_off + 2.0 * piece.half[1];
        if width - WALL_THICKNESS - taken < CORRIDOR_PASSAGE {
            continue;
        }
        let ([x, y], yaw) = against_wall(rng, area.rect, side, piece.half[0], piece.half[1]);
        let xy = match side {
            0 => [x, y + stand_off],
            1 => [x, y - stand_off],
            2 => [x + stand_off, y],
            _ => [x - stand_off, y],
        };
        if placer.try_place(&area.name, &piece, xy, yaw, area.rect, 1.2) {
            n += 1;
        }
    }
}
