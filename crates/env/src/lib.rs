//! The vectorized locomotion environment (paper §4.2, docs/design.md §3–4).
//!
//! A [`VecEnv`] is N independent [`LocoEnv`]s, each a robot with its own body and its own
//! MuJoCo model and data on one terrain tile, stepped in parallel on all cores. Each has its
//! own seeded generator and touches nothing shared but read-only data, so a seed gives
//! bit-identical results whatever the number of threads.

pub mod config;
pub mod env;
pub mod obs;
pub mod rewards;

use std::sync::Arc;

pub use config::EnvConfig;
pub use env::{BodyPool, Ending, EnvError, EnvState, EpisodeInfo, LocoEnv, RobotSource, Shared, TerrainSource};
pub use obs::ObservationLayout;
use quadnav_terrain::Curriculum;
use rayon::prelude::*;

pub struct VecEnv {
    shared: Shared,
    envs: Vec<LocoEnv>,
    pub layout: ObservationLayout,
    /// N × actor size, N × critic size, N.
    pub actor_obs: Vec<f32>,
    pub critic_obs: Vec<f32>,
    pub rewards: Vec<f32>,
    /// Ended by a fall (no bootstrapping) or by time or divergence (bootstrap with the value).
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// Episodes that ended in the last step.
    pub finished: Vec<EpisodeInfo>,
    /// Simulations restarted after diverging, since the start.
    pub divergences: usize,
}

impl VecEnv {
    pub fn new(config: EnvConfig) -> Result<Self, EnvError> {
        Self::build(config, None)
    }

    /// Environments in a world of their own (`world_mjcf`, flat ground at z = 0, e.g. a building)
    /// instead of terrain tiles, each robot starting at `start` facing `yaw`; `config.terrain` is
    /// ignored.
    pub fn in_world(config: EnvConfig, world_mjcf: String, start: [f64; 2], yaw: f64) -> Result<Self, EnvError> {
        Self::build(config, Some((world_mjcf, start, yaw)))
    }

    fn build(config: EnvConfig, world: Option<(String, [f64; 2], f64)>) -> Result<Self, EnvError> {
        config.validate().map_err(|e| EnvError::Invalid(format!("environment config: {e}")))?;
        let robots = match config.robots.as_str() {
            "sampled" => RobotSource::Sampled { pool: BodyPool::new(config.seed, config.body_pool), resample: true },
            "sampled_fixed" => {
                RobotSource::Sampled { pool: BodyPool::new(config.seed, config.num_envs), resample: false }
            }
            name => RobotSource::Fixed(Arc::new(quadnav_robots::external::resolve(name)?)),
        };
        let (world_mjcf, terrain) = match (world, config.terrain.as_str()) {
            (Some((mjcf, start, yaw)), _) => (mjcf, TerrainSource::World { start, yaw }),
            (None, "curriculum") => (
                quadnav_terrain::mjcf::world(),
                TerrainSource::Curriculum(Curriculum::new(config.curriculum.clone(), config.seed)),
            ),
            (None, name) => (
                quadnav_terrain::mjcf::world(),
                TerrainSource::Fixed(
                    name.parse().map_err(|e: quadnav_terrain::UnknownTerrain| EnvError::Invalid(e.to_string()))?,
                ),
            ),
        };
        let shared = Shared { world_mjcf, config, robots, terrain };
        let envs: Vec<LocoEnv> =
            (0..shared.config.num_envs).into_par_iter().map(|i| LocoEnv::new(i, &shared)).collect::<Result<_, _>>()?;
        let c = &shared.config;
        let layout = ObservationLayout::new(c.history, c.action_scale, c.critic_height_scan);
        let n = envs.len();
        let mut vec_env = Self {
            actor_obs: vec![0.0; n * layout.actor_size],
            critic_obs: vec![0.0; n * layout.critic_size],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            finished: Vec::new(),
            divergences: 0,
            layout,
            envs,
            shared,
        };
        vec_env.observe();
        Ok(vec_env)
    }

    /// Starts a new episode in every environment and writes the first observations.
    pub fn reset(&mut self) -> Result<(), EnvError> {
        let shared = &self.shared;
        self.envs.par_iter_mut().try_for_each(|env| env.reset(shared))?;
        self.observe();
        Ok(())
    }

    fn observe(&mut self) {
        let (a, c) = (self.layout.actor_size, self.layout.critic_size);
        let shared = &self.shared;
        self.envs
            .par_iter_mut()
            .zip(self.actor_obs.par_chunks_mut(a))
            .zip(self.critic_obs.par_chunks_mut(c))
            .for_each(|((env, actor), critic)| env.observe(shared, actor, critic));
        self.rewards.fill(0.0);
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.finished.clear();
    }

    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    pub fn config(&self) -> &EnvConfig {
        &self.shared.config
    }

