//! A ring corridor around a core of rooms, rooms between it and the outer walls, and a lobby in
//! the deeper south band opening onto the ring.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::layout::AreaKind;
use crate::layout::plan::{Plan, divide};

pub fn plan(w: f64, d: f64, rng: &mut ChaCha8Rng) -> Plan {
    let band = rng.random_range(5.0..6.5);
    let south = rng.random_range(8.0..9.5);
    let width = rng.random_range(2.4..3.0);
    let (x0, x1, y0, y1) = (band, w - band, south, d - band);
    let core = [x0 + width, y0 + width, x1 - width, y1 - width];
    let lobby_width = rng.random_range(9.0..12.0);
    let lobby_x = rng.random_range(x0 + 2.0..x1 - 2.0 - lobby_width);
    let mut plan = Plan {
        open: vec![
            ("lobby".into(), AreaKind::Lobby, [lobby_x, 0.0, lobby_x + lobby_width, y0]),
            ("ring_south".into(), AreaKind::Corridor, [x0, y0, x1, core[1]]),
            ("ring_north".into(), AreaKind::Corridor, [x0, core[3], x1, y1]),
            ("ring_west".into(), AreaKind::Corridor, [x0, core[1], core[0], core[3]]),
            ("ring_east".into(), AreaKind::Corridor, [core[2], core[1], x1, core[3]]),
        ],
        // The core in two rows, both on the ring.
        ys: vec![(core[1] + core[3]) / 2.0],
        spots: vec![
            [(x0 + core[0]) / 2.0, (y0 + core[1]) / 2.0],
            [(x1 + core[2]) / 2.0, (y0 + core[1]) / 2.0],
            [(x0 + core[0]) / 2.0, (y1 + core[3]) / 2.0],
            [(x1 + core[2]) / 2.0, (y1 + core[3]) / 2.0],
        ],
        ..Default::default()
    };
    divide(&mut plan.xs, [core[0], core[2]], [4.5, 7.5], rng);
    plan
}
