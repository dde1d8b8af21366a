//! The building, its grid, the camera, the depth scan and collision counting.

use quadnav_robots::external::resolve;
use quadnav_world::mjcf::{RenderSettings, world_mjcf};
use quadnav_world::occupancy::ClearanceMap;
use quadnav_world::sensors::{
    CollisionCounter, Fisheye, MAX_RANGE, VERTICAL_FOV, depth_scan, fisheye_ray, scan_obstacles,
};
use quadnav_world::{Building, BuildingConfig, Family, OccupancyGrid, Scene};

fn building(seed: u64) -> Building {
    Building::generate(seed, BuildingConfig::default())
}

#[test]
fn the_default_building_is_large_with_ten_rooms_and_six_reachable_goals() {
    for seed in 0..5 {
        let b = building(seed);
        assert!(b.config.width >= 40.0 && b.config.depth >= 30.0);
        assert!(b.rooms() >= 10, "seed {seed}: {} rooms", b.rooms());
        assert_eq!(b.goals.len(), 6);
        // Free for a body of 0.3 m radius (the largest sampled trunk's half width plus legs).
        let grid = OccupancyGrid::new(&b, 0.1).inflated(0.3);
        let starts = grid.connected_cells(b.goals[0].pos);
        let free = grid.occupied.iter().filter(|o| !**o).count();
        assert!(
            starts.len() as f64 > 0.9 * free as f64,
            "seed {seed}: {} of {free} free cells connected",
            starts.len()
        );
        let dist = grid.distances_from(b.goals[0].pos[0], b.goals[0].pos[1]);
        let mut longest: f64 = 0.0;
        for goal in &b.goals {
            let d = dist[grid.cell(goal.pos[0], goal.pos[1]).unwrap()];
            assert!(d.is_finite(), "seed {seed}: {} unreachable", goal.name);
            longest = longest.max(d);
        }
        assert!(longest > 30.0, "seed {seed}: the farthest goal is only {longest:.1} m away");
        let path = grid.path(b.goals[0].pos, b.goals[1].pos).unwrap();
        assert!(path.iter().all(|p| grid.is_free(p[0], p[1])));
    }
}

#[test]
fn a_seed_makes_the_same_building_and_another_seed_another() {
    let settings = RenderSettings::default();
    assert_eq!(world_mjcf(&building(3), settings).unwrap(), world_mjcf(&building(3), settings).unwrap());
    assert_ne!(world_mjcf(&building(3), settings).unwrap(), world_mjcf(&building(4), settings).unwrap());
}

#[test]
fn the_fisheye_maps_ahead_to_the_centre_and_85_degrees_to_the_rim() {
    let ahead = fisheye_ray(96, 170.0, 48.0, 48.0).unwrap();
    assert!((ahead[0] - 1.0).abs() < 1e-9);
    // The rim on the right: 85° off the axis, toward −y (the robot's right).
    let side = fisheye_ray(96, 170.0, 96.0, 48.0).unwrap();
    let angle = side[0].acos().to_degrees();
    assert!((angle - 85.0).abs() < 1e-6 && side[1] < 0.0, "{angle} {side:?}");
    assert!(fisheye_ray(96, 170.0, 95.0, 2.0).is_none(), "corners are outside the circle");
}

fn mean_difference(a: &image::RgbImage, b: &image::RgbImage) -> f64 {
    a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| (f64::from(*x) - f64::from(*y)).abs()).sum::<f64>()
        / a.as_raw().len() as f64
}

#[test]
fn goal_images_differ_and_nearby_views_are_alike() {
    let b = building(0);
    let goals = b.goals.clone();
    let mut scene = Scene::new(b, &resolve("go2").unwrap(), RenderSettings::default()).unwrap();
    let mut camera = Fisheye::paper(scene.robot.sim()).unwrap();
    let mut images = Vec::new();
    for goal in &goals {
        scene.place(goal.pos, goal.yaw);
        let pose = scene.camera_pose();
        images.push(camera.render(scene.robot.sim_mut(), pose).unwrap());
    }
    for i in 0..images.len() {
        for j in i + 1..images.len() {
            let d = mean_difference(&images[i], &images[j]);
            assert!(d > 8.0, "goals {i} and {j} look alike: mean difference {d:.1}");
        }
    }
    scene.place([goals[1].pos[0] + 0.05, goals[1].pos[1]], goals[1].yaw + 0.02);
    let pose = scene.camera_pose();
    let nearby = camera.render(scene.robot.sim_mut(), pose).unwrap();
    let d = mean_difference(&nearby, &images[1]);
    assert!(d < 4.0, "5 cm and 1° away the view changed by {d:.1}");
}

