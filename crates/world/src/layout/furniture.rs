//! Furniture from primitives: a bed is a mattress with a headboard, a chair a seat with a back,
//! a cart a tray on legs; placed against walls, free-standing as islands, or standing out into
//! corridors.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::walls::WALL_THICKNESS;
use super::{Rect, Shape, Solid, colour, overlaps};

/// A centre against one of `rect`'s walls (`side` 0–3: south, north, west, east) for a piece of
/// half size (`hx` along the wall, `hy` out from it), and the yaw that lays it along the wall.
pub fn against_wall(rng: &mut ChaCha8Rng, rect: Rect, side: usize, hx: f64, hy: f64) -> ([f64; 2], f64) {
    let [x0, y0, x1, y1] = rect;
    let inset = WALL_THICKNESS / 2.0 + 0.05;
    match side {
        0 => ([rng.random_range(x0 + hx + inset..(x1 - hx - inset).max(x0 + hx + inset + 0.01)), y0 + hy + inset], 0.0),
        1 => ([rng.random_range(x0 + hx + inset..(x1 - hx - inset).max(x0 + hx + inset + 0.01)), y1 - hy - inset], 0.0),
        2 => (
            [x0 + hy + inset, rng.random_range(y0 + hx + inset..(y1 - hx - inset).max(y0 + hx + inset + 0.01))],
            std::f64::consts::FRAC_PI_2,
        ),
        _ => (
            [x1 - hy - inset, rng.random_range(y0 + hx + inset..(y1 - hx - inset).max(y0 + hx + inset + 0.01))],
            std::f64::consts::FRAC_PI_2,
        ),
    }
}

/// The kinds of furniture, each built from primitives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Bed,
    Chair,
    Desk,
    Counter,
    Cabinet,
    Cart,
    Plant,
    Bench,
    /// Three or four benches in a line with gaps only small bodies pass.
    BenchRow,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Bed => "bed",
            Kind::Chair => "chair",
            Kind::Desk => "desk",
            Kind::Counter => "counter",
            Kind::Cabinet => "cabinet",
            Kind::Cart => "cart",
            Kind::Plant => "plant",
            Kind::Bench => "bench",
            Kind::BenchRow => "benches",
        }
    }
}

/// The gap between the benches of a row (m): a body up to 0.4 m wide passes, the 0.3 m-radius
/// one of the reachability tests does not.
pub const SMALL_GAP: f64 = 0.45;

/// A piece in its own frame: parts (shape, centre) and its half size (x along it, y across).
pub struct Piece {
    kind: Kind,
    parts: Vec<(Shape, [f64; 3])>,
    pub half: [f64; 2],
    rgb: [f32; 3],
}

impl Piece {
    pub fn new(kind: Kind, rng: &mut ChaCha8Rng) -> Self {
        let b = |hx: f64, hy: f64, hz: f64, x: f64, y: f64, z: f64| (Shape::Box([hx, hy, hz]), [x, y, z]);
        let parts = match kind {
            // Mattress on a frame, a headboard at the −x end.
            Kind::Bed => vec![b(1.0, 0.45, 0.25, 0.0, 0.0, 0.25), b(0.04, 0.45, 0.5, -0.96, 0.0, 0.5)],
            // Seat, and a back along −y.
            Kind::Chair => vec![b(0.22, 0.22, 0.225, 0.0, 0.0, 0.225), b(0.22, 0.03, 0.25, 0.0, -0.19, 0.7)],
            Kind::Desk => {
                let hx = rng.random_range(0.55..0.8);
                vec![
                    b(hx, 0.35, 0.02, 0.0, 0.0, 0.74),
                    b(0.02, 0.33, 0.36, -hx + 0.03, 0.0, 0.36),
                    b(0.02, 0.33, 0.36, hx - 0.03, 0.0, 0.36),
                ]
            }
            Kind::Counter => vec![b(rng.random_range(0.9..1.6), 0.3, 0.52, 0.0, 0.0, 0.52)],
            Kind::Cabinet => vec![b(0.4, 0.25, 0.9, 0.0, 0.0, 0.9)],
            Kind::Cart => {
                let mut parts = vec![b(0.4, 0.25, 0.12, 0.0, 0.0, 0.7)];
                for (x, y) in [(-0.36, -0.21), (-0.36, 0.21), (0.36, -0.21), (0.36, 0.21)] {
                    parts.push((Shape::Cylinder(0.02, 0.29), [x, y, 0.29]));
                }
                parts
            }
            // A pot and the foliage above it.
            Kind::Plant => {
                vec![(Shape::Cylinder(0.18, 0.2), [0.0, 0.0, 0.2]), (Shape::Cylinder(0.3, 0.35), [0.0, 0.0, 0.75])]
            }
            Kind::Bench => vec![
                b(0.7, 0.22, 0.03, 0.0, 0.0, 0.45),
                b(0.04, 0.2, 0.21, -0.6, 0.0, 0.21),
                b(0.04, 0.2, 0.21, 0.6, 0.0, 0.21),
            ],
            Kind::BenchRow => {
                let n = rng.random_range(3..5);
                let span = n as f64 * 1.4 + (n - 1) as f64 * SMALL_GAP;
                (0..n)
                    .map(|i| b(0.7, 0.22, 0.23, -span / 2.0 + 0.7 + i as f64 * (1.4 + SMALL_GAP), 0.0, 0.23))
                    .collect()
            }
        };
        let mut half = [0f64; 2];
        for (shape, [x, y, _]) in &parts {
            let [_, [hx, hy, _]] = shape.local_bounds();
            half = [half[0].max(x.abs() + hx), half[1].max(y.abs() + hy)];
        }
        Self { kind, parts, half, rgb: colour(rng, [0.2, 0.8]) }
    }

