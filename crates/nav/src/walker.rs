//! The locomotion policy driving one robot in a building: what the planner's commands move.

use std::path::Path;

use quadnav_env::{Ending, VecEnv};
use quadnav_loco::eval::{eval_config, policy_env_config};
use quadnav_loco::task::layout;
use quadnav_physics::math::heading;
use quadnav_rl::Policy;
use quadnav_robots::RobotSim;
use quadnav_world::Building;
use quadnav_world::mjcf::{RenderSettings, world_mjcf};

use crate::NavError;

pub struct Walker {
    env: VecEnv,
    policy: Policy,
}

/// Simulated seconds per policy step (50 Hz).
pub const POLICY_DT: f64 = 0.02;

impl Walker {
    /// `robot` (as `--robot` takes it) standing in `building` at `start` facing `yaw`, driven by
    /// the policy in `policy_path` with the evaluation's settings (no pushes, nominal gains).
    pub fn new(
        policy_path: &Path,
        robot: &str,
        building: &Building,
        start: [f64; 2],
        yaw: f64,
        seed: u64,
    ) -> Result<Self, NavError> {
        let mut config = eval_config(&policy_env_config(policy_path)?, robot, "flat", seed, 1);
        config.commands.resample_seconds = 1e9;
        config.episode_seconds = 3600.0;
        let env = VecEnv::in_world(config, world_mjcf(building, RenderSettings::default())?, start, yaw)?;
        let policy = Policy::load(policy_path, Some(&layout(&env)))?;
        Ok(Self { env, policy })
    }

    /// One policy step under `command`; `Some` when the robot fell (the environment has then
    /// put it back at the start).
    pub fn step(&mut self, command: [f64; 3]) -> Result<Option<Ending>, NavError> {
        self.env.envs_mut()[0].set_command(command);
        let actions = self.policy.act(&self.env.actor_obs);
        self.env.step(&actions)?;
        Ok(self.env.finished.first().map(|info| info.ending))
    }

    /// Base position (m) and heading (rad).
    pub fn pose(&self) -> ([f64; 3], f64) {
        let sim = self.robot_sim();
        (sim.base_pos(), heading(sim.base_quat()))
    }

    pub fn robot_sim(&self) -> &RobotSim {
        self.env.envs()[0].robot_sim()
    }

    pub fn robot_sim_mut(&mut self) -> &mut RobotSim {
        self.env.envs_mut()[0].robot_sim_mut()
    }

    pub fn robot(&self) -> &quadnav_robots::Robot {
        self.env.envs()[0].robot()
    }

    /// How far the body reaches sideways from its heading axis (m): the widest foot's lateral
    /// offset from the base plus its radius, as the robot stands now.
    pub fn half_width(&self) -> f64 {
        let (base, yaw) = self.pose();
        let sim = self.robot_sim();
        let radii = self.robot().feet.iter().map(|f| f.radius);
        sim.foot_geoms()
            .iter()
            .zip(radii)
            .map(|(&g, r)| {
                let q = sim.sim().geom_pos(g);
                (-(q[0] - base[0]) * yaw.sin() + (q[1] - base[1]) * yaw.cos()).abs() + r
            })
            .fold(0.0, f64::max)
    }

    /// The body's forward speed and turn rate limits: the policy's command range times its scale.
    pub fn speed_range(&self) -> (f64, f64) {
        let env = &self.env.envs()[0];
        let c = &self.env.config().commands;
        (c.vx_max * env.command_scale(), c.wz_max * env.command_scale())
    }
}
