//! Wall segments: the outer shell and wall lines with doorway gaps.

use super::Solid;

/// Wall height and thickness (m).
pub const WALL_HEIGHT: f64 = 2.5;
pub const WALL_THICKNESS: f64 = 0.2;
/// Doorway width (m): wide enough for the largest sampled body (0.4 m trunk width plus legs).
pub const DOOR_WIDTH: f64 = 1.4;

/// The outer shell's colour.
pub const OUTER_RGB: [f32; 3] = [0.6, 0.6, 0.62];

pub fn wall(name: String, x0: f64, y0: f64, x1: f64, y1: f64, rgb: [f32; 3]) -> Solid {
    let (hx, hy) =
        (((x1 - x0).abs() / 2.0).max(WALL_THICKNESS / 2.0), ((y1 - y0).abs() / 2.0).max(WALL_THICKNESS / 2.0));
    Solid {
        name,
        shape: super::Shape::Box([hx, hy, WALL_HEIGHT / 2.0]),
        pos: [(x0 + x1) / 2.0, (y0 + y1) / 2.0, WALL_HEIGHT / 2.0],
        yaw: 0.0,
        orientation: None,
        rgb,
        is_wall: true,
    }
}

/// The four outer walls of a `width` × `depth` building.
pub fn outer_shell(width: f64, depth: f64, out: &mut Vec<Solid>) {
    out.push(wall("outer_south".into(), 0.0, 0.0, width, 0.0, OUTER_RGB));
    out.push(wall("outer_north".into(), 0.0, depth, width, depth, OUTER_RGB));
    out.push(wall("outer_west".into(), 0.0, 0.0, 0.0, depth, OUTER_RGB));
    out.push(wall("outer_east".into(), width, 0.0, width, depth, OUTER_RGB));
}

/// Which way a wall line runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// Along x, at a fixed y.
    X,
    /// Along y, at a fixed x.
    Y,
}

/// A wall line at `at` from `from` to `to` along `axis`, with gaps [a, b] for doorways; its ends
/// reach `extend` past `from` and `to`, so that walls meeting at a corner close it.
#[allow(clippy::too_many_arguments)]
pub fn wall_line(
    name: &str,
    axis: Axis,
    at: f64,
    [from, to]: [f64; 2],
    gaps: &[[f64; 2]],
    extend: f64,
    rgb: [f32; 3],
    out: &mut Vec<Solid>,
) {
    let mut start = from - extend;
    let mut gaps = gaps.to_vec();
    gaps.sort_by(|a, b| a[0].total_cmp(&b[0]));
    let end = to + extend;
    for (i, [a, b]) in gaps.iter().copied().chain(std::iter::once([end, end])).enumerate() {
        if a - start > 0.05 {
            out.push(match axis {
                Axis::X => wall(format!("{name}_{i}"), start, at, a, at, rgb),
                Axis::Y => wall(format!("{name}_{i}"), at, start, at, a, rgb),
            });
        }
        start = b;
    }
}