    /// The parts placed with the piece's centre at `xy`, turned by `yaw`.
    pub fn solids(&self, name: &str, xy: [f64; 2], yaw: f64) -> Vec<Solid> {
        let (c, s) = (yaw.cos(), yaw.sin());
        self.parts
            .iter()
            .enumerate()
            .map(|(i, (shape, [x, y, z]))| Solid {
                name: format!("{name}_{}_{i}", self.kind.name()),
                shape: shape.clone(),
                pos: [xy[0] + c * x - s * y, xy[1] + s * x + c * y, *z],
                yaw,
                orientation: None,
                rgb: self.rgb,
                is_wall: false,
            })
            .collect()
    }
}

/// The bounding rectangle of some solids.
pub fn bounds(solids: &[Solid]) -> Rect {
    solids.iter().map(Solid::footprint).fold([f64::MAX, f64::MAX, f64::MIN, f64::MIN], |a, f| {
        [a[0].min(f[0]), a[1].min(f[1]), a[2].max(f[2]), a[3].max(f[3])]
    })
}

/// Furniture already placed, and the places that must stay clear.
pub struct Placer<'a> {
    openings: &'a [Rect],
    placed: Vec<Rect>,
    pub solids: Vec<Solid>,
    count: usize,
}

impl<'a> Placer<'a> {
    pub fn new(openings: &'a [Rect], keep_clear: &[Rect]) -> Self {
        Self { openings, placed: keep_clear.to_vec(), solids: Vec::new(), count: 0 }
    }

    /// Places the piece if its footprint lies inside `inside`, a metre clear of doorways and
    /// openings and `spacing` clear of other pieces.
    pub fn try_place(&mut self, area: &str, piece: &Piece, xy: [f64; 2], yaw: f64, inside: Rect, spacing: f64) -> bool {
        let solids = piece.solids(&format!("{area}_{}", self.count), xy, yaw);
        let fp = bounds(&solids);
        let within = fp[0] >= inside[0] && fp[1] >= inside[1] && fp[2] <= inside[2] && fp[3] <= inside[3];
        if !within
            || self.openings.iter().any(|o| overlaps(fp, *o, 1.0))
            || self.placed.iter().any(|p| overlaps(fp, *p, spacing))
        {
            return false;
        }
        self.placed.push(fp);
        self.solids.extend(solids);
        self.count += 1;
        true
    }

    /// Up to `count` pieces of `kinds` against the walls of `rect`, facing into it.
    pub fn along_walls(&mut self, area: &str, rect: Rect, kinds: &[Kind], count: usize, rng: &mut ChaCha8Rng) {
        let (mut n, mut tries) = (0, 0);
        while n < count && tries < 100 {
            tries += 1;
            let piece = Piece::new(kinds[rng.random_range(0..kinds.len())], rng);
            let side = rng.random_range(0..4);
            let (xy, yaw) = against_wall(rng, rect, side, piece.half[0], piece.half[1]);
            // A chair's back to the wall.
            let yaw =
                if piece.kind == Kind::Chair && (side == 1 || side == 2) { yaw + std::f64::consts::PI } else { yaw };
            if self.try_place(area, &piece, xy, yaw, rect, 0.8) {
                n += 1;
            }
        }
    }

    /// Up to `count` free-standing pieces of `kinds` in `rect`, axis-aligned, `spacing` apart.
    pub fn islands(
        &mut self,
        area: &str,
        rect: Rect,
        kinds: &[Kind],
        count: usize,
        spacing: f64,
        rng: &mut ChaCha8Rng,
    ) {
        let (mut n, mut tries) = (0, 0);
        while n < count && tries < 100 {
            tries += 1;
            let piece = Piece::new(kinds[rng.random_range(0..kinds.len())], rng);
            let yaw = if rng.random_bool(0.5) { 0.0 } else { std::f64::consts::FRAC_PI_2 };
            let reach = piece.half[0].max(piece.half[1]);
            if rect[2] - rect[0] < 2.0 * reach + 0.1 || rect[3] - rect[1] < 2.0 * reach + 0.1 {
                continue;
            }
            let xy = [
                rng.random_range(rect[0] + reach..rect[2] - reach),
                rng.random_range(rect[1] + reach..rect[3] - reach),
            ];
            if self.try_place(area, &piece, xy, yaw, rect, spacing) {
                n += 1;
            }
        }
    }
}