#[test]
fn goal_images_differ_in_every_family() {
    for family in Family::ALL.into_iter().filter(|f| *f != Family::Corridor) {
        let b = Building::generate(0, BuildingConfig::new(family));
        let goals = b.goals.clone();
        let mut scene = Scene::new(b, &resolve("go2").unwrap(), RenderSettings::default()).unwrap();
        let mut camera = Fisheye::paper(scene.robot.sim()).unwrap();
        let images: Vec<_> = goals.iter().map(|g| scene.view(&mut camera, g.pos, g.yaw).unwrap()).collect();
        for i in 0..images.len() {
            for j in i + 1..images.len() {
                let d = mean_difference(&images[i], &images[j]);
                assert!(d > 8.0, "{family}: goals {i} and {j} look alike: mean difference {d:.1}");
            }
        }
    }
}

#[test]
fn the_depth_scan_sees_walls_at_their_distance() {
    let b = building(0);
    let lobby = b.areas[0].rect;
    let mut scene = Scene::new(b, &resolve("go2").unwrap(), RenderSettings::default()).unwrap();
    // Facing the lobby's west wall (x = 0) from 2 m away, in a stretch with no furniture.
    scene.place([2.0, (lobby[1] + lobby[3]) / 2.0 + 0.5], std::f64::consts::PI);
    let pose = scene.camera_pose();
    let scan = depth_scan(scene.robot.sim_mut(), pose);
    assert_eq!(scan.len(), 160);
    // The middle columns of the row nearest the horizon look straight at the wall.
    let straight = scan[4 * 16 + 7].min(scan[4 * 16 + 8]);
    let expected = pose.eye[0] - 0.1;
    assert!((f64::from(straight) - expected).abs() < 0.15, "{straight} vs {expected}");
    assert!(scan.iter().all(|&d| d > 0.0 && f64::from(d) <= MAX_RANGE));
    // As obstacles in the camera's frame: the wall straight ahead, and none of the floor the
    // rays below the horizon reach.
    let obstacles = scan_obstacles(&scan, pose);
    let ahead = obstacles.iter().filter(|o| o[1].abs() < 0.2).map(|o| o[0]).fold(f64::INFINITY, f64::min);
    assert!((ahead - expected).abs() < 0.15, "{ahead} vs {expected}");
    let floor_reach = pose.eye[2] / (VERTICAL_FOV / 2.0 - VERTICAL_FOV / 20.0).to_radians().tan();
    assert!(obstacles.len() < scan.len(), "{} obstacles: the floor among them", obstacles.len());
    assert!(obstacles.iter().all(|o| o[0].hypot(o[1]) > floor_reach + 0.1), "a floor hit counted");
}

#[test]
fn a_scripted_bump_into_a_wall_counts_once() {
    let b = building(0);
    let lobby = b.areas[0].rect;
    let robot = resolve("go2").unwrap();
    let mut scene = Scene::new(b, &robot, RenderSettings::default()).unwrap();
    let y = (lobby[1] + lobby[3]) / 2.0 + 0.5;
    scene.place([0.6, y], std::f64::consts::PI);
    let feet = *scene.robot.foot_geoms();
    let mut counter = CollisionCounter::new(scene.robot.sim(), &feet, &scene.floor_geoms);
    let pose = *scene.robot.default_pose();
    for step in 0..400 {
        if step < 100 {
            // Shove the trunk toward the wall (−x) a little every step.
            scene.robot.push([-0.05, 0.0, 0.0]);
        }
        scene.robot.step(&pose).unwrap();
        counter.update(scene.robot.sim());
    }
    assert_eq!(counter.count, 1, "hits: {:?}", counter.hits);
}

#[test]
fn any_robot_joins_the_building_with_its_camera_at_its_own_height() {
    let b = building(1);
    let goal = b.goals[2].clone();
    let mut heights = Vec::new();
    for name in ["go2", "a1", "seed:11", "seed:12"] {
        let mut scene = Scene::new(b.clone(), &resolve(name).unwrap(), RenderSettings::default()).unwrap();
        scene.place(goal.pos, goal.yaw);
        let pose = scene.camera_pose();
        assert!((pose.yaw - goal.yaw).abs() < 1e-6, "{name}");
        heights.push(pose.eye[2]);
    }
    let spread = heights.iter().cloned().fold(f64::MIN, f64::max) - heights.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 0.03, "camera heights {heights:?}");
}