    pub fn envs(&self) -> &[LocoEnv] {
        &self.envs
    }

    pub fn envs_mut(&mut self) -> &mut [LocoEnv] {
        &mut self.envs
    }

    /// Steps every environment with its 12 actions (N × 12, canonical joint order).
    pub fn step(&mut self, actions: &[f32]) -> Result<(), EnvError> {
        let n = self.envs.len();
        assert_eq!(actions.len(), n * 12, "one action of 12 per environment");
        let (a, c) = (self.layout.actor_size, self.layout.critic_size);
        let shared = &self.shared;
        let results: Vec<Result<(f64, Option<EpisodeInfo>), EnvError>> = self
            .envs
            .par_iter_mut()
            .zip(actions.par_chunks(12))
            .zip(self.actor_obs.par_chunks_mut(a))
            .zip(self.critic_obs.par_chunks_mut(c))
            .map(|(((env, action), actor), critic)| env.step(shared, action, actor, critic))
            .collect();
        self.finished.clear();
        for (i, result) in results.into_iter().enumerate() {
            let (reward, info) = result?;
            self.rewards[i] = reward as f32;
            self.terminated[i] = matches!(&info, Some(e) if e.ending == Ending::Fell);
            self.truncated[i] = matches!(&info, Some(e) if e.ending != Ending::Fell);
            if let Some(info) = info {
                self.divergences += usize::from(info.ending == Ending::Diverged);
                self.finished.push(info);
            }
        }
        Ok(())
    }

    /// Advances every simulation by one policy step's worth of raw MuJoCo steps (the torques of
    /// the last step stay applied) and nothing else: the ceiling that `step` is measured against.
    pub fn step_physics_only(&mut self) {
        let decimation = self.shared.config.decimation;
        self.envs.par_iter_mut().for_each(|env| {
            for _ in 0..decimation {
                // A diverged state only matters to the benchmark's timing; `step` handles it.
                let _ = env.robot_sim_mut().sim_mut().step();
            }
        });
    }

    /// Builds every body of the pool now, in parallel, instead of on first draw: a long run
    /// then never pauses to compile, and a benchmark measures the steady state.
    pub fn warm_body_pool(&self) -> Result<(), EnvError> {
        if let RobotSource::Sampled { pool, .. } = &self.shared.robots {
            (0..pool.len()).into_par_iter().try_for_each(|i| pool.get(i, &self.shared.world_mjcf).map(|_| ()))?;
        }
        Ok(())
    }

    /// The whole batch's state as JSON, for exact resume (see [`VecEnv::restore`]).
    pub fn snapshot(&self) -> Vec<u8> {
        let states: Vec<env::EnvState> = self.envs.iter().map(|e| e.snapshot(&self.shared)).collect();
        // The observations are saved as they are, not recomputed on restore: after a MuJoCo step
        // the positions MuJoCo reports lag the state by that step, and a restore cannot bring
        // the lag back.
        serde_json::to_vec(&(self.divergences, states, &self.actor_obs, &self.critic_obs))
            .expect("environment states serialize")
    }

    /// Restores a [`VecEnv::snapshot`] taken from a batch with the same config.
    pub fn restore(&mut self, snapshot: &[u8]) -> Result<(), EnvError> {
        type Saved = (usize, Vec<env::EnvState>, Vec<f32>, Vec<f32>);
        let (divergences, states, actor_obs, critic_obs): Saved = serde_json::from_slice(snapshot)
            .map_err(|e| EnvError::Invalid(format!("unreadable environment state: {e}")))?;
        if states.len() != self.envs.len()
            || actor_obs.len() != self.actor_obs.len()
            || critic_obs.len() != self.critic_obs.len()
        {
            return Err(EnvError::Invalid(format!(
                "the saved state has {} environments, this batch {}",
                states.len(),
                self.envs.len()
            )));
        }
        let shared = &self.shared;
        self.envs.par_iter_mut().zip(&states).try_for_each(|(env, state)| env.restore(shared, state))?;
        self.divergences = divergences;
        self.actor_obs = actor_obs;
        self.critic_obs = critic_obs;
        Ok(())
    }

    /// Mean curriculum level over the environments.
    pub fn mean_level(&self) -> f64 {
        self.envs.iter().map(|e| e.level() as f64).sum::<f64>() / self.envs.len() as f64
    }
}
