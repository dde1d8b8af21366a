//! Expert routes and planner data collection.

use quadnav_nav::dataset::{CollectConfig, collect};
use quadnav_nav::episode::AVOID_MARGIN_M;
use quadnav_nav::expert::{drifting_walk, line_is_free, resample, route};
use quadnav_world::occupancy::ClearanceMap;
use quadnav_world::{Building, BuildingConfig, Family, OccupancyGrid, Views};
use rand::SeedableRng;

#[test]
fn expert_routes_stay_clear_and_reach_the_goal_at_an_even_spacing() {
    let building = Building::generate(7, BuildingConfig::default());
    let grid = OccupancyGrid::new(&building, 0.1).inflated(0.4);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for goal in &building.goals[1..] {
        let r = route(&grid, building.goals[0].pos, goal.pos, 0.125, 0.1, &mut rng).unwrap();
        assert!(r.positions.iter().all(|p| grid.is_free(p[0], p[1])), "to {}", goal.name);
        for pair in r.positions.windows(2) {
            let d = (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1]);
            assert!(d <= 0.125 + 1e-9, "a step of {d} m");
        }
        let end = r.positions.last().unwrap();
        assert!((end[0] - goal.pos[0]).hypot(end[1] - goal.pos[1]) < 0.15, "ends {end:?}, goal {:?}", goal.pos);
        // The heading follows the direction of travel within the noise's bounds.
        for (i, pair) in r.positions.windows(2).enumerate() {
            let travel = (pair[1][1] - pair[0][1]).atan2(pair[1][0] - pair[0][0]);
            let off =
                (r.yaws[i] - travel + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            assert!(off.abs() <= 0.2 + 1e-9, "heading off by {off}");
        }
    }
    assert_eq!(resample(&[[0.0, 0.0], [1.0, 0.0]], 0.25).len(), 5);
}

/// Building 7 with its grids: obstacles inflated by the walks' 0.15 m, the route's by 0.4 m.
fn building_seven() -> (Building, OccupancyGrid, OccupancyGrid) {
    let building = Building::generate(7, BuildingConfig::default());
    let free_space = OccupancyGrid::new(&building, 0.1);
    let (obstacles, grid) = (free_space.inflated(0.15), free_space.inflated(0.4));
    (building, obstacles, grid)
}

#[test]
fn a_drifting_walk_leaves_the_route_recovers_and_never_enters_an_obstacle() {
    let (building, obstacles, grid) = building_seven();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let (mut offsets, mut steps) = (Vec::new(), 0);
    for goal in &building.goals[1..] {
        let r = route(&grid, building.goals[0].pos, goal.pos, 0.125, 0.0, &mut rng).unwrap();
        let walk = drifting_walk(&obstacles, &r.positions, 0.125, 0.5, 0.0, &mut rng);
        let end = walk.positions.last().unwrap();
        assert!((end[0] - goal.pos[0]).hypot(end[1] - goal.pos[1]) < 0.3, "ends {end:?}, goal {:?}", goal.pos);
        assert_eq!(walk.yaws.len(), walk.positions.len());
        for pair in walk.positions.windows(2) {
            assert!(line_is_free(&obstacles, pair[0], pair[1]), "{pair:?} crosses an obstacle");
        }
        steps += walk.positions.len();
        offsets.extend(
            walk.positions
                .iter()
                .map(|p| r.positions.iter().map(|q| (q[0] - p[0]).hypot(q[1] - p[1])).fold(f64::INFINITY, f64::min)),
        );
    }
    let mean = offsets.iter().sum::<f64>() / offsets.len() as f64;
    let largest = offsets.iter().copied().fold(0.0, f64::max);
    // Off the route by a few centimetres on average and tens at the most: visibly, not lost.
    assert!(
        mean > 0.03 && mean < 0.25 && largest > 0.15 && largest < 0.8,
        "mean {mean}, largest {largest} over {steps}"
    );
}

