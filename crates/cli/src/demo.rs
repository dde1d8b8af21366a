//! `quadnav demo`: the main job on embedded defaults.
//!
//! It shows each part end to end: it builds the Go2 and A1 presets, the real Menagerie Go2 and
//! A1 models (embedded in the binary) and bodies drawn from the paper's morphology ranges and
//! checks that each stands; evaluates the shipped locomotion policy briefly on bodies it never
//! saw and renders walks; renders the default building with its goal images; navigates a drawn
//! body to a goal image (with NoMaD where planner weights are shipped, the expert planner
//! otherwise) with a short evaluation; and checks NoMaD against the official implementation.

use std::fmt::Write;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use quadnav_robots::external::{load_text, resolve, sampled};
use quadnav_robots::{Robot, stand_test};

pub const MENAGERIE_GO2: &str = include_str!("../../../assets/robots/menagerie/unitree_go2.xml");
pub const MENAGERIE_A1: &str = include_str!("../../../assets/robots/menagerie/unitree_a1.xml");

/// Seeds of the sampled bodies the demo shows.
const DEMO_SEEDS: [u64; 8] = [1, 2, 3, 4, 5, 6, 7, 8];

/// Where the shipped locomotion policy lives in the repository.
pub const POLICY: &str = "assets/policies/loco.safetensors";

/// The NoMaD reference (official outputs of random weights) in the test fixtures.
const NOMAD_WEIGHTS: &str = "crates/planner/tests/fixtures/nomad_weights_f16.safetensors";
const NOMAD_REFERENCE: &str = "crates/planner/tests/fixtures/nomad_io.safetensors";

const STILL_MISSING: &str = "\
- a no-fall rate of 0.9 on stairs and boxes, and the Menagerie Go2 file (rubber feet) walking as well as the presets (docs/results/locomotion.md)
";

