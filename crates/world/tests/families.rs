//! The layout families: the invariants every family keeps, and what sets the new ones apart.

use quadnav_world::layout::{AreaKind, Family, Rect};
use quadnav_world::{Building, BuildingConfig, OccupancyGrid};

fn building(family: Family, seed: u64) -> Building {
    Building::generate(seed, BuildingConfig::new(family))
}

fn contains(r: Rect, p: [f64; 2]) -> bool {
    p[0] >= r[0] && p[0] <= r[2] && p[1] >= r[1] && p[1] <= r[3]
}

fn centre(r: Rect) -> [f64; 2] {
    [(r[0] + r[2]) / 2.0, (r[1] + r[3]) / 2.0]
}

#[test]
fn families_are_named_listed_and_parsed() {
    assert_eq!(Family::ALL.len(), 5);
    for family in Family::ALL {
        assert_eq!(family.to_string().parse::<Family>(), Ok(family));
        assert!(!family.description().is_empty());
    }
    let error = "maze".parse::<Family>().unwrap_err();
    assert!(error.contains("'maze'"), "{error}");
    for name in ["corridor", "branching", "ring", "hall", "wings"] {
        assert!(error.contains(name), "{error}");
    }
}

#[test]
fn every_family_keeps_the_invariants() {
    for family in Family::ALL {
        for seed in 0..3 {
            let b = building(family, seed);
            let at = format!("{family} seed {seed}");
            assert_eq!(b.goals.len(), 6, "{at}");
            assert_eq!(b.areas[0].kind, AreaKind::Lobby, "{at}");
            let grid = OccupancyGrid::new(&b, 0.1);
            let body = grid.inflated(0.3);
            let free = body.occupied.iter().filter(|o| !**o).count();
            let connected = body.connected_cells(b.goals[0].pos).len();
            assert!(connected as f64 > 0.9 * free as f64, "{at}: {connected} of {free} free cells connected");
            // Goals clear of furniture by more than the evaluation's 0.4 m inflation.
            let evaluation = grid.inflated(0.4);
            for goal in &b.goals {
                assert!(
                    evaluation.is_free(goal.pos[0], goal.pos[1]),
                    "{at}: {} at {:?} in an obstacle",
                    goal.name,
                    goal.pos
                );
            }
            let mut farthest: f64 = 0.0;
            for (i, from) in b.goals.iter().enumerate() {
                let dist = body.distances_from(from.pos[0], from.pos[1]);
                for to in &b.goals {
                    let d = dist[body.cell(to.pos[0], to.pos[1]).unwrap()];
                    assert!(d.is_finite(), "{at}: {} unreachable from {}", to.name, from.name);
                    if i == 0 {
                        farthest = farthest.max(d);
                    }
                }
            }
            assert!(farthest > 20.0, "{at}: the farthest goal is {farthest:.1} m from the reception");
            assert_eq!(serde_json::to_string(&b).unwrap(), serde_json::to_string(&building(family, seed)).unwrap());
        }
        assert_ne!(
            serde_json::to_string(&building(family, 0).solids).unwrap(),
            serde_json::to_string(&building(family, 1).solids).unwrap(),
            "{family}"
        );
    }
}

const NEW: [Family; 4] = [Family::Branching, Family::Ring, Family::Hall, Family::Wings];

#[test]
fn goals_stand_inside_rooms_away_from_doors_and_at_junctions_or_in_halls() {
    for family in NEW {
        for seed in 0..3 {
            let b = building(family, seed);
            let area = |p: [f64; 2]| b.areas.iter().find(|a| contains(a.rect, p)).unwrap();
            let from_doors = |p: [f64; 2]| {
                b.openings.iter().map(|o| (centre(*o)[0] - p[0]).hypot(centre(*o)[1] - p[1])).fold(f64::MAX, f64::min)
            };
            let in_rooms = b.goals.iter().filter(|g| area(g.pos).kind == AreaKind::Room && from_doors(g.pos) > 1.5);
            assert!(in_rooms.count() >= 3, "{family} seed {seed}: {:?}", b.goals);
            let elsewhere = b.goals[1..].iter().filter(|g| area(g.pos).kind != AreaKind::Room);
            assert!(elsewhere.count() >= 2, "{family} seed {seed}: {:?}", b.goals);
        }
    }
}

