//! Three wings joined at a central lobby: a wide one west, a narrow one east, one north, each a
//! corridor of its own width with a row of rooms on either side and rooms across its far end;
//! rooms south of the lobby open onto it, and courtyards lie between the wings.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::layout::AreaKind;
use crate::layout::plan::{Plan, divide};

pub fn plan(w: f64, d: f64, rng: &mut ChaCha8Rng) -> Plan {
    let lobby_width = rng.random_range(11.0..13.0);
    let lobby_depth = rng.random_range(10.0..12.0);
    let lx = rng.random_range(18.0..22.0);
    let ly = rng.random_range(5.0..6.5);
    let lobby = [lx, ly, lx + lobby_width, ly + lobby_depth];
    let (west_width, east_width, north_width) =
        (rng.random_range(3.2..3.6), rng.random_range(1.9..2.1), rng.random_range(2.4..2.8));
    let west_y = rng.random_range(ly + 1.0..lobby[3] - 1.0 - west_width);
    let east_y = rng.random_range(ly + 1.0..lobby[3] - 1.0 - east_width);
    let north_x = rng.random_range(lx + 1.0..lobby[2] - 1.0 - north_width);
    let west = [rng.random_range(5.0..6.5), west_y, lx, west_y + west_width];
    let east = [lobby[2], east_y, w - rng.random_range(5.0..6.5), east_y + east_width];
    let north = [north_x, lobby[3], north_x + north_width, d - rng.random_range(4.5..5.5)];
    // Each wing's rows of rooms, 5–6.5 m deep; where a row's back comes within 3 m of the
    // lobby's side it reaches out to that side or 3 m past it (no sliver rooms). The rest of
    // each corner is a courtyard.
    let mut depth = || rng.random_range(5.0..6.5);
    let snap = |edge: f64, to: f64, outward: f64| match (edge - to).abs() < 3.0 {
        false => edge,
        true if (to - edge) * outward > 0.0 => to,
        true => to + 3.0 * outward,
    };
    let (west_south, west_north) = (snap(west[1] - depth(), ly, -1.0), snap(west[3] + depth(), lobby[3], 1.0));
    let (east_south, east_north) = (snap(east[1] - depth(), ly, -1.0), snap(east[3] + depth(), lobby[3], 1.0));
    let (north_west, north_east) = (snap(north[0] - depth(), lx, -1.0), snap(north[2] + depth(), lobby[2], 1.0));
    let courtyards = [
        [0.0, 0.0, lx, west_south],
        [0.0, west_north, north_west, d],
        [north_east, east_north, w, d],
        [lobby[2], 0.0, w, east_south],
    ];
    let mut plan = Plan {
        open: vec![
            ("lobby".into(), AreaKind::Lobby, lobby),
            ("west_wing".into(), AreaKind::Corridor, west),
            ("east_wing".into(), AreaKind::Corridor, east),
            ("north_wing".into(), AreaKind::Corridor, north),
        ],
        spots: vec![
            [west[0] + 1.2, (west[1] + west[3]) / 2.0],
            [east[2] - 1.2, (east[1] + east[3]) / 2.0],
            [(north[0] + north[2]) / 2.0, north[3] - 1.2],
            [(north[0] + north[2]) / 2.0, lobby[3] - 1.0],
        ],
        outside: courtyards.into_iter().filter(|r| r[2] - r[0] > 1.0 && r[3] - r[1] > 1.0).collect(),
        ..Default::default()
    };
    divide(&mut plan.xs, [west[0], lx], [4.0, 7.0], rng);
    divide(&mut plan.xs, [lobby[2], east[2]], [4.0, 7.0], rng);
    divide(&mut plan.ys, [lobby[3], north[3]], [4.0, 7.0], rng);
    plan
}