pub fn run(out: &Path) -> Result<()> {
    let dir = out.to_path_buf();
    let robots_dir = dir.join("robots");
    std::fs::create_dir_all(&robots_dir).with_context(|| format!("cannot create {}", robots_dir.display()))?;
    let started = Instant::now();

    let mut robots: Vec<Robot> = vec![resolve("go2")?, resolve("a1")?];
    robots.push(load_text("menagerie_go2", MENAGERIE_GO2)?);
    robots.push(load_text("menagerie_a1", MENAGERIE_A1)?);
    for seed in DEMO_SEEDS {
        robots.push(sampled(seed)?);
    }

    let mut table = String::from(
        "| robot | mass (kg) | thigh / calf (m) | standing height (m) | Kp (N·m/rad) | knee limit (N·m) | height after 3 s | max tilt | stands |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let mut standing = 0;
    for robot in &robots {
        let report = stand_test(robot, 3.0)?;
        standing += usize::from(report.stands);
        writeln!(
            table,
            "| {} | {:.2} | {:.3} / {:.3} | {:.3} | {:.1} | {:.1} | {:.2} | {:.1}° | {} |",
            robot.name,
            robot.total_mass,
            robot.thigh_length,
            robot.calf_length,
            robot.standing_height,
            robot.kp[1],
            robot.torque_limit[2],
            report.final_height_ratio,
            report.max_tilt_deg,
            if report.stands { "yes" } else { "**no**" }
        )?;
        std::fs::write(robots_dir.join(format!("{}.xml", robot.name)), &robot.mjcf)?;
        println!("{:<16} {}", robot.name, if report.stands { "stands" } else { "FALLS" });
    }

    let locomotion = match policy_path() {
        Some(policy) => locomotion_section(&policy, &dir)?,
        None => format!("No locomotion policy found at {POLICY}: train one with `quadnav loco train`.\n"),
    };

    let world = world_section(&dir)?;
    let navigation = match policy_path() {
        Some(policy) => navigation_section(&policy, &dir)?,
        None => String::from("No locomotion policy, so no navigation.\n"),
    };
    let planner = planner_section()?;

    let mut md = String::new();
    writeln!(md, "# quadnav demo\n")?;
    writeln!(
        md,
        "What works today: quadrupeds built from the paper's morphology parameters (Table 1a), the Unitree \
         Go2 and A1 as presets, and real robot files (MuJoCo Menagerie's Go2 and A1) mapped to the canonical \
         joint order. Each robot below was dropped from 2 cm onto flat ground in its default pose, with \
         quadnav's PD holding that pose for 3 s.\n"
    )?;
    writeln!(md, "{standing} of {} robots stand.\n", robots.len())?;
    md += &table;
    writeln!(md, "\nEach robot's MJCF is in `robots/`; open one with MuJoCo's `simulate` to look at it.\n")?;
    writeln!(md, "## Walking\n\n{locomotion}")?;
    writeln!(md, "## The building\n\n{world}")?;
    writeln!(md, "## Walking through the building\n\n{navigation}")?;
    writeln!(md, "## The planner\n\n{planner}")?;
    writeln!(md, "## Still missing\n\n{STILL_MISSING}")?;
    writeln!(md, "Made in {:.1} s by `quadnav demo`.", started.elapsed().as_secs_f64())?;
    let report_path = dir.join("report.md");
    std::fs::write(&report_path, md)?;
    println!("\n{standing} of {} robots stand; report in {}", robots.len(), report_path.display());
    println!("Still missing:\n{STILL_MISSING}");
    if standing != robots.len() {
        anyhow::bail!("{} robots fell", robots.len() - standing);
    }
    Ok(())
}

use crate::repo_file;

fn policy_path() -> Option<std::path::PathBuf> {
    repo_file(POLICY)
}

/// The demo's buildings: the corridor plan in rich views, as `nav eval` sees them by default and
/// the shipped planner was trained on.
fn demo_buildings() -> quadnav_world::BuildingConfig {
    quadnav_world::BuildingConfig { views: quadnav_world::Views::Rich, ..Default::default() }
}

/// The default building's map and what the Go2's fisheye camera sees at each goal.
fn world_section(dir: &Path) -> Result<String> {
    let building = quadnav_world::Building::generate(0, demo_buildings());
    let world_dir = dir.join("world");
    quadnav_world::scene::render_goals(&building, &resolve("go2")?, &world_dir)?;
    println!("rendered the building and its goals into {}", world_dir.display());
    let mut md = format!(
        "The default building (seed 0): {} × {} m, {} rooms, six goals; the lines are the shortest routes \
         from the reception for a body of 0.3 m radius (`quadnav world render`).\n\n![map](world/map.png)\n\n",
        building.config.width,
        building.config.depth,
        building.rooms()
    );
    md += "What a Go2's 170° fisheye camera sees at each goal:\n\n";
    for (i, goal) in building.goals.iter().enumerate() {
        md += &format!("![{}](world/goal_{i}.png) ", goal.name);
    }
    md += "\n\n";
    md += &building.goals.iter().enumerate().map(|(i, g)| format!("{i}: {}", g.name)).collect::<Vec<_>>().join(", ");
    md += "\n";
    Ok(md)
}

/// The planner weights trained in our buildings (`quadnav planner train`).
pub const PLANNER_WEIGHTS: &str = "assets/planner/nomad-sim.safetensors";
/// The body the demo draws from the paper's morphology ranges.
const DEMO_ROBOT: &str = "seed:3";
/// How NoMaD localizes on its graph in the demo: its distance head in a Bayes filter with the
/// odometry, the best of the robot's own localizations in the legged loop
/// (docs/results/navigation.md).
const DEMO_LOCALIZATION: quadnav_nav::topological::Localization = quadnav_nav::topological::Localization::Filtered;
/// Which of NoMaD's samples the demo's robot follows: of those clear of what the depth scan
/// sees, the one heading the way the recorded traversal goes on (86 % of held-out goals against
/// the first clear sample's 57 %; docs/results/navigation.md).
const DEMO_SAMPLE_CHOICE: quadnav_nav::topological::SampleChoice = quadnav_nav::topological::SampleChoice::AlongRoute;
/// Episodes of the demo's short navigation evaluation (held-out buildings 1000, 1001, …).
const DEMO_EPISODES: usize = 3;

/// A body drawn from the morphology distribution walking from the reception to a goal image,
/// steered by NoMaD (our weights, over a topological graph of a prior traversal) through the
/// waypoint controller and the policy; then a few episodes of the paper's protocol.
fn navigation_section(policy: &Path, dir: &Path) -> Result<String> {
    use quadnav_nav::episode::{AVOID_MARGIN_M, CHASE_VIDEO, EpisodeEnd, Guide, StuckTest, episode, videos_in};
    use quadnav_nav::evaluate::{NomadSettings, Planner, evaluate, goal_graph, markdown, nomad_guide};
    let building = quadnav_world::Building::generate(0, demo_buildings());
    let grid = quadnav_world::OccupancyGrid::new(&building, 0.1).inflated(0.4);
    let start = &building.goals[0];
    let dist = grid.distances_from(start.pos[0], start.pos[1]);
    let route_m = |g: &quadnav_world::layout::Goal| grid.cell(g.pos[0], g.pos[1]).map_or(f64::INFINITY, |c| dist[c]);
    // The goal with the median route from the reception: long enough to cross rooms.
    let mut goals: Vec<&quadnav_world::layout::Goal> =
        building.goals[1..].iter().filter(|g| route_m(g).is_finite()).collect();
    goals.sort_by(|a, b| route_m(a).total_cmp(&route_m(b)));
    let goal = *goals.get(goals.len() / 2).context("no goal is reachable")?;
    let mut walker = quadnav_nav::walker::Walker::new(policy, DEMO_ROBOT, &building, start.pos, start.yaw, 1)?;
    let videos = videos_in(dir, "navigation", CHASE_VIDEO);
    let model = repo_file(PLANNER_WEIGHTS).map(|w| quadnav_planner::Nomad::load(&w)).transpose()?;
    let graph = match &model {
        Some(_) => Some(goal_graph(&building, &grid, walker.robot(), start.pos, goal)?),
        None => None,
    };
    let mut guide = match (&model, &graph) {
        (Some(model), Some(graph)) => {
            graph.images.last().expect("a goal image").save(dir.join("navigation_goal.png"))?;
            nomad_guide(model, graph, NomadSettings::new(DEMO_LOCALIZATION, DEMO_SAMPLE_CHOICE), &walker, 7)?
        }
        _ => Guide::Expert(quadnav_world::occupancy::ClearanceMap::new(&grid)),
    };
    let planner_name = guide.name();
    let end = EpisodeEnd { max_seconds: 180.0, ..EpisodeEnd::evaluation(StuckTest::NoProgress) };
    let result = episode(&mut walker, &mut guide, &grid, goal.pos, end, AVOID_MARGIN_M, Some(&videos))?;
    let mut map = quadnav_world::map::Map::new(&building, &quadnav_world::OccupancyGrid::new(&building, 0.1));
    result.draw(&mut map);
    map.image.save(dir.join("navigation_map.png"))?;
    println!(
        "{DEMO_ROBOT} walked from the reception toward the {} with {planner_name} in {:.0} s: {:.1} m left, {} collisions",
        goal.name, result.seconds, result.final_distance_m, result.collisions
    );
    let robot = walker.robot();
    let planner_how = match guide {
        Guide::Nomad(_) => "NoMaD, from the robot's 170° fisheye camera over a topological graph of a prior traversal,",
        Guide::Expert(_) => "The expert planner (the shortest route on the occupancy grid)",
    };
    let mut md = format!(
        "A body drawn from the paper's morphology ranges (`{DEMO_ROBOT}`: {:.1} kg, thigh {:.3} m, calf {:.3} m, \
         standing height {:.2} m) starts at the reception of the default building and is given the goal image \
         of the {} ({:.0} m away by the shortest route). {planner_how} plans at 4 Hz, the waypoint \
         controller turns the plan into velocity commands at 50 Hz and the shipped policy walks: {} after \
         {:.0} s of simulated time, {:.1} m from the goal, {} collisions{}{}{}.\n\n",
        robot.total_mass,
        robot.thigh_length,
        robot.calf_length,
        robot.standing_height,
        goal.name,
        route_m(goal),
        if result.reached_1m { "it arrived" } else { "it stopped" },
        result.seconds,
        result.final_distance_m,
        result.collisions,
        if result.planner_at_goal { "; the planner's distance head also placed it at the goal" } else { "" },
        if result.fell { "; it fell" } else { "" },
        if result.stuck { "; it got stuck" } else { "" },
    );
    if graph.is_some() {
        md += "The goal image: ![goal](navigation_goal.png)\n\n";
    } else {
        md += &format!("(No planner weights at {PLANNER_WEIGHTS}, so the expert planner steered.)\n\n");
    }
    md += "The robot's path in green, its collisions in orange:\n\n![route](navigation_map.png)\n\n![fisheye](navigation_fisheye.gif) ![chase](navigation_chase.gif)\n\n";
    if let Some(model) = &model {
        let evaluation = evaluate(
            policy,
            "random",
            Planner::Nomad(model, NomadSettings::new(DEMO_LOCALIZATION, DEMO_SAMPLE_CHOICE)),
            0..DEMO_EPISODES,
            &quadnav_nav::evaluate::generated_buildings(1000, DEMO_EPISODES, &demo_buildings()),
            1000,
            EpisodeEnd::evaluation(StuckTest::NoProgress),
            AVOID_MARGIN_M,
            None,
            None,
        )?;
        println!(
            "short evaluation: {} episodes, success {:.0} %, {:.2} collisions per episode",
            evaluation.episodes,
            100.0 * evaluation.success_rate,
            evaluation.collision_rate
        );
        md += &format!(
            "A short evaluation with the paper's protocol ({DEMO_EPISODES} episodes, random bodies, held-out \
             buildings 1000–{}; the full one is `quadnav nav eval`, docs/results/navigation.md):\n\n{}",
            999 + DEMO_EPISODES,
            markdown(std::slice::from_ref(&evaluation))
        );
    }
    Ok(md)
}

/// NoMaD against the official implementation's outputs, and one plan's timing.
fn planner_section() -> Result<String> {
    let (Some(weights), Some(reference)) = (repo_file(NOMAD_WEIGHTS), repo_file(NOMAD_REFERENCE)) else {
        return Ok(format!("The NoMaD reference files ({NOMAD_WEIGHTS}) are not here.\n"));
    };
    let model = quadnav_planner::Nomad::load(&weights)?;
    let check = quadnav_planner::verify::verify(&model, &reference)?;
    let frames: Vec<image::RgbImage> =
        (0..4).map(|i| image::RgbImage::from_pixel(96, 96, image::Rgb([40 * i, 90, 160]))).collect();
    let started = Instant::now();
    let plan = model.plan(
        &frames,
        Some(&frames[0]),
        8,
        &mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0),
    )?;
    let ms = started.elapsed().as_secs_f64() * 1e3;
    println!("NoMaD reproduces the official outputs to a relative error of {:.1e}", check.max_rel_error);
    Ok(format!(
        "NoMaD in Rust (EfficientNet-B0 encoders, goal-masked transformer, distance head, diffusion policy) \
         loaded the reference weights made by the official implementation and reproduced all {} of its \
         recorded outputs to a largest relative error of {:.1e} (`quadnav planner verify`). One plan of {} \
         waypoint sets took {ms:.0} ms here. Training on our buildings: `quadnav planner train` \
         (docs/planner.md).\n",
        check.outputs.len(),
        check.max_rel_error,
        plan.waypoints.len()
    ))
}

