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
use quadnav_world::scene::CameraMount;

use crate::NavError;
use crate::controller::to_robot_frame;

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

    /// How far the body reaches from the base along and across its heading (m): the feet's
    /// offsets plus their radius as the robot stands now, and lengthwise at least to the camera
    /// at the front of its trunk.
    pub fn footprint(&self) -> [f64; 2] {
        let (base, yaw) = self.pose();
        let sim = self.robot_sim();
        let radii = self.robot().feet.iter().map(|f| f.radius);
        let feet = sim.foot_geoms().iter().zip(radii).map(|(&g, r)| {
            let q = sim.sim().geom_pos(g);
            let [x, y] = to_robot_frame([q[0], q[1]], [base[0], base[1]], yaw);
            [x.abs() + r, y.abs() + r]
        });
        let eye = CameraMount::new(self.robot(), sim).pose(sim).eye;
        let camera = to_robot_frame([eye[0], eye[1]], [base[0], base[1]], yaw)[0].abs();
        feet.fold([camera, 0.0], |reach, foot| [reach[0].max(foot[0]), reach[1].max(foot[1])])
    }

    /// The body's forward, sideways and turn rate limits: the policy's command range times its
    /// scale.
    pub fn speed_range(&self) -> (f64, f64, f64) {
        let scale = self.env.envs()[0].command_scale();
        let c = &self.env.config().commands;
        (c.vx_max * scale, c.vy_max * scale, c.wz_max * scale)
    }
}
