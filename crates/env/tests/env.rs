//! The environment as a whole: determinism across thread counts, divergence handling,
//! terminations, episode reports, and the rewards a robot standing still collects.

use quadnav_env::config::Progress;
use quadnav_env::rewards::TERM_NAMES;
use quadnav_env::{Ending, EnvConfig, EpisodeInfo, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn small(num_envs: usize) -> EnvConfig {
    EnvConfig { num_envs, ..EnvConfig::default() }
}

fn random_actions(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n * 12).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn run(threads: usize, steps: usize) -> (Vec<f32>, Vec<f32>, usize) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut config = small(6);
        config.episode_seconds = 0.5; // several resets, with new bodies, within the run
        let mut env = VecEnv::new(config).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut rewards = Vec::new();
        let mut finished = 0;
        for _ in 0..steps {
            env.step(&random_actions(&mut rng, 6)).unwrap();
            rewards.extend_from_slice(&env.rewards);
            finished += env.finished.len();
        }
        (env.actor_obs.clone(), rewards, finished)
    })
}

#[test]
fn the_same_seed_gives_bit_identical_results_with_one_or_two_threads() {
    let (obs1, rewards1, finished1) = run(1, 60);
    let (obs2, rewards2, finished2) = run(2, 60);
    assert!(finished1 > 6, "episodes ended and restarted: {finished1}");
    assert_eq!(finished1, finished2);
    assert_eq!(
        rewards1.iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
        rewards2.iter().map(|r| r.to_bits()).collect::<Vec<_>>()
    );
    assert_eq!(
        obs1.iter().map(|r| r.to_bits()).collect::<Vec<_>>(),
        obs2.iter().map(|r| r.to_bits()).collect::<Vec<_>>()
    );
}

