//! Terrain heights as specified, and as MuJoCo sees them once written into a heightfield.

use quadnav_physics::{MjtObjBase, Model, Sim};
use quadnav_terrain::mjcf::{TERRAIN, elevations, world};
use quadnav_terrain::tile::{self, PLATFORM_HALF_WIDTH, TerrainKind, Tile};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn tile(kind: TerrainKind, d: f64) -> Tile {
    Tile::generate(kind, d, &mut ChaCha8Rng::seed_from_u64(3))
}

#[test]
fn every_tile_has_a_flat_start_platform_and_a_border_at_zero() {
    for kind in TerrainKind::ALL {
        let t = tile(kind, 1.0);
        for (x, y) in [(0.0, 0.0), (0.9, -0.9), (-0.5, 0.7)] {
            if kind != TerrainKind::Rough {
                assert_eq!(t.height_at(x, y), t.height_at(0.0, 0.0), "{kind:?} platform at ({x}, {y})");
            }
        }
        for (x, y) in [(3.999, 0.0), (0.0, -3.999), (4.5, 1.0)] {
            assert!(t.height_at(x, y).abs() < 0.02, "{kind:?} border at ({x}, {y}) is {}", t.height_at(x, y));
        }
    }
}

#[test]
fn stairs_rise_by_the_step_height_every_step() {
    for d in [0.0, 0.5, 1.0] {
        let t = tile(TerrainKind::StairsUp, d);
        let h = tile::step_height(d);
        // Walking out along +x from the platform, grid point by grid point, the robot climbs
        // one step at a time, each exactly h high and about STEP_DEPTH deep.
        let heights: Vec<f64> = (0..=30).map(|i| t.height_at(PLATFORM_HALF_WIDTH + 0.1 * i as f64, 0.0)).collect();
        let rises: Vec<f64> = heights.windows(2).map(|w| w[1] - w[0]).filter(|r| r.abs() > 1e-9).collect();
        assert!(rises.len() >= 8, "d = {d}: {} steps", rises.len());
        assert!(rises.iter().all(|r| (r - h).abs() < 1e-9), "d = {d}: rises {rises:?}, step height {h}");
        assert!(t.height_at(0.0, 0.0) < heights[30], "the centre is the bottom");
        let down = tile(TerrainKind::StairsDown, d);
        assert!((down.height_at(0.0, 0.0) + t.height_at(0.0, 0.0)).abs() < 1e-9, "down mirrors up");
    }
}

#[test]
fn slopes_have_the_specified_gradient() {
    let t = tile(TerrainKind::SlopeUp, 1.0);
    let gradient = (t.height_at(3.0, 0.0) - t.height_at(2.0, 0.0)) / 1.0;
    assert!((gradient - tile::slope_gradient(1.0)).abs() < 1e-9, "{gradient}");
}

#[test]
fn boxes_and_rough_stay_within_their_heights() {
    for d in [0.0, 1.0] {
        let b = tile(TerrainKind::Boxes, d);
        let h = tile::obstacle_height(d);
        assert!((b.max_height() - h).abs() < 1e-9 || (b.min_height() + h).abs() < 1e-9);
        assert!(b.max_height() <= h + 1e-9 && b.min_height() >= -h - 1e-9);
        let r = tile(TerrainKind::Rough, d);
        let a = tile::rough_amplitude(d);
        assert!(r.max_height() - r.min_height() <= a + 1e-9);
        assert!(r.max_height() - r.min_height() > 0.5 * a, "rough enough");
    }
    assert!(tile(TerrainKind::Flat, 1.0).heights.iter().all(|&h| h == 0.0));
}

/// Drops small cubes on a stairs tile written into MuJoCo's heightfield and checks that each
/// comes to rest at the height the tile says (orientation of rows and columns, normalization).
#[test]
fn mujoco_sees_the_heights_the_tile_has() {
    let t = tile(TerrainKind::StairsDown, 1.0);
    // Spots on the flat of a step (the grid around them is level), spread over the tile.
    let level = |x: f64, y: f64| {
        let h = t.height_at(x, y);
        [(-0.06, 0.0), (0.06, 0.0), (0.0, -0.06), (0.0, 0.06)].iter().all(|(dx, dy)| t.height_at(x + dx, y + dy) == h)
    };
    let mut spots: Vec<(f64, f64)> = Vec::new();
    for i in 0..140 {
        let (x, y) = (-3.5 + 0.05 * i as f64, 0.37 * (i % 19) as f64 - 3.3);
        if level(x, y) && spots.iter().all(|(a, b)| (a - x).hypot(b - y) > 1.0) {
            spots.push((x, y));
        }
    }
    assert!(spots.len() >= 4, "{spots:?}");
    let mut bodies = String::new();
    for (i, (x, y)) in spots.iter().enumerate() {
        let z = t.height_at(*x, *y) + 0.1;
        bodies += &format!(
            "<body name='ball{i}' pos='{x} {y} {z}'><freejoint/><geom type='box' size='0.03 0.03 0.03'/></body>"
        );
    }
    let xml = format!("<mujoco>{}<worldbody>{bodies}</worldbody></mujoco>", world());
    let model = Model::from_mjcf(&xml).unwrap();
    let mut sim = Sim::new(&model);
    let hfield = model.id(MjtObjBase::mjOBJ_HFIELD, TERRAIN).unwrap();
    sim.set_hfield(hfield, &elevations(&t));
    for _ in 0..600 {
        sim.step().unwrap();
    }
    for (i, (x, y)) in spots.iter().enumerate() {
        let body = model.body_id(&format!("ball{i}")).unwrap();
        let z = sim.body_pos(body)[2];
        let expected = t.height_at(*x, *y) + 0.03;
        assert!((z - expected).abs() < 0.01, "cube at ({x}, {y}) rests at {z}, tile says {expected}");
    }
}