#[test]
fn collection_writes_nomad_layout_and_resumes() {
    let out = std::env::temp_dir().join(format!("quadnav-collect-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let config = CollectConfig {
        buildings: 1,
        seed: 500,
        trajectories_per_building: 2,
        speed: 2.0,
        test_fraction: 0.5,
        ..Default::default()
    };
    let first = collect(&config, &out, false).unwrap();
    assert_eq!((first.trajectories, first.new_trajectories), (2, 2));
    let trajectory = out.join("quadnav_sim/b00500_t001");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(trajectory.join("traj_data.json")).unwrap()).unwrap();
    let frames = json["position"].as_array().unwrap().len();
    assert!(frames > 5);
    assert!(trajectory.join("0.jpg").exists() && trajectory.join(format!("{}.jpg", frames - 1)).exists());
    // The pickle NoMaD's loaders read holds the same poses.
    let pickled = quadnav_planner::traj_data::read(&trajectory.join("traj_data.pkl")).unwrap();
    let positions: Vec<[f64; 2]> = serde_json::from_value(json["position"].clone()).unwrap();
    assert_eq!((pickled.position, pickled.yaw.len()), (positions, frames));
    let train = std::fs::read_to_string(out.join("data_splits/quadnav_sim/train/traj_names.txt")).unwrap();
    let test = std::fs::read_to_string(out.join("data_splits/quadnav_sim/test/traj_names.txt")).unwrap();
    assert_eq!((train.trim(), test.trim()), ("b00500_t000", "b00500_t001"));
    let again = collect(&config, &out, false).unwrap();
    assert_eq!(again.new_trajectories, 0, "complete trajectories are kept");
    let other = CollectConfig { drift: 0.0, ..config.clone() };
    let refused = collect(&other, &out, false).unwrap_err().to_string();
    assert!(refused.contains("other settings"), "{refused}");
    let more = CollectConfig { trajectories_per_building: 3, ..config };
    assert_eq!(collect(&more, &out, false).unwrap().new_trajectories, 1, "a collection may grow");
    std::fs::remove_dir_all(&out).ok();
}

/// An episode that ends within `within_m` of the goal or after `max_seconds`, stuck when it makes
/// no progress.
fn until(within_m: f64, max_seconds: f64) -> quadnav_nav::episode::EpisodeEnd {
    quadnav_nav::episode::EpisodeEnd { within_m, max_seconds, stuck: Default::default() }
}

