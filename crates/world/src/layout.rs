//! A procedural hospital-like floor from a seed: a lobby at the west end, a corridor running east
//! from it, rooms on both sides of the corridor with a doorway each, furniture from primitives,
//! and colours that differ between areas so that views from different places can be told apart.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Wall height and thickness (m).
pub const WALL_HEIGHT: f64 = 2.5;
pub const WALL_THICKNESS: f64 = 0.2;
/// Doorway width (m): wide enough for the largest sampled body (0.4 m trunk width plus legs).
pub const DOOR_WIDTH: f64 = 1.4;

#[derive(Clone, Debug, Serialize)]
pub struct BuildingConfig {
    /// Outer size along x and y (m).
    pub width: f64,
    pub depth: f64,
    pub lobby_width: f64,
    pub corridor_width: f64,
    /// Room widths along the corridor are drawn from this range (m).
    pub room_width: [f64; 2],
}

impl Default for BuildingConfig {
    fn default() -> Self {
        Self { width: 48.0, depth: 32.0, lobby_width: 12.0, corridor_width: 3.2, room_width: [5.5, 8.0] }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum AreaKind {
    Lobby,
    Corridor,
    Room,
}

/// An axis-aligned rectangle [x0, y0, x1, y1] (m).
pub type Rect = [f64; 4];

#[derive(Clone, Debug, Serialize)]
pub struct Area {
    pub name: String,
    pub kind: AreaKind,
    pub rect: Rect,
    pub floor_rgb: [f32; 3],
    pub wall_rgb: [f32; 3],
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Shape {
    /// Half sizes (x, y, z).
    Box([f64; 3]),
    /// Radius and half height.
    Cylinder(f64, f64),
}

/// A static piece of the building: a wall segment or a piece of furniture.
#[derive(Clone, Debug, Serialize)]
pub struct Solid {
    pub name: String,
    pub shape: Shape,
    /// Centre (m) and rotation about z (rad).
    pub pos: [f64; 3],
    pub yaw: f64,
    pub rgb: [f32; 3],
    pub is_wall: bool,
}

impl Solid {
    /// The footprint's bounding rectangle.
    pub fn footprint(&self) -> Rect {
        let [x, y, _] = self.pos;
        let (hx, hy) = match self.shape {
            Shape::Box([hx, hy, _]) => {
                let (c, s) = (self.yaw.cos().abs(), self.yaw.sin().abs());
                (hx * c + hy * s, hx * s + hy * c)
            }
            Shape::Cylinder(r, _) => (r, r),
        };
        [x - hx, y - hy, x + hx, y + hy]
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct Goal {
    pub name: String,
    /// Where the robot stands (m) and which way it faces (rad) when the goal image is taken.
    pub pos: [f64; 2],
    pub yaw: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Building {
    pub seed: u64,
    pub config: BuildingConfig,
    pub areas: Vec<Area>,
    pub solids: Vec<Solid>,
    pub goals: Vec<Goal>,
}

/// The paper's six goal locations, named for a hospital.
pub const GOAL_NAMES: [&str; 6] = ["reception", "pharmacy", "ward", "radiology", "cafeteria", "laboratory"];

fn colour(rng: &mut ChaCha8Rng, lightness: [f32; 2]) -> [f32; 3] {
    let base: f32 = rng.random_range(lightness[0]..lightness[1]);
    let mut c = [0f32; 3];
    for v in c.iter_mut() {
        *v = (base + rng.random_range(-0.25f32..0.25)).clamp(0.05, 0.95);
    }
    c
}

fn wall(name: String, x0: f64, y0: f64, x1: f64, y1: f64, rgb: [f32; 3]) -> Solid {
    let (hx, hy) =
        (((x1 - x0).abs() / 2.0).max(WALL_THICKNESS / 2.0), ((y1 - y0).abs() / 2.0).max(WALL_THICKNESS / 2.0));
    Solid {
        name,
        shape: Shape::Box([hx, hy, WALL_HEIGHT / 2.0]),
        pos: [(x0 + x1) / 2.0, (y0 + y1) / 2.0, WALL_HEIGHT / 2.0],
        yaw: 0.0,
        rgb,
        is_wall: true,
    }
}

/// Walls along x at `y` from `x0` to `x1` with gaps [a, b] for doorways.
fn wall_with_gaps(name: &str, y: f64, x0: f64, x1: f64, gaps: &[[f64; 2]], rgb: [f32; 3], out: &mut Vec<Solid>) {
    let mut start = x0;
    let mut gaps = gaps.to_vec();
    gaps.sort_by(|a, b| a[0].total_cmp(&b[0]));
    for (i, [a, b]) in gaps.iter().copied().chain(std::iter::once([x1, x1])).enumerate() {
        if a - start > 0.05 {
            out.push(wall(format!("{name}_{i}"), start, y, a, y, rgb));
        }
        start = b;
    }
}

/// Furniture kinds: name, shape, colour lightness.
fn furniture(kind: usize, rng: &mut ChaCha8Rng) -> (&'static str, Shape) {
    match kind {
        0 => ("bed", Shape::Box([1.0, 0.45, 0.3])),
        1 => ("chair", Shape::Box([0.25, 0.25, 0.45])),
        2 => ("table", Shape::Box([rng.random_range(0.5..0.8), 0.4, 0.375])),
        3 => ("counter", Shape::Box([rng.random_range(0.8..1.4), 0.3, 0.5])),
        4 => ("cabinet", Shape::Box([0.4, 0.25, 0.9])),
        _ => ("plant", Shape::Cylinder(0.22, 0.6)),
    }
}

fn overlaps(a: Rect, b: Rect, margin: f64) -> bool {
    a[0] < b[2] + margin && b[0] < a[2] + margin && a[1] < b[3] + margin && b[1] < a[3] + margin
}

impl Building {
    pub fn generate(seed: u64, config: BuildingConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = &config;
        let (w, d) = (c.width, c.depth);
        let corridor = [c.lobby_width, (d - c.corridor_width) / 2.0, w, (d + c.corridor_width) / 2.0];
        let mut areas = vec![
            Area {
                name: "lobby".into(),
                kind: AreaKind::Lobby,
                rect: [0.0, 0.0, c.lobby_width, d],
                floor_rgb: colour(&mut rng, [0.5, 0.8]),
                wall_rgb: colour(&mut rng, [0.6, 0.9]),
            },
            Area {
                name: "corridor".into(),
                kind: AreaKind::Corridor,
                rect: corridor,
                floor_rgb: colour(&mut rng, [0.4, 0.7]),
                wall_rgb: colour(&mut rng, [0.6, 0.9]),
            },
        ];
        let mut solids = Vec::new();
        let outer = [0.6f32, 0.6, 0.62];
        // The outer shell.
        solids.push(wall("outer_south".into(), 0.0, 0.0, w, 0.0, outer));
        solids.push(wall("outer_north".into(), 0.0, d, w, d, outer));
        solids.push(wall("outer_west".into(), 0.0, 0.0, 0.0, d, outer));
        solids.push(wall("outer_east".into(), w, 0.0, w, d, outer));
        // Rooms on both sides of the corridor, each with a doorway onto it.
        let mut room = 0;
        for (side, (y_corridor, y_outer)) in [(corridor[1], 0.0), (corridor[3], d)].into_iter().enumerate() {
            let mut x = c.lobby_width;
            let mut doors = Vec::new();
            let corridor_wall_rgb = areas[1].wall_rgb;
            // The wall between the lobby and this side's rooms.
            solids.push(wall(format!("lobby_wall_{side}"), x, y_corridor, x, y_outer, outer));
            while x < w - 0.5 {
                let mut width = rng.random_range(c.room_width[0]..c.room_width[1]);
                if w - (x + width) < c.room_width[0] {
                    width = w - x;
                }
                let rect = [x, y_corridor.min(y_outer), x + width, y_corridor.max(y_outer)];
                let door = rng.random_range(x + 0.6..x + width - 0.6 - DOOR_WIDTH);
                doors.push([door, door + DOOR_WIDTH]);
                let wall_rgb = colour(&mut rng, [0.4, 0.9]);
                if x + width < w - 0.01 {
                    solids.push(wall(format!("room_{room}_east"), x + width, y_corridor, x + width, y_outer, wall_rgb));
                }
                areas.push(Area {
                    name: format!("room_{room}"),
                    kind: AreaKind::Room,
                    rect,
                    floor_rgb: colour(&mut rng, [0.3, 0.8]),
                    wall_rgb,
                });
                room += 1;
                x += width;
            }
            wall_with_gaps(
                &format!("corridor_{side}"),
                y_corridor,
                c.lobby_width,
                w,
                &doors,
                corridor_wall_rgb,
                &mut solids,
            );
        }
        let mut building = Self { seed, config, areas, solids, goals: Vec::new() };
        building.furnish(&mut rng);
        building.place_goals();
        building
    }

    /// Furniture against the walls of rooms and the lobby, clear of doorways and of each other.
    fn furnish(&mut self, rng: &mut ChaCha8Rng) {
        let doors: Vec<Rect> = self.doorways();
        let mut placed: Vec<Rect> = Vec::new();
        let mut new = Vec::new();
        for area in &self.areas {
            let (count, kinds): (usize, &[usize]) = match area.kind {
                AreaKind::Room => (rng.random_range(3..7), &[0, 1, 2, 4, 5]),
                AreaKind::Lobby => (10, &[1, 1, 2, 3, 5]),
                AreaKind::Corridor => (6, &[5, 4]),
            };
            let [x0, y0, x1, y1] = area.rect;
            let mut tries = 0;
            let mut n = 0;
            while n < count && tries < 200 {
                tries += 1;
                let kind = kinds[rng.random_range(0..kinds.len())];
                let (name, shape) = furniture(kind, rng);
                // Against one of the area's walls, facing into the area.
                let side = rng.random_range(0..4);
                let (hx, hy, hz) = match shape {
                    Shape::Box(h) => (h[0], h[1], h[2]),
                    Shape::Cylinder(r, h) => (r, r, h),
                };
                let inset = WALL_THICKNESS / 2.0 + 0.05;
                let (pos, yaw) = match side {
                    0 => (
                        [
                            rng.random_range(x0 + hx + inset..(x1 - hx - inset).max(x0 + hx + inset + 0.01)),
                            y0 + hy + inset,
                        ],
                        0.0,
                    ),
                    1 => (
                        [
                            rng.random_range(x0 + hx + inset..(x1 - hx - inset).max(x0 + hx + inset + 0.01)),
                            y1 - hy - inset,
                        ],
                        0.0,
                    ),
                    2 => (
                        [
                            x0 + hy + inset,
                            rng.random_range(y0 + hx + inset..(y1 - hx - inset).max(y0 + hx + inset + 0.01)),
                        ],
                        std::f64::consts::FRAC_PI_2,
                    ),
                    _ => (
                        [
                            x1 - hy - inset,
                            rng.random_range(y0 + hx + inset..(y1 - hx - inset).max(y0 + hx + inset + 0.01)),
                        ],
                        std::f64::consts::FRAC_PI_2,
                    ),
                };
                let solid = Solid {
                    name: format!("{}_{}_{n}", area.name, name),
                    shape,
                    pos: [pos[0], pos[1], hz],
                    yaw,
                    rgb: colour(rng, [0.2, 0.8]),
                    is_wall: false,
                };
                let fp = solid.footprint();
                // Keep a metre in front of every doorway and 0.8 m between pieces free; in the
                // corridor keep the middle clear.
                let inside = fp[0] >= x0 && fp[2] <= x1 && fp[1] >= y0 && fp[3] <= y1;
                let clear_doors = doors.iter().all(|door| !overlaps(fp, *door, 1.0));
                let clear_others = placed.iter().all(|other| !overlaps(fp, *other, 0.8));
                let corridor_ok = area.kind != AreaKind::Corridor || (fp[3] - fp[1]) < 0.7;
                if inside && clear_doors && clear_others && corridor_ok {
                    placed.push(fp);
                    new.push(solid);
                    n += 1;
                }
            }
        }
        self.solids.extend(new);
    }

    /// The doorway openings as small rectangles straddling the corridor walls.
    pub fn doorways(&self) -> Vec<Rect> {
        let mut out = Vec::new();
        let corridor = self.areas[1].rect;
        for y in [corridor[1], corridor[3]] {
            let walls: Vec<Rect> = self
                .solids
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

    /// Six goals: the lobby's reception, then rooms chosen to spread along the corridor (the
    /// farthest rooms first, so that some routes are long), each facing into its room from a
    /// point one metre past the doorway.
    fn place_goals(&mut self) {
        let lobby = self.areas[0].rect;
        let mut goals = vec![Goal {
            name: GOAL_NAMES[0].into(),
            pos: [lobby[2] / 2.0, (lobby[1] + lobby[3]) / 2.0],
            yaw: std::f64::consts::PI,
        }];
        let corridor = self.areas[1].rect;
        let doors = self.doorways();
        let rooms: Vec<&Area> = self.areas.iter().filter(|a| a.kind == AreaKind::Room).collect();
        // Rooms sorted from the far (east) end, alternating sides, every other one.
        let mut order: Vec<usize> = (0..rooms.len()).collect();
        order.sort_by(|&a, &b| rooms[b].rect[2].total_cmp(&rooms[a].rect[2]));
        let picks = [order[0], order[1], order[order.len() / 2], order[order.len() / 2 + 1], order[order.len() - 1]];
        for (name, &i) in GOAL_NAMES[1..].iter().zip(&picks) {
            let r = rooms[i].rect;
            let north = r[1] >= corridor[3] - 1e-6;
            let door = doors
                .iter()
                .filter(|d| {
                    d[0] >= r[0] - 1e-6
                        && d[2] <= r[2] + 1e-6
                        && ((d[1] + d[3]) / 2.0 - if north { r[1] } else { r[3] }).abs() < 0.5
                })
                .map(|d| (d[0] + d[2]) / 2.0)
                .next()
                .unwrap_or((r[0] + r[2]) / 2.0);
            let (y, yaw) = if north {
                (r[1] + 1.2, std::f64::consts::FRAC_PI_2)
            } else {
                (r[3] - 1.2, -std::f64::consts::FRAC_PI_2)
            };
            goals.push(Goal { name: name.to_string(), pos: [door, y], yaw });
        }
        self.goals = goals;
    }

    pub fn rooms(&self) -> usize {
        self.areas.iter().filter(|a| a.kind == AreaKind::Room).count()
    }

    /// The area containing a point, if any.
    pub fn area_at(&self, x: f64, y: f64) -> Option<&Area> {
        self.areas.iter().find(|a| x >= a.rect[0] && x <= a.rect[2] && y >= a.rect[1] && y <= a.rect[3])
    }
}