#[test]
fn the_nearest_occupied_point_is_across_a_face_or_on_a_corner() {
    // 2 m × 2 m at 0.1 m; one wall cell column at x = 1.0–1.1 m for y = 0–1.0 m.
    let mut grid =
        OccupancyGrid { resolution: 0.1, origin: [0.0, 0.0], cols: 20, rows: 20, occupied: vec![false; 400] };
    for r in 0..10 {
        grid.occupied[r * 20 + 10] = true;
    }
    let near = |p: [f64; 2], reach: f64| grid.nearest_occupied_point(p, reach);
    let across = near([0.8, 0.45], 0.5).unwrap();
    assert!((across[0] - 1.0).abs() < 1e-12 && (across[1] - 0.45).abs() < 1e-12, "{across:?}");
    let corner = near([0.9, 1.2], 0.5).unwrap();
    assert!((corner[0] - 1.0).abs() < 1e-12 && (corner[1] - 1.0).abs() < 1e-12, "{corner:?}");
    assert_eq!(near([0.3, 0.45], 0.5), None, "0.7 m away, out of reach");
}

/// A 3 m × 8 m room at 0.1 m, walled on its long sides by the grid's edge, with a wall across
/// it at x = 4.0–4.1 m that leaves a door `door` cells wide at its south end.
fn room_with_a_door(door: usize) -> OccupancyGrid {
    let (cols, rows) = (80, 30);
    let mut grid =
        OccupancyGrid { resolution: 0.1, origin: [0.0, 0.0], cols, rows, occupied: vec![false; cols * rows] };
    for r in door..rows {
        grid.occupied[r * cols + 40] = true;
    }
    grid
}

#[test]
fn clearance_is_the_distance_to_the_nearest_obstacle() {
    let open = room_with_a_door(30);
    let clearance = ClearanceMap::new(&open);
    // Half a cell from the edge at the edge, 1.5 m in the middle of the 3 m room.
    assert!((clearance.at(1.05, 0.05) - 0.05).abs() < 1e-9);
    assert!((clearance.at(4.05, 1.45) - 1.45).abs() < 1e-9, "{}", clearance.at(4.05, 1.45));
    assert_eq!(clearance.at(-1.0, 0.0), 0.0, "off the grid");
    let walled = room_with_a_door(10);
    let clearance = ClearanceMap::new(&walled);
    assert_eq!(clearance.at(4.05, 2.05), 0.0, "on the wall");
    // Measured between cell centres: six cells straight west of the wall.
    assert!((clearance.at(3.45, 2.05) - 0.6).abs() < 1e-9);
    // A pillar of one cell: 0.3 m across and 0.4 m up is 0.5 m, within the chamfer's 8 %.
    let mut pillar = room_with_a_door(30);
    pillar.occupied[15 * 80 + 20] = true;
    let diagonal = ClearanceMap::new(&pillar).at(2.35, 1.95);
    assert!((0.5 - 1e-9..0.54).contains(&diagonal), "{diagonal}");
}

#[test]
fn a_centred_path_keeps_off_the_walls_where_there_is_room_and_still_takes_a_narrow_door() {
    let grid = room_with_a_door(30);
    let clearance = ClearanceMap::new(&grid);
    // Both ends 0.15 m from the south wall: the shortest path runs along it.
    let (from, to) = ([1.05, 0.15], [7.05, 0.15]);
    let shortest = grid.path(from, to).unwrap();
    let centred = clearance.centred_path(from, to).unwrap();
    let widest = |path: &[[f64; 2]]| path.iter().map(|p| clearance.at(p[0], p[1])).fold(0.0, f64::max);
    assert!(widest(&shortest) < 0.25, "the shortest path hugs the wall: {}", widest(&shortest));
    assert!(widest(&centred) >= 0.45, "the centred path moves out: {}", widest(&centred));
    let length = |path: &[[f64; 2]]| path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum::<f64>();
    assert!(length(&centred) < 1.3 * length(&shortest), "{} against {}", length(&centred), length(&shortest));
    let close = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < 0.1;
    assert!(close(centred[0], from) && close(*centred.last().unwrap(), to));
    assert!(centred.iter().all(|p| grid.is_free(p[0], p[1])));
    // A door two cells wide in the cross wall: the only way through, taken.
    let walled = room_with_a_door(2);
    let through = ClearanceMap::new(&walled).centred_path([1.0, 2.0], [7.0, 2.0]).unwrap();
    assert!(through.iter().any(|p| (p[0] - 4.05).abs() < 0.06 && p[1] < 0.2), "through the door");
    assert!(through.iter().all(|p| walled.is_free(p[0], p[1])));
    let shut = room_with_a_door(0);
    assert!(ClearanceMap::new(&shut).centred_path([1.0, 2.0], [7.0, 2.0]).is_none(), "no door, no path");
}

