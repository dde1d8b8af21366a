//! An open-plan hall (a ward, a waiting area) reaching to the north wall, with bays of beds
//! between partitions along that wall, a free-standing screen and islands of furniture; a lobby
//! opening onto it from the west and rooms round the other sides.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::layout::furniture::{Kind, Piece};
use crate::layout::plan::{Plan, divide};
use crate::layout::walls::{WALL_THICKNESS, wall};
use crate::layout::{AreaKind, colour};

/// How far a bay's partitions reach out from the wall (m).
const BAY_DEPTH: f64 = 2.6;

pub fn plan(w: f64, d: f64, rng: &mut ChaCha8Rng) -> Plan {
    let lobby_width = rng.random_range(8.0..10.0);
    let lobby_y0 = rng.random_range(8.0..10.0);
    let lobby_y1 = lobby_y0 + rng.random_range(9.0..11.0);
    let hall_y0 = rng.random_range(7.0..8.5);
    let hall_x1 = w - rng.random_range(6.0..7.5);
    let hall = [lobby_width, hall_y0, hall_x1, d];
    let mut plan = Plan {
        open: vec![
            ("lobby".into(), AreaKind::Lobby, [0.0, lobby_y0, lobby_width, lobby_y1]),
            ("hall".into(), AreaKind::Hall, hall),
        ],
        ..Default::default()
    };
    divide(&mut plan.xs, [lobby_width, hall_x1], [4.0, 7.0], rng);
    divide(&mut plan.ys, [0.0, d], [4.5, 7.0], rng);
    // Bays along the north wall: partitions with a bed between each pair, its head at the wall.
    let bay_width = rng.random_range(3.2..3.8);
    let bays = rng.random_range(4..7);
    let first = rng.random_range(hall[0] + 1.5..hall_x1 - 1.5 - bays as f64 * bay_width);
    let partition_rgb = colour(rng, [0.5, 0.9]);
    for k in 0..=bays {
        let x = first + k as f64 * bay_width;
        plan.fixtures.push(wall(format!("bay_partition_{k}"), x, d - BAY_DEPTH, x, d, partition_rgb));
        if k < bays {
            let bed = Piece::new(Kind::Bed, rng);
            let centre = [x + bay_width / 2.0, d - WALL_THICKNESS / 2.0 - 0.05 - bed.half[0]];
            plan.fixtures.extend(bed.solids(&format!("bay_{k}"), centre, -std::f64::consts::FRAC_PI_2));
            plan.spots.push([x + bay_width / 2.0, d - BAY_DEPTH - 0.8]);
        }
    }
    // Places in the open hall, and a screen between two of them.
    let open_y = (hall_y0 + d - BAY_DEPTH) / 2.0;
    for share in [0.25, 0.75] {
        plan.spots.push([hall[0] + share * (hall_x1 - hall[0]), open_y]);
    }
    let screen_x = hall[0] + 0.5 * (hall_x1 - hall[0]) + rng.random_range(-2.0..2.0);
    let length = rng.random_range(3.0..4.5);
    let screen = if rng.random_bool(0.5) {
        wall("screen".into(), screen_x - length / 2.0, open_y, screen_x + length / 2.0, open_y, partition_rgb)
    } else {
        wall("screen".into(), screen_x, open_y - length / 2.0, screen_x, open_y + length / 2.0, partition_rgb)
    };
    plan.fixtures.push(screen);
    plan
}