#[test]
fn absurd_actions_never_crash_the_batch() {
    let mut env = VecEnv::new(small(4)).unwrap();
    let absurd = [-1e30f32, 1e30, 0.0, 1e6];
    for step in 0..100 {
        let actions: Vec<f32> = (0..48).map(|i| absurd[(i + step) % absurd.len()]).collect();
        env.step(&actions).unwrap();
        assert!(env.actor_obs.iter().all(|v| v.is_finite()), "step {step}");
        assert!(env.rewards.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn a_non_finite_action_ends_the_episode_as_a_bad_action() {
    let mut env = VecEnv::new(small(3)).unwrap();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut actions = vec![0.0f32; 36];
        actions[12 + 5] = bad;
        env.step(&actions).unwrap();
        let ended: Vec<_> = env.finished.iter().map(|e| (e.env, e.ending)).collect();
        assert_eq!(ended, vec![(1, Ending::BadAction)], "{bad}");
        assert!(env.truncated[1] && !env.terminated[1] && env.rewards[1] == 0.0);
        assert!(env.actor_obs.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn a_diverged_simulation_resets_that_environment_alone_and_is_counted() {
    let mut env = VecEnv::new(small(3)).unwrap();
    let before: Vec<String> = env.envs().iter().map(|e| e.robot().name.clone()).collect();
    env.envs_mut()[1].robot_sim_mut().sim_mut().qvel_mut()[3] = 1e9;
    env.step(&[0.0; 36]).unwrap();
    assert_eq!(env.divergences, 1);
    let diverged: Vec<_> = env.finished.iter().filter(|e| e.ending == Ending::Diverged).collect();
    assert_eq!(diverged.len(), 1);
    assert_eq!(diverged[0].env, 1);
    assert!(env.truncated[1] && !env.terminated[1], "a divergence is not the policy's fall");
    let after: Vec<String> = env.envs().iter().map(|e| e.robot().name.clone()).collect();
    assert_ne!(before[1], after[1], "environment 1 restarted with a new body");
    assert!(env.actor_obs.iter().all(|v| v.is_finite()));
}

/// A quiet Go2 on flat ground: no noise, no pushes, no randomization.
fn quiet_go2(episode_seconds: f64) -> VecEnv {
    quiet_go2_with(episode_seconds, |_| {})
}

/// [`quiet_go2`] with one more change to its config.
fn quiet_go2_with(episode_seconds: f64, change: impl FnOnce(&mut EnvConfig)) -> VecEnv {
    let mut c = small(1);
    c.robots = "go2".into();
    c.terrain = "flat".into();
    c.randomize_start = false;
    c.episode_seconds = episode_seconds;
    c.commands.resample_seconds = 1000.0;
    c.domain.push_interval = [1000.0, 1000.0];
    c.domain.action_noise = 0.0;
    c.domain.payload = [0.0, 0.0];
    c.domain.gain_factor = [1.0, 1.0];
    c.domain.friction = [1.0, 1.0];
    c.observation.level = 0.0;
    change(&mut c);
    VecEnv::new(c).unwrap()
}

#[test]
fn a_robot_standing_still_collects_the_expected_rewards() {
    let mut env = quiet_go2(3.0);
    env.envs_mut()[0].set_command([0.0; 3]);
    let mut info = None;
    for _ in 0..200 {
        env.step(&[0.0; 12]).unwrap();
        if let Some(i) = env.finished.first() {
            info = Some(i.clone());
        }
    }
    let info = info.expect("a 3 s episode ended within 4 s");
    assert_eq!(info.ending, Ending::TimedOut);
    assert!(env.truncated[0] || !env.terminated[0]);
    let term = |name: &str| info.terms[TERM_NAMES.iter().position(|n| *n == name).unwrap()];
    let seconds = info.steps as f64 * 0.02;
    // Standing under a zero command tracks it perfectly: weight × dt × steps.
    assert!(term("tracking_lin_vel") > 0.95 * 3.0 * seconds, "{}", term("tracking_lin_vel"));
    assert!(term("tracking_ang_vel") > 0.95 * 1.5 * seconds);
    assert_eq!(term("fall"), 0.0);
    assert_eq!(term("collision"), 0.0);
    // Holding the pose costs little: the penalties are a few per cent of the tracking reward.
    let penalties: f64 = info.terms.iter().filter(|t| **t < 0.0).sum();
    assert!(penalties > -0.1 * term("tracking_lin_vel"), "penalties {penalties}");
    assert!((info.terms.iter().sum::<f64>() - info.return_).abs() < 1e-9, "terms add up to the return");
    assert!(info.tracking_error.iter().all(|e| *e < 0.05), "{:?}", info.tracking_error);
}

#[test]
fn standing_under_a_walking_command_earns_a_third_of_the_tracking_reward_and_pays_the_gait_terms() {
    let mut env = quiet_go2(1.0);
    env.envs_mut()[0].set_command([0.5, 0.0, 0.0]);
    let mut info = None;
    for _ in 0..60 {
        env.step(&[0.0; 12]).unwrap();
        info = info.or(env.finished.first().cloned());
    }
    let info = info.unwrap();
    let term = |name: &str| info.terms[TERM_NAMES.iter().position(|n| *n == name).unwrap()] / info.steps as f64;
    // The docs/design.md §4 trap, measured: exp(-0.5² / 0.25) = 0.37 of the tracking reward without moving…
    let expected = 3.0 * (-1.0f64).exp() * 0.02;
    assert!((term("tracking_lin_vel") - expected).abs() < 0.003, "{} vs {expected}", term("tracking_lin_vel"));
    // …but the gait clock wants two feet in the air, and standing on them costs more than that.
    assert!(term("swing_foot_force") + term("stance_foot_velocity") < -expected, "{}", term("swing_foot_force"));
    assert!(info.return_ < 0.0);
}

#[test]
fn a_robot_knocked_over_is_terminated_with_the_fall_penalty() {
    let mut env = quiet_go2(20.0);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    env.envs_mut()[0].robot_sim_mut().sim_mut().qpos_mut()[3..7].copy_from_slice(&[h, h, 0.0, 0.0]); // on its side
    let mut fell = None;
    for _ in 0..100 {
        env.step(&[0.0; 12]).unwrap();
        if let Some(info) = env.finished.first() {
            fell = Some((info.clone(), env.terminated[0]));
            break;
        }
    }
    let (info, terminated) = fell.expect("the robot fell");
    assert_eq!(info.ending, Ending::Fell);
    assert!(terminated);
    let fall = info.terms[TERM_NAMES.iter().position(|n| *n == "fall").unwrap()];
    assert!((fall - (-300.0 * 0.02)).abs() < 1e-9, "{fall}");
}

/// Steps until a Go2 whose joints are too weak to hold it (2 % of its gains) has fallen onto its
/// belly, and the episode it ended.
fn collapse(trunk_rest_seconds: f64) -> (usize, EpisodeInfo) {
    let mut env = quiet_go2_with(20.0, |c| {
        c.domain.gain_factor = [0.02, 0.02];
        c.trunk_rest_seconds = trunk_rest_seconds;
    });
    for step in 1..=300 {
        env.step(&[0.0; 12]).unwrap();
        if let Some(info) = env.finished.first() {
            return (step, info.clone());
        }
    }
    panic!("the weak Go2 did not fall within 6 s");
}

#[test]
fn a_trunk_on_the_ground_ends_the_episode_at_the_first_touch_or_after_resting_as_long_as_allowed() {
    let (touch, touched) = collapse(0.0);
    let (rest, rested) = collapse(1.0);
    assert_eq!(touched.ending, Ending::Fell);
    assert_eq!(rested.ending, Ending::Fell);
    // legged_gym's rule: the first step with the trunk on the ground is the last.
    assert!((touched.trunk_contact_s - 0.02).abs() < 1e-9, "{}", touched.trunk_contact_s);
    // The paper's: the tilt stayed small, and the robot lay a second on its belly before it fell.
    assert!(rest >= touch + 49, "fell at step {rest}, first touch at {touch}");
    assert!(rested.trunk_contact_s >= 1.0, "{}", rested.trunk_contact_s);
    let collision = TERM_NAMES.iter().position(|n| *n == "collision").unwrap();
    assert!(rested.terms[collision] < 0.0, "a trunk on the ground is priced as a collision while it lasts");
}

fn curriculum_on_rough(progress: quadnav_env::config::Progress) -> EnvConfig {
    let mut c = small(2);
    c.robots = "go2".into();
    c.randomize_start = false;
    c.episode_seconds = 2.0;
    c.curriculum.max_initial_level = 5;
    c.curriculum.progress = progress;
    (c.curriculum.stairs, c.curriculum.boxes, c.curriculum.slopes) = (0.0, 0.0, 0.0);
    c.commands.zero_probability = 0.0;
    c
}

#[test]
fn the_curriculum_demotes_a_robot_that_does_not_walk() {
    for progress in [Progress::End, Progress::Farthest] {
        let mut env = VecEnv::new(curriculum_on_rough(progress)).unwrap();
        let before: Vec<usize> = env.envs().iter().map(|e| e.level()).collect();
        assert!(before.iter().all(|&l| l > 0), "{before:?}");
        let mut ended = Vec::new();
        for _ in 0..101 {
            env.step(&[0.0; 24]).unwrap();
            ended.extend(env.finished.iter().cloned());
        }
        // 2 s episodes: each environment ended exactly one, standing where it started.
        assert_eq!(ended.len(), 2, "{ended:?}");
        for info in &ended {
            assert_eq!(info.ending, Ending::TimedOut);
            assert!(info.path_m < 0.5 * info.commanded_m, "{info:?}");
            assert_eq!(info.level, before[info.env]);
            assert_eq!(info.next_level, info.level - 1, "{info:?}");
            assert_eq!(env.envs()[info.env].level(), info.level - 1, "the next episode runs a level lower");
        }
    }
}

#[test]
fn the_curriculum_promotes_a_robot_that_reached_the_tiles_edge() {
    for progress in [Progress::End, Progress::Farthest] {
        let mut env = VecEnv::new(curriculum_on_rough(progress)).unwrap();
        let before: Vec<usize> = env.envs().iter().map(|e| e.level()).collect();
        let mut ended = Vec::new();
        for step in 0..101 {
            if step == 60 {
                // Carried 4.5 m out along x (past the tile's edge) with a second of the episode left.
                env.envs_mut()[0].robot_sim_mut().sim_mut().qpos_mut()[0] += 4.5;
            }
            env.step(&[0.0; 24]).unwrap();
            ended.extend(env.finished.iter().cloned());
        }
        let carried = ended.iter().find(|e| e.env == 0).unwrap();
        assert!(carried.walked_m > 4.0, "{carried:?}");
        assert_eq!(carried.next_level, before[0] + 1, "{progress:?}: {carried:?}");
        assert_eq!(env.envs()[0].level(), before[0] + 1);
        let stood = ended.iter().find(|e| e.env == 1).unwrap();
        assert_eq!(stood.next_level, before[1] - 1);
    }
}

#[test]
fn the_farthest_rule_promotes_a_walk_out_and_back_that_the_end_rule_demotes() {
    let run = |progress| {
        let mut env = VecEnv::new(curriculum_on_rough(progress)).unwrap();
        let before = env.envs()[0].level();
        let mut ended = Vec::new();
        for step in 0..101 {
            // Out 4.5 m and back again before the episode ends: it got to the edge, and its
            // path (1 s windows) is 9 m.
            if step == 30 || step == 80 {
                let dx = if step == 30 { 4.5 } else { -4.5 };
                env.envs_mut()[0].robot_sim_mut().sim_mut().qpos_mut()[0] += dx;
            }
            env.step(&[0.0; 24]).unwrap();
            ended.extend(env.finished.iter().filter(|e| e.env == 0).cloned());
        }
        (before, ended.remove(0))
    };
    let (before, end) = run(Progress::End);
    assert!(end.walked_m < 1.0 && end.path_m > 8.0, "{end:?}");
    assert_eq!(end.next_level, before - 1, "back where it started: demoted");
    let (before, farthest) = run(Progress::Farthest);
    assert_eq!(farthest.next_level, before + 1, "it reached the edge: promoted");
}

#[test]
fn a_restored_snapshot_continues_bit_identically() {
    let mut config = small(4);
    config.episode_seconds = 1.0;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let actions: Vec<Vec<f32>> = (0..80).map(|_| random_actions(&mut rng, 4)).collect();
    let mut a = VecEnv::new(config.clone()).unwrap();
    for act in &actions[..40] {
        a.step(act).unwrap();
    }
    let snapshot = a.snapshot();
    let mut b = VecEnv::new(config).unwrap();
    b.step(&actions[0]).unwrap(); // b is somewhere else entirely before the restore
    b.restore(&snapshot).unwrap();
    assert_eq!(a.actor_obs, b.actor_obs);
    assert_eq!(a.critic_obs, b.critic_obs);
    for act in &actions[40..] {
        a.step(act).unwrap();
        b.step(act).unwrap();
        assert_eq!(a.rewards, b.rewards);
        assert_eq!(a.actor_obs, b.actor_obs);
    }
    assert!(b.restore(b"{}").is_err());
}

/// The base's height over the terrain (the critic's last input) after 2 s of standing on the
/// default pose.
fn standing_height(foot_softness: f64) -> f64 {
    let mut env = quiet_go2_with(10.0, |c| c.domain.foot_softness = [foot_softness, foot_softness]);
    env.envs_mut()[0].set_command([0.0; 3]);
    for _ in 0..100 {
        env.step(&[0.0; 12]).unwrap();
    }
    f64::from(env.critic_obs[env.critic_obs.len() - 1])
}

#[test]
fn soft_feet_sink_into_the_ground_and_hard_ones_do_not() {
    let (hard, soft) = (standing_height(0.0), standing_height(1.0));
    println!("standing {hard:.4} m on hard feet, {soft:.4} m on soft ones");
    // The rubber foot reaches full stiffness 3.1 cm deep; under a 15 kg robot it gives way by
    // millimetres where MuJoCo's default contact gives way by a fraction of one.
    assert!(hard - soft > 0.003, "standing {hard:.4} on hard feet, {soft:.4} on soft ones");
    assert!(hard - soft < 0.04, "standing {hard:.4} on hard feet, {soft:.4} on soft ones");
}

/// The critic's height scan after one step, with the Go2 standing on `terrain` 0.6 m from the
/// tile's centre, facing out (the start platform reaches 1 m from the centre).
fn height_scan(terrain: &str) -> Vec<f32> {
    let mut env = quiet_go2_with(10.0, |c| {
        c.terrain = terrain.into();
        c.critic_height_scan = true;
    });
    assert_eq!(env.layout.critic_size, quadnav_env::obs::CRITIC + quadnav_env::obs::HEIGHT_SCAN_SIZE);
    env.envs_mut()[0].robot_sim_mut().reset_standing([0.6, 0.0], 0.0, 0.0);
    env.step(&[0.0; 12]).unwrap();
    env.critic_obs[quadnav_env::obs::CRITIC..].to_vec()
}

#[test]
fn the_critic_height_scan_reads_flat_ground_as_level_and_stairs_in_whole_steps() {
    assert!(height_scan("flat").iter().all(|h| *h == 0.0));
    // Difficulty 0.2: steps of 0.05 + 0.18 × 0.2 = 0.086 m, read as 0.43 each (times
    // HEIGHT_SCAN_SCALE): the scan ahead climbs in whole steps, nearer points first.
    let stairs = height_scan("stairs_up:0.2");
    let step = 5.0 * (0.05 + 0.18 * 0.2);
    assert!(stairs.iter().any(|h| *h > 1.5 * step), "{stairs:?}");
    assert!(stairs.iter().all(|h| (h / step - (h / step).round()).abs() < 0.02), "{stairs:?}");
    let across = quadnav_env::obs::HEIGHT_SCAN_ACROSS.len();
    assert!(stairs.windows(across + 1).step_by(across).all(|w| w[across] >= w[0]), "{stairs:?}");
}

#[test]
fn turn_commands_turn_on_the_spot_at_rates_drawn_like_the_forward_speed() {
    let mut c = small(16);
    c.commands.zero_probability = 0.0;
    let cc = c.commands.clone();
    // The paper's commands always walk: |vx| at least the minimum fraction of the body's range.
    for e in VecEnv::new(c.clone()).unwrap().envs() {
        let (command, s) = (e.command(), e.command_scale());
        assert!(command[0].abs() >= cc.vx_min_fraction * cc.vx_max * s - 1e-12, "{command:?}");
    }
    c.commands.turn_probability = 1.0;
    let env = VecEnv::new(c).unwrap();
    let mut signs = std::collections::HashSet::new();
    for e in env.envs() {
        let ([vx, vy, wz], s) = (e.command(), e.command_scale());
        assert_eq!((vx, vy), (0.0, 0.0), "on the spot");
        assert!(wz.abs() >= cc.vx_min_fraction * cc.wz_max * s - 1e-12 && wz.abs() <= cc.wz_max * s + 1e-12, "{wz}");
        signs.insert(wz > 0.0);
    }
    assert_eq!(signs.len(), 2, "both ways");
}