/// A short evaluation on bodies the policy never saw and two rendered walks.
fn locomotion_section(policy: &Path, dir: &Path) -> Result<String> {
    let mut md = String::new();
    writeln!(md, "Policy `{}`. A short evaluation (the full one is `quadnav loco eval`):\n", policy.display())?;
    let mut results = quadnav_loco::eval::evaluate_all(policy, "random", "flat", 16, 12345)?;
    results.extend(quadnav_loco::eval::evaluate_all(policy, "go2", "rough", 8, 12345)?);
    md += &quadnav_loco::eval::markdown(&results);
    for (robot, terrain, command) in [("go2", "flat", [0.6, 0.0, 0.0]), ("seed:424242", "rough:0.5", [0.5, 0.0, 0.3])] {
        let name = robot.replace(':', "_");
        let gif = dir.join(format!("walk_{name}.gif"));
        match quadnav_loco::play::play(
            &quadnav_loco::play::PlaySetup { policy, robot, terrain, command, seconds: 6.0, seed: 1 },
            &quadnav_loco::play::DEFAULT_VIDEO,
            &gif,
        ) {
            Ok(report) => {
                println!("rendered {}", gif.display());
                writeln!(
                    md,
                    "\n![{robot} on {terrain}](walk_{name}.gif) ![velocities](walk_{name}.png)\n\n{robot} on {terrain}, command {command:?}: mean tracking error vx {:.2}, vy {:.2} m/s, wz {:.2} rad/s{}.",
                    report.tracking_error[0],
                    report.tracking_error[1],
                    report.tracking_error[2],
                    if report.fell { "; it fell" } else { "" }
                )?;
            }
            Err(e) => writeln!(md, "\nNo video for {robot}: {e}")?,
        }
    }
    Ok(md)
}
