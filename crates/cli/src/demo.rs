//! `quadnav demo`: the main job on embedded defaults.
//!
//! Until the navigation stack exists, it runs the most complete thing that works end to end:
//! it builds the Go2 and A1 presets, the real Menagerie Go2 and A1 models (embedded in the
//! binary) and bodies drawn from the paper's morphology ranges, drops each on flat ground with
//! the nominal PD holding its default pose, and reports whether it stands; then, with the
//! shipped locomotion policy, it evaluates it briefly on bodies it never saw and renders a walk.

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

const STILL_MISSING: &str = "\
- a locomotion policy that walks on every body (issue 4: training on the cpu preset is under way)
- the full locomotion evaluation of paper Table 3 on Go2, A1 and the Menagerie models (issue 5)
- the indoor building, fisheye camera and depth sensor (issue 6)
- NoMaD in Rust and planner training in our buildings (issues 7 and 8)
- the closed navigation loop and paper Table 4 (issue 9)
";

pub fn run(out: &Path) -> Result<()> {
    let dir = out.join("demo");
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

/// The shipped policy, looked up from the working directory and from the binary's place in
/// `target/<profile>/`.
fn policy_path() -> Option<std::path::PathBuf> {
    let from_exe =
        std::env::current_exe().ok().and_then(|exe| exe.parent()?.parent()?.parent().map(|root| root.join(POLICY)));
    [Some(std::path::PathBuf::from(POLICY)), from_exe].into_iter().flatten().find(|p| p.exists())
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
        match quadnav_loco::play::play(policy, robot, terrain, command, 6.0, 1, &gif) {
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