/// FNV-1a (64 bit), written out here: a hash whose value no Rust release changes, unlike std's
/// `DefaultHasher`.
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

#[test]
fn the_corridor_plan_is_the_one_the_shipped_planner_was_trained_in() {
    let settings = RenderSettings { ceiling_lights: true, ..Default::default() };
    let hashes: Vec<(u64, u64)> = (0..4)
        .map(|seed| {
            let b = building(seed);
            let plan = serde_json::to_string(&(&b.areas, &b.solids, &b.goals)).unwrap();
            (fnv1a(&plan), fnv1a(&world_mjcf(&b, settings).unwrap()))
        })
        .collect();
    // The corridor plan, seeds 0–3 (the shipped planner's training buildings): its areas, solids and
    // goals, and its MJCF with the ceiling lights on (the plan's hashes are those of the
    // training; the MJCF's changed with the coarser tessellation, which moves no wall).
    let recorded = [
        (0xd540_fe84_6ea4_1aea, 0x8c76_6b44_557b_2dcc),
        (0xac02_7317_b016_355f, 0xa1da_6f2f_9ea4_70bf),
        (0xbc9c_a5f2_94aa_31c5, 0x4390_2664_3eda_f0fd),
        (0x48a2_ff7f_27fc_1741, 0x291f_1c67_70e8_8756),
    ];
    assert_eq!(hashes, recorded);
}

/// The CLI's two-room fixture: a box floor, walls with a doorway, a crate, a column, a box turned
/// by 30°, a mesh pyramid, a beam overhead and a rug that collides with nothing.
fn two_rooms() -> Building {
    let fixtures = concat!(env!("CARGO_MANIFEST_DIR"), "/../cli/tests/fixtures");
    let (scene, goals) = (format!("{fixtures}/two_rooms.xml"), format!("{fixtures}/two_rooms_goals.json"));
    Building::from_scene(std::path::Path::new(&scene), std::path::Path::new(&goals)).unwrap()
}

#[test]
fn a_scene_of_ones_own_is_a_building_with_its_grid_at_body_height() {
    let b = two_rooms();
    assert_eq!((b.family(), b.generated_seed(), b.goals.len()), (None, None, 3));
    assert_eq!(b.extent(), [-0.5, -0.5, 10.5, 5.5]);
    let grid = OccupancyGrid::new(&b, 0.1);
    assert_eq!(grid.origin, [-0.5, -0.5]);
    for (what, x, y) in [
        ("the crate", 2.5, 1.2),
        ("the column", 7.5, 3.6),
        ("the turned box's corner", 8.3 + 0.4 * 0.866 - 0.05, 1.3 + 0.4 * 0.5 - 0.05),
        ("the pyramid", 6.5, 1.2),
        ("the dividing wall", 5.0, 1.0),
        ("off the floor", -0.3, 2.0),
    ] {
        assert!(!grid.is_free(x, y), "{what} at ({x}, {y})");
    }
    for (what, x, y) in [("under the beam", 2.5, 2.5), ("on the rug", 2.5, 3.6), ("in the doorway", 5.0, 2.5)] {
        assert!(grid.is_free(x, y), "{what} at ({x}, {y})");
    }
    // The robot's model compiles with it, the floor counted as floor, and sees the crate.
    let mut scene = Scene::new(b, &resolve("go2").unwrap(), RenderSettings::default()).unwrap();
    assert_eq!(scene.floor_geoms.len(), 1);
    let mut camera = Fisheye::paper(scene.robot.sim()).unwrap();
    let facing_crate = scene.view(&mut camera, [1.2, 1.2], 0.0).unwrap();
    let facing_wall = scene.view(&mut camera, [1.2, 1.2], std::f64::consts::PI).unwrap();
    assert_ne!(facing_crate.as_raw(), facing_wall.as_raw());
}

/// Pixels of two RGB buffers that differ, within columns `columns` of `width`-wide rows.
fn differing_pixels(a: &[u8], b: &[u8], width: usize, columns: std::ops::Range<usize>) -> usize {
    a.chunks(3).zip(b.chunks(3)).enumerate().filter(|(i, (p, q))| columns.contains(&(i % width)) && p != q).count()
}

