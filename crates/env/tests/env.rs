//! The environment as a whole: determinism across thread counts, divergence handling,
//! terminations, episode reports, and the rewards a robot standing still collects.

use quadnav_env::rewards::TERM_NAMES;
use quadnav_env::{Ending, EnvConfig, VecEnv};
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
    let absurd = [f32::NAN, f32::INFINITY, -1e30, 1e30, 0.0, f32::NEG_INFINITY];
    for step in 0..100 {
        let actions: Vec<f32> = (0..48).map(|i| absurd[(i + step) % absurd.len()]).collect();
        env.step(&actions).unwrap();
        assert!(env.actor_obs.iter().all(|v| v.is_finite()), "step {step}");
        assert!(env.rewards.iter().all(|v| v.is_finite()));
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
    // The DESIGN §4 trap, measured: exp(-0.5² / 0.25) = 0.37 of the tracking reward without moving…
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

#[test]
fn the_curriculum_demotes_a_robot_that_does_not_walk() {
    let mut c = small(2);
    c.robots = "go2".into();
    c.randomize_start = false;
    c.episode_seconds = 2.0;
    c.curriculum.max_initial_level = 5;
    c.commands.zero_probability = 0.0;
    let mut env = VecEnv::new(c).unwrap();
    let before: Vec<usize> = env.envs().iter().map(|e| e.level()).collect();
    let mut ended = Vec::new();
    for _ in 0..110 {
        env.step(&[0.0; 24]).unwrap();
        ended.extend(env.finished.iter().cloned());
    }
    assert!(!ended.is_empty());
    for info in ended.iter().filter(|i| i.ending == Ending::TimedOut) {
        assert!(info.walked_m < 0.5 * info.commanded_m, "{info:?}");
        assert_eq!(info.next_level, info.level.saturating_sub(1), "{info:?}");
        assert_eq!(info.level, before[info.env]);
    }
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
