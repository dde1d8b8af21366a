//! Evaluating a policy: episodes in parallel on a named robot and terrain, success rate (no
//! fall for the whole episode) and velocity tracking error per axis (paper Table 3's metrics).

use std::path::Path;
use std::time::Instant;

use quadnav_env::{Ending, EnvConfig, VecEnv};
use quadnav_rl::{Checkpoint, Policy};
use serde::Serialize;

use crate::LocoError;
use crate::task::layout;

#[derive(Clone, Debug, Serialize)]
pub struct Vte {
    pub vx: f64,
    pub vy: f64,
    pub wz: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalResult {
    pub robot: String,
    pub terrain: String,
    pub episodes: usize,
    pub success_rate: f64,
    /// Mean |command - actual| over all evaluated time, m/s and rad/s.
    pub vte: Vte,
    /// Episodes restarted because MuJoCo diverged (not counted in either direction).
    pub diverged: usize,
    pub seconds: f64,
}

/// The environment a policy was trained with, turned into an evaluation setting: the named
/// robot (`random`: bodies drawn from the paper's ranges with `seed`, which training never
/// uses), the named terrain, no pushes, no payload, nominal gains and friction; observation and
/// action noise as in training.
pub fn eval_config(policy_env: &EnvConfig, robot: &str, terrain: &str, seed: u64, envs: usize) -> EnvConfig {
    let mut c = policy_env.clone();
    c.num_envs = envs;
    c.seed = seed;
    c.robots = if robot == "random" { "sampled".into() } else { robot.into() };
    c.terrain = terrain.into();
    c.randomize_start = false;
    c.domain.push_interval = [1e9, 1e9];
    c.domain.payload = [0.0, 0.0];
    c.domain.gain_factor = [1.0, 1.0];
    c.domain.friction = [1.0, 1.0];
    c
}

/// The environment config a checkpoint was trained with.
pub fn policy_env_config(policy: &Path) -> Result<EnvConfig, LocoError> {
    let checkpoint = Checkpoint::load(policy)?;
    Ok(EnvConfig::from_toml(checkpoint.meta("env_config")?, "the policy's env_config")?)
}

pub fn evaluate(
    policy_path: &Path,
    robot: &str,
    terrain: &str,
    episodes: usize,
    seed: u64,
) -> Result<EvalResult, LocoError> {
    let started = Instant::now();
    let base = policy_env_config(policy_path)?;
    let envs = episodes.clamp(1, 64);
    let mut env = VecEnv::new(eval_config(&base, robot, terrain, seed, envs))?;
    let policy = Policy::load(policy_path, Some(&layout(&env)))?;
    let mut done = Vec::new();
    let mut diverged = 0;
    while done.len() < episodes {
        let actions = policy.act(&env.actor_obs)?;
        env.step(&actions)?;
        for info in &env.finished {
            if info.ending == Ending::Diverged {
                diverged += 1;
            } else if done.len() < episodes {
                done.push(info.clone());
            }
        }
    }
    let successes = done.iter().filter(|e| e.ending != Ending::Fell).count();
    let steps: f64 = done.iter().map(|e| e.steps as f64).sum::<f64>().max(1.0);
    let mean = |k: usize| done.iter().map(|e| e.tracking_error[k] * e.steps as f64).sum::<f64>() / steps;
    Ok(EvalResult {
        robot: robot.to_string(),
        terrain: terrain.to_string(),
        episodes: done.len(),
        success_rate: successes as f64 / done.len().max(1) as f64,
        vte: Vte { vx: mean(0), vy: mean(1), wz: mean(2) },
        diverged,
        seconds: started.elapsed().as_secs_f64(),
    })
}