/// The navigation loop turns a robot on the spot at every look-around and wherever its
/// waypoint lies behind it: the shipped policy asked for 0.8 rad/s with no forward speed turns,
/// and stays where it stands.
#[test]
fn the_shipped_policy_turns_on_the_spot() {
    use quadnav_nav::walker::Walker;
    let policy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/policies/loco.safetensors");
    let building = Building::generate(2, BuildingConfig::default());
    let start = building.goals[0].pos;
    for robot in ["go2", "a1"] {
        let mut walker = Walker::new(&policy, robot, &building, start, 0.0, 1).unwrap();
        // What the controller keeps clear: the feet's spread and the camera at the trunk's front
        // (the Go2 and A1 trunks are about 0.38 × 0.09 m, their hips 0.19 m ahead and behind).
        let [half_length, half_width] = walker.footprint();
        assert!(
            (0.2..0.4).contains(&half_length) && (0.1..0.25).contains(&half_width),
            "{robot}: {half_length} × {half_width}"
        );
        let (mut turned, mut last) = (0.0, walker.pose().1);
        for _ in 0..200 {
            assert!(walker.step([0.0, 0.0, 0.8]).unwrap().is_none(), "{robot} fell");
            let yaw = walker.pose().1;
            turned += (yaw - last + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            last = yaw;
        }
        let p = walker.pose().0;
        // Asked for 3.2 rad in 4 s.
        assert!(turned > 1.6, "{robot} turned {turned:.2} rad of 3.2");
        assert!((p[0] - start[0]).hypot(p[1] - start[1]) < 0.5, "{robot} walked off to {p:?}");
    }
}

#[test]
fn the_shipped_policy_follows_an_expert_route_through_the_building() {
    use quadnav_nav::episode::{Guide, episode};
    use quadnav_nav::walker::Walker;
    let policy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/policies/loco.safetensors");
    let building = Building::generate(2, BuildingConfig::default());
    let grid = OccupancyGrid::new(&building, 0.1).inflated(0.4);
    let (start, goal) = (building.goals[0].pos, building.goals[1].pos);
    let initial = (start[0] - goal[0]).hypot(start[1] - goal[1]);
    let mut walker = Walker::new(&policy, "go2", &building, start, 0.0, 1).unwrap();
    let result = episode(
        &mut walker,
        &mut Guide::Expert(ClearanceMap::new(&grid)),
        &grid,
        goal,
        until(0.5, 25.0),
        AVOID_MARGIN_M,
        None,
    )
    .unwrap();
    assert!(!result.fell, "the robot fell: {result:?}");
    // Measured: 33.5 → 12.8 m (0.8 m/s, turning from a start facing +x).
    let left = result.final_distance_m;
    assert!(initial - left > 15.0, "25 s of walking took it from {initial:.1} m to {left:.1} m of the goal");
}

#[test]
fn an_expert_episode_reaches_the_nearest_goal_without_collisions() {
    use quadnav_nav::episode::{Guide, episode};
    use quadnav_nav::walker::Walker;
    let policy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/policies/loco.safetensors");
    let building = Building::generate(0, BuildingConfig::default());
    let grid = OccupancyGrid::new(&building, 0.1).inflated(0.4);
    let start = building.goals[0].pos;
    let dist = grid.distances_from(start[0], start[1]);
    let nearest = building.goals[1..]
        .iter()
        .min_by(|a, b| {
            dist[grid.cell(a.pos[0], a.pos[1]).unwrap()].total_cmp(&dist[grid.cell(b.pos[0], b.pos[1]).unwrap()])
        })
        .unwrap();
    let mut walker = Walker::new(&policy, "a1", &building, start, 0.0, 2).unwrap();
    let result = episode(
        &mut walker,
        &mut Guide::Expert(ClearanceMap::new(&grid)),
        &grid,
        nearest.pos,
        until(0.5, 60.0),
        AVOID_MARGIN_M,
        None,
    )
    .unwrap();
    assert!(result.reached_1m && !result.fell && !result.stuck, "{result:?}");
    assert!(result.collisions <= 1, "{} collisions", result.collisions);
    assert!(result.path.len() > 10);
}

/// An evaluation stopped after its first episode (the journal then holds that episode and a
/// line torn by the stop) resumes with the second and gives the records of a run straight
/// through; a journal of other settings is set aside.
#[test]
fn an_interrupted_evaluation_resumes_from_its_journal() {
    use quadnav_nav::evaluate::{Planner, evaluate, generated_buildings};
    use quadnav_nav::journal::Journal;
    let end = quadnav_nav::episode::EpisodeEnd::evaluation(Default::default());
    let policy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/policies/loco.safetensors");
    let worlds = generated_buildings(1000, 1, &BuildingConfig::default());
    let run = |episodes, journal: Option<&Journal>| {
        evaluate(&policy, "go2", Planner::Expert, episodes, &worlds, 1000, end, AVOID_MARGIN_M, None, journal).unwrap()
    };
    let records = |r: &quadnav_nav::evaluate::NavEvaluation| serde_json::to_string(&r.records).unwrap();
    let dir = std::env::temp_dir().join(format!("quadnav-journal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("eval.json.journal");
    let first = Journal::open(&path, "expert go2 seed 1000").unwrap();
    run(0..1, Some(&first));
    drop(first);
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.push_str("{\"episode\": 1, \"buil");
    std::fs::write(&path, text).unwrap();
    let journal = Journal::open(&path, "expert go2 seed 1000").unwrap();
    assert_eq!(journal.resumed(), 1);
    let resumed = run(0..2, Some(&journal));
    assert_eq!(records(&resumed), records(&run(0..2, None)));
    drop(journal);
    let reread = Journal::open(&path, "expert go2 seed 1000").unwrap();
    assert_eq!((reread.resumed(), reread.finished(1).map(|r| r.goal)), (2, Some(resumed.records[1].goal.clone())));
    drop(reread);
    assert_eq!(Journal::open(&path, "expert go2 seed 1001").unwrap().resumed(), 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_navigation_protocol_reports_the_papers_measures() {
    let end = quadnav_nav::episode::EpisodeEnd::evaluation(Default::default());
    let policy = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/policies/loco.safetensors");
    let family = quadnav_world::layout::Family::Corridor;
    let planner = quadnav_nav::evaluate::Planner::Expert;
    let worlds = quadnav_nav::evaluate::generated_buildings(1000, 1, &quadnav_world::BuildingConfig::new(family));
    let result =
        quadnav_nav::evaluate::evaluate(&policy, "go2", planner, 0..2, &worlds, 1000, end, AVOID_MARGIN_M, None, None)
            .unwrap();
    assert_eq!(result.episodes, 2);
    // Each start is reached by a route on the grid, never shorter than the straight line.
    let building = Building::generate(1000, BuildingConfig::default());
    for r in &result.records {
        let goal = building.goals.iter().find(|g| g.name == r.goal).unwrap();
        let straight = (goal.pos[0] - r.start[0]).hypot(goal.pos[1] - r.start[1]);
        assert!(r.route_m.is_finite() && r.route_m + 0.15 >= straight, "{} m for {straight} m", r.route_m);
    }
    for r in &result.records {
        let r = &r.result;
        assert_eq!(r.collision_s.len(), r.collisions);
        assert!(r.collisions_to_5m <= r.collisions && r.reached_5m == r.within_5m_s.is_some(), "{r:?}");
    }
    assert!(result.records.iter().all(|r| r.result.seconds <= quadnav_nav::evaluate::TIME_LIMIT_S + 0.02));
    assert_eq!(result.records.iter().map(|r| r.episode).collect::<Vec<_>>(), vec![0, 1]);
    // `--maps`: the building with the path drawn in green; the expert was shown no route.
    let record = &result.records[0];
    assert!(record.route.is_empty());
    let green = |image: &image::RgbImage| image.pixels().filter(|p| p.0 == [60, 180, 75]).count();
    assert_eq!(record.building_seed, Some(1000));
    let building = quadnav_nav::evaluate::world_for_episode(&worlds, record.episode);
    let plain = quadnav_world::map::Map::new(building, &OccupancyGrid::new(building, 0.1));
    let walked = record.result.path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum::<f64>();
    let drawn = green(&record.map(building)) as f64 - green(&plain.image) as f64;
    assert!(drawn > walked * quadnav_world::map::SCALE, "{drawn} green pixels along {walked:.1} m");
    assert!(result.success_rate >= result.success_rate_1m && (0.0..=1.0).contains(&result.success_rate));
    // SPL: no more than the success rate, each episode's path at least as long as it walked
    // between plans.
    assert!((0.0..=result.success_rate + 1e-12).contains(&result.spl), "SPL {}", result.spl);
    for r in &result.records {
        assert!(
            r.result.path_m + 1e-9
                >= r.result.path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum::<f64>()
        );
    }
    let md = quadnav_nav::evaluate::markdown(&[result]);
    assert!(md.contains("55.4 %") && md.contains("1.46"), "the paper's row: {md}");
}

/// The closed loop with NoMaD (the reference weights, random but the authors' architecture):
/// the graph ends with the goal image, the camera frames reach the planner at 4 Hz, its
/// waypoints reach the controller and the policy walks; whether it gets anywhere depends on
/// trained weights, so only that it moves and plans is asserted.
#[test]
fn a_nomad_guided_episode_closes_the_loop() {
    use quadnav_nav::episode::episode;
    use quadnav_nav::evaluate::{NomadSettings, goal_graph, nomad_guide};
    use quadnav_nav::topological::{Localization, SampleChoice};
    use quadnav_nav::walker::Walker;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let policy = root.join("assets/policies/loco.safetensors");
    let model = quadnav_planner::Nomad::load(&root.join("crates/planner/tests/fixtures/nomad_weights_f16.safetensors"))
        .unwrap();
    let building = Building::generate(0, BuildingConfig::default());
    let grid = OccupancyGrid::new(&building, 0.1).inflated(0.4);
    let (start, goal) = (&building.goals[0], &building.goals[1]);
    let mut walker = Walker::new(&policy, "go2", &building, start.pos, start.yaw, 3).unwrap();
    let graph = goal_graph(&building, &grid, walker.robot(), start.pos, goal).unwrap();
    assert_eq!(graph.positions.last(), Some(&goal.pos), "the goal image ends the graph");
    assert!(graph.images.len() > 3);
    // Following the first clear sample: the depth scan's obstacles reach the choice.
    let mut guide =
        nomad_guide(&model, &graph, NomadSettings::new(Localization::DistanceHead, SampleChoice::Clear), &walker, 1)
            .unwrap();
    let result = episode(&mut walker, &mut guide, &grid, goal.pos, until(0.5, 4.0), AVOID_MARGIN_M, None).unwrap();
    assert_eq!(result.path.len(), 17, "a plan every 0.24 s for 4 s");
    let moved = (result.path[16][0] - start.pos[0]).hypot(result.path[16][1] - start.pos[1]);
    assert!(moved > 0.1 && !result.fell, "moved {moved:.2} m: {result:?}");
}

/// Filtered localization follows a Go2 along its graph with the shipped weights: after the
/// look-around the node it localizes at stays within a node or so of the one nearest the robot,
/// and moves on as the robot walks (NoMaD's argmin of the same head stays behind, near the
/// start, docs/results/navigation.md).
#[test]
fn filtered_localization_keeps_up_with_a_walking_robot() {
    use quadnav_nav::episode::episode;
    use quadnav_nav::evaluate::{NomadSettings, goal_graph, nomad_guide};
    use quadnav_nav::topological::{Localization, SampleChoice};
    use quadnav_nav::walker::Walker;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let policy = root.join("assets/policies/loco.safetensors");
    let model = quadnav_planner::Nomad::load(&root.join("assets/planner/nomad-sim.safetensors")).unwrap();
    let building = Building::generate(0, BuildingConfig { views: Views::Rich, ..Default::default() });
    let grid = OccupancyGrid::new(&building, 0.1).inflated(0.4);
    let (start, goal) = (&building.goals[0], &building.goals[1]);
    let mut walker = Walker::new(&policy, "go2", &building, start.pos, start.yaw, 3).unwrap();
    let graph = goal_graph(&building, &grid, walker.robot(), start.pos, goal).unwrap();
    let mut guide =
        nomad_guide(&model, &graph, NomadSettings::new(Localization::Filtered, SampleChoice::Clear), &walker, 1)
            .unwrap();
    let result = episode(&mut walker, &mut guide, &grid, goal.pos, until(0.5, 25.0), AVOID_MARGIN_M, None).unwrap();
    let trace = &result.localized;
    assert!(trace.len() > 25, "{} plans after the look-around", trace.len());
    let error = trace.iter().map(|[at, nearest]| at.abs_diff(*nearest) as f64).sum::<f64>() / trace.len() as f64;
    let [localized, nearest] = trace[trace.len() - 1];
    assert!(error <= 1.5, "{error:.2} nodes off on average: {trace:?}");
    assert!(nearest >= 6 && localized >= 5, "walked to node {nearest}, localized at {localized}: {trace:?}");
}

/// The point robot with the shipped weights reaches a held-out goal (building 1004's second
/// evaluation episode, a 7.4 m route from the corridor through a door): the episode that pushed
/// into the door's jamb for its whole budget (171 refused moves) while a blocked step slid only
/// along the walls' faces, and now slides round the jamb (docs/results/planner.md).
#[test]
fn the_point_robot_reaches_a_held_out_goal_through_a_door() {
    use quadnav_nav::point_robot::{PointRobotConfig, episode, episode_rng};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = quadnav_planner::Nomad::load(&root.join("assets/planner/nomad-sim.safetensors")).unwrap();
    let building = Building::generate(1004, BuildingConfig { views: Views::Rich, ..Default::default() });
    let run = episode(&model, &building, &PointRobotConfig::default(), &mut episode_rng(1004, 1)).unwrap();
    assert!(
        run.success && run.collisions < 20,
        "{:.2} m short, {} refused moves",
        run.final_distance_m,
        run.collisions
    );
}

#[test]
fn expert_routes_keep_off_the_walls_where_there_is_room() {
    for family in [Family::Corridor, Family::Ring] {
        let building = Building::generate(7, BuildingConfig::new(family));
        let grid = OccupancyGrid::new(&building, 0.1).inflated(0.4);
        let clearance = ClearanceMap::new(&grid);
        // The share of a path's points within 0.2 m of the inflated obstacles' edge.
        let near_walls = |path: &[[f64; 2]]| {
            path.iter().filter(|p| clearance.at(p[0], p[1]) < 0.2).count() as f64 / path.len() as f64
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for goal in &building.goals[1..] {
            let shortest = resample(&grid.path(building.goals[0].pos, goal.pos).unwrap(), 0.125);
            let r = route(&grid, building.goals[0].pos, goal.pos, 0.125, 0.0, &mut rng).unwrap();
            let (a, b) = (near_walls(&shortest), near_walls(&r.positions));
            assert!(
                b < 0.05 && b < 0.5 * a,
                "{family} to {}: {b:.3} of the route near walls, {a:.3} of the shortest path",
                goal.name
            );
            assert!(r.positions.len() < shortest.len() * 11 / 10, "{family} to {}: a detour", goal.name);
        }
    }
}