#[test]
fn rooms_vary_in_size_and_some_have_two_doors() {
    for family in NEW {
        let b = building(family, 0);
        let rooms: Vec<Rect> = b.areas.iter().filter(|a| a.kind == AreaKind::Room).map(|a| a.rect).collect();
        assert!(rooms.len() >= 8, "{family}: {} rooms", rooms.len());
        let sizes: Vec<f64> = rooms.iter().map(|r| (r[2] - r[0]) * (r[3] - r[1])).collect();
        let (small, large) = sizes.iter().fold((f64::MAX, 0f64), |(s, l), &a| (s.min(a), l.max(a)));
        assert!(large > 2.0 * small, "{family}: rooms {small:.0}–{large:.0} m²");
        // A doorway lies on a room's edge when its middle is within the wall's thickness of it.
        let doors = |r: Rect| {
            b.openings
                .iter()
                .filter(|o| {
                    let [x, y] = centre(**o);
                    contains([r[0] - 0.15, r[1] - 0.15, r[2] + 0.15, r[3] + 0.15], [x, y])
                        && !contains([r[0] + 0.15, r[1] + 0.15, r[2] - 0.15, r[3] - 0.15], [x, y])
                })
                .count()
        };
        assert!(rooms.iter().all(|&r| doors(r) >= 1), "{family}: a room without a doorway");
        assert!(rooms.iter().any(|&r| doors(r) >= 2), "{family}: no room with two doorways");
    }
}

#[test]
fn furniture_of_several_shapes_some_in_the_way_some_gaps_for_small_bodies() {
    for family in NEW {
        let b = building(family, 0);
        let furniture: Vec<_> = b.solids.iter().filter(|s| !s.is_wall).collect();
        for kind in ["bed", "chair", "desk", "cart", "plant", "bench"] {
            assert!(furniture.iter().any(|s| s.name.contains(&format!("_{kind}_"))), "{family}: no {kind}");
        }
        // Along corridors every piece leaves a metre beside it; some stand off their wall.
        let mut standing_out = 0;
        for corridor in b.areas.iter().filter(|a| a.kind == AreaKind::Corridor) {
            let [x0, y0, x1, y1] = corridor.rect;
            let along_x = x1 - x0 >= y1 - y0;
            for s in furniture.iter().filter(|s| contains(corridor.rect, [s.pos[0], s.pos[1]])) {
                let f = s.footprint();
                let (before, after) = if along_x { (f[1] - y0, y1 - f[3]) } else { (f[0] - x0, x1 - f[2]) };
                let passage = before.max(after) - 0.1;
                assert!(passage >= 1.0, "{family}: {} leaves {passage:.2} m", s.name);
                if before.min(after) - 0.1 > 0.3 {
                    standing_out += 1;
                }
            }
        }
        // In halls, islands stand in the open.
        for hall in b.areas.iter().filter(|a| a.kind == AreaKind::Hall) {
            let [x0, y0, x1, y1] = hall.rect;
            let islands = furniture
                .iter()
                .map(|s| s.footprint())
                .filter(|f| f[0] - x0 > 1.5 && x1 - f[2] > 1.5 && f[1] - y0 > 1.5 && y1 - f[3] > 1.5);
            standing_out += islands.count();
        }
        assert!(standing_out > 0, "{family}: nothing stands in the way");
        // Between the benches of a row a body of 0.1 m radius passes on the 10 cm grid, one of 0.3 m
        // does not.
        let grid = OccupancyGrid::new(&b, 0.1);
        let (small, large) = (grid.inflated(0.1), grid.inflated(0.3));
        let benches: Vec<_> = furniture.iter().filter(|s| s.name.contains("_benches_")).collect();
        let gap = benches.windows(2).find_map(|pair| {
            let (a, c) = (pair[0].footprint(), pair[1].footprint());
            let middle = [(pair[0].pos[0] + pair[1].pos[0]) / 2.0, (pair[0].pos[1] + pair[1].pos[1]) / 2.0];
            let apart = (c[0] - a[2]).max(c[1] - a[3]);
            (pair[0].name.rsplit_once('_').map(|n| n.0) == pair[1].name.rsplit_once('_').map(|n| n.0)
                && apart > 0.3
                && apart < 0.6)
                .then_some(middle)
        });
        let gap = gap.unwrap_or_else(|| panic!("{family}: no bench row"));
        assert!(small.is_free(gap[0], gap[1]) && !large.is_free(gap[0], gap[1]), "{family}: the gap at {gap:?}");
    }
}
