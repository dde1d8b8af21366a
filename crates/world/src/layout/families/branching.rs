//! A lobby at the west end and a main corridor east from it, with branch corridors off it (T
//! junctions) and a turn at its far end (an L), rooms in the blocks between.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::layout::AreaKind;
use crate::layout::plan::{Plan, divide};

pub fn plan(w: f64, d: f64, rng: &mut ChaCha8Rng) -> Plan {
    let lobby_width = rng.random_range(9.0..11.0);
    let lobby_y0 = rng.random_range(9.0..11.0);
    let lobby_y1 = lobby_y0 + rng.random_range(10.0..12.0);
    let main_width = rng.random_range(2.6..3.2);
    let main_y = rng.random_range(lobby_y0 + 2.0..lobby_y1 - 2.0 - main_width);
    let main_end = w - rng.random_range(6.0..7.5);
    let (main_y0, main_y1) = (main_y, main_y + main_width);
    let mut plan = Plan {
        open: vec![
            ("lobby".into(), AreaKind::Lobby, [0.0, lobby_y0, lobby_width, lobby_y1]),
            ("main_corridor".into(), AreaKind::Corridor, [lobby_width, main_y0, main_end, main_y1]),
        ],
        ..Default::default()
    };
    // A branch north or south off the main corridor, from its side to a room's depth short of
    // the outer wall.
    let branch = |x: f64, width: f64, north: bool, rng: &mut ChaCha8Rng| {
        let short = rng.random_range(4.5..6.5);
        if north { [x, main_y1, x + width, d - short] } else { [x, short, x + width, main_y0] }
    };
    // The turn at the far end.
    let turn_width = rng.random_range(2.2..2.6);
    let turn_north = rng.random_bool(0.5);
    let turn = branch(main_end - turn_width, turn_width, turn_north, rng);
    plan.open.push(("end_corridor".into(), AreaKind::Corridor, turn));
    plan.spots.push([main_end - turn_width / 2.0, (main_y0 + main_y1) / 2.0]);
    plan.spots.push([main_end - turn_width / 2.0, if turn_north { turn[3] - 1.2 } else { turn[1] + 1.2 }]);
    // Two branches, the first on the side away from the turn.
    let first_x = rng.random_range(lobby_width + 5.0..lobby_width + 8.0);
    let second_x = rng.random_range(first_x + 9.0..main_end - turn_width - 8.0);
    let mut rooms_from = lobby_width;
    for (i, (x, north)) in [(first_x, !turn_north), (second_x, rng.random_bool(0.5))].into_iter().enumerate() {
        let width = rng.random_range(2.2..2.8);
        let rect = branch(x, width, north, rng);
        plan.open.push((format!("branch_{i}"), AreaKind::Corridor, rect));
        plan.spots.push([x + width / 2.0, (main_y0 + main_y1) / 2.0]);
        plan.spots.push([x + width / 2.0, if north { rect[3] - 1.2 } else { rect[1] + 1.2 }]);
        divide(&mut plan.xs, [rooms_from, x], [4.0, 7.0], rng);
        rooms_from = x + width;
    }
    divide(&mut plan.xs, [rooms_from, main_end - turn_width], [4.0, 7.0], rng);
    // Front rooms on the main corridor, back rooms behind them.
    plan.ys.push(main_y1 + rng.random_range(5.0..7.0));
    plan.ys.push(main_y0 - rng.random_range(4.5..6.0));
    plan
}
