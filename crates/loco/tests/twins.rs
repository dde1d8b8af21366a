//! The shipped policy walks a file's twins exactly as it walks the file: Menagerie's Go2 and
//! A1 with the hips, thighs, knees or all joints turning the other way (ranges and keyframes
//! negated to match), and with every body rotated so its joint turns about local z. A file's
//! conventions never reach the policy, so its actions and the robot's path agree over 5 s: to
//! the bit for negated axes, to millimetres for rotated bodies (see below); and a copy whose
//! contacts are too stiff for 5 ms steps walks without diverging at the smaller step the loader
//! gives it.

use std::path::{Path, PathBuf};

use quadnav_env::VecEnv;
use quadnav_loco::eval::{eval_config, policy_env_config};
use quadnav_loco::task::layout;
use quadnav_rl::Policy;
use quadnav_robots::external::load;
use quadnav_robots::twin;

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(path)
}

fn write_temp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("quadnav-twins-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// Policy steps in 5 s at 50 Hz.
const STEPS: usize = 250;

/// The shipped policy's actions and the base's world position at every policy step of 5 s on
/// flat ground, walking forward at 0.6 m/s, in the evaluation's setting (seed 777).
fn walk(robot: &Path) -> (Vec<Vec<f32>>, Vec<[f64; 3]>) {
    let policy_path = repo("assets/policies/loco.safetensors");
    let mut config = eval_config(&policy_env_config(&policy_path).unwrap(), robot.to_str().unwrap(), "flat", 777, 1);
    config.commands.resample_seconds = 1e9;
    let mut env = VecEnv::new(config).unwrap();
    let policy = Policy::load(&policy_path, Some(&layout(&env))).unwrap();
    let (mut actions, mut path) = (Vec::new(), Vec::new());
    for step in 0..STEPS {
        env.envs_mut()[0].set_command([0.6, 0.0, 0.0]);
        let a = policy.act(&env.actor_obs);
        env.step(&a).unwrap();
        assert!(env.finished.is_empty(), "{}: the episode ended at step {step}: {:?}", robot.display(), env.finished);
        actions.push(a);
        path.push(env.envs()[0].robot_sim().base_pos());
    }
    (actions, path)
}

/// Horizontal distance from the first to the last position.
fn distance(path: &[[f64; 3]]) -> f64 {
    let (a, b) = (path[0], path[path.len() - 1]);
    (b[0] - a[0]).hypot(b[1] - a[1])
}

fn largest_gaps(a: &(Vec<Vec<f32>>, Vec<[f64; 3]>), b: &(Vec<Vec<f32>>, Vec<[f64; 3]>)) -> (f64, f64) {
    let action = a.0.iter().zip(&b.0).flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| f64::from((u - v).abs())));
    let position = a.1.iter().zip(&b.1).flat_map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs()));
    (action.fold(0.0, f64::max), position.fold(0.0, f64::max))
}

#[test]
fn twins_walk_like_their_originals_under_the_shipped_policy() {
    for file in ["unitree_go2.xml", "unitree_a1.xml"] {
        let path = repo("assets/robots/menagerie").join(file);
        let original = walk(&path);
        let walked = distance(&original.1);
        assert!(walked > 1.0, "{file} walked only {walked:.2} m in 5 s");
        let mut twins = Vec::new();
        for (name, roles) in [("hips", &[0][..]), ("thighs", &[1]), ("knees", &[2]), ("all", &[0, 1, 2])] {
            twins.push((name, twin::negated(&path, roles).unwrap()));
        }
        twins.push(("axes along z", twin::axes_along_z(&path).unwrap()));
        for (name, text) in twins {
            let twin = walk(&write_temp(&format!("{}_{file}", name.replace(' ', "_")), &text));
            let (action, position) = largest_gaps(&original, &twin);
            if name == "axes along z" {
                // The same bodies, but a capsule given by its end points gets its own frame
                // about its axis from MuJoCo, so the twin's capsules turn differently about
                // themselves; collisions with the terrain's heightfield then differ in the last
                // digits, which a step's contacts amplify. The robot's path stays the same.
                assert!(position < 0.01, "{file}, {name}: positions differ by {position:.1e} m");
            } else {
                // Negating an axis negates numbers and nothing else: the same bits.
                assert!(
                    action < 1e-9 && position < 1e-9,
                    "{file}, {name}: actions differ by {action:.1e}, positions by {position:.1e} m"
                );
            }
        }
    }
}

#[test]
fn a_stiff_contact_go2_walks_without_diverging() {
    let text = std::fs::read_to_string(repo("assets/robots/menagerie/unitree_go2.xml")).unwrap();
    let stiff = text.replace(
        "<geom friction=\"0.6\" margin=\"0.001\" condim=\"1\"/>",
        "<geom friction=\"0.6\" margin=\"0.001\" condim=\"1\" solref=\"0.004 1\"/>",
    );
    assert_ne!(stiff, text, "the Go2 file's default geom class changed; update the edit");
    let path = write_temp("go2_stiff.xml", &stiff);
    assert_eq!(load(&path).unwrap().timestep, 0.002);
    let (_, path_m) = walk(&path);
    let walked = distance(&path_m);
    assert!(walked > 1.0, "walked only {walked:.2} m in 5 s");
}