#[test]
fn culling_the_building_per_view_changes_no_pixel() {
    use quadnav_physics::render::Renderer;
    use quadnav_world::mjcf::BUILDING_GROUP;
    let b = Building::generate(1, BuildingConfig::new(Family::Hall));
    let goals = b.goals.clone();
    let mut scene = Scene::new(b, &resolve("go2").unwrap(), RenderSettings::default()).unwrap();
    let mut every = Renderer::new(scene.robot.sim(), 48, 48).unwrap();
    let mut culled = Renderer::new(scene.robot.sim(), 48, 48).unwrap();
    culled.cull_static_groups(scene.robot.sim_mut(), &[BUILDING_GROUP]).unwrap();
    for goal in &goals {
        scene.place(goal.pos, goal.yaw);
        let eye = scene.camera_pose().eye;
        let heading = goal.yaw.to_degrees();
        for (azimuth, elevation) in [(0.0, 0.0), (90.0, 0.0), (-90.0, 0.0), (0.0, 90.0), (0.0, -90.0), (37.0, -20.0)] {
            let sim = scene.robot.sim_mut();
            let a = every.view(sim, eye, heading + azimuth, elevation, None).unwrap();
            let c = culled.view(sim, eye, heading + azimuth, elevation, None).unwrap();
            assert_eq!(differing_pixels(&a, &c, 48, 0..48), 0, "{} at azimuth {azimuth}", goal.name);
        }
        // Looking left with only what lies ahead of the heading: the right half (ahead) is the same.
        let facing = Some([goal.yaw.cos(), goal.yaw.sin(), 0.0]);
        let sim = scene.robot.sim_mut();
        let a = every.view(sim, eye, heading + 90.0, 0.0, None).unwrap();
        let c = culled.view(sim, eye, heading + 90.0, 0.0, facing).unwrap();
        assert_eq!(differing_pixels(&a, &c, 48, 24..48), 0, "{} looking left", goal.name);
    }
}

fn rich(seed: u64, family: Family) -> Building {
    Building::generate(seed, BuildingConfig { views: quadnav_world::Views::Rich, ..BuildingConfig::new(family) })
}

#[test]
fn rich_views_keep_the_plan_its_goals_and_the_depth_scan() {
    for family in [Family::Corridor, Family::Hall] {
        let (plain, rich) = (Building::generate(2, BuildingConfig::new(family)), rich(2, family));
        let plan = |b: &Building| serde_json::to_string(&(&b.areas, &b.solids, &b.goals, &b.openings)).unwrap();
        assert_eq!(plan(&plain), plan(&rich));
        let mjcf = world_mjcf(&rich, RenderSettings::default()).unwrap();
        for needle in ["floor_mat_", "wall_mat_", "decor_sign_", "decor_poster_", "decor_jamb_", "directional=\"true\""]
        {
            assert!(mjcf.contains(needle), "{family}: no {needle} in the rich MJCF");
        }
        let goals = plain.goals.clone();
        let robot = resolve("go2").unwrap();
        let mut scenes = [plain, rich].map(|b| Scene::new(b, &robot, RenderSettings::default()).unwrap());
        for goal in &goals {
            let scans: Vec<Vec<f32>> = scenes
                .iter_mut()
                .map(|scene| {
                    scene.place(goal.pos, goal.yaw);
                    let pose = scene.camera_pose();
                    depth_scan(scene.robot.sim_mut(), pose)
                })
                .collect();
            assert_eq!(scans[0], scans[1], "{family}, {}: the decorations changed the depth scan", goal.name);
        }
    }
}

#[test]
fn rich_views_tell_goals_apart_and_know_a_place_again() {
    for family in [Family::Corridor, Family::Wings] {
        let b = rich(3, family);
        let goals = b.goals.clone();
        let mut scene = Scene::new(b, &resolve("go2").unwrap(), RenderSettings::default()).unwrap();
        let mut camera = Fisheye::paper(scene.robot.sim()).unwrap();
        let images: Vec<_> = goals.iter().map(|g| scene.view(&mut camera, g.pos, g.yaw).unwrap()).collect();
        let again = scene.view(&mut camera, goals[0].pos, goals[0].yaw).unwrap();
        let noise_only = mean_difference(&again, &images[0]);
        let nearby = scene.view(&mut camera, [goals[0].pos[0] + 0.05, goals[0].pos[1]], goals[0].yaw + 0.02).unwrap();
        let moved = mean_difference(&nearby, &images[0]);
        let mut least = f64::INFINITY;
        for i in 0..images.len() {
            for j in i + 1..images.len() {
                least = least.min(mean_difference(&images[i], &images[j]));
            }
        }
        eprintln!(
            "{family}: the same view again {noise_only:.2}, 5 cm and 1° away {moved:.2}, two goals at least {least:.2}"
        );
        assert!(noise_only > 0.5, "{family}: no camera noise ({noise_only:.2})");
        assert!(least > 2.0 * moved, "{family}: goals differ by {least:.2}, a nearby view by {moved:.2}");
    }
}
