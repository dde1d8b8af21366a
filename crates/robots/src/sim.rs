//! A robot in a world, driven by quadnav's own joint PD (docs/design.md §3):
//! `tau = Kp (q_target - q) - Kd qdot`, clipped to the motor's limit, applied as generalized
//! forces whatever actuators the file declared.
//!
//! This is the boundary between the canonical joint convention and the file's: every joint
//! angle, velocity and torque that crosses it goes through the robot's [`JointMap`], so callers
//! only ever see canonical values (docs/design.md §3). It is also where a model with a physics step
//! smaller than the stack's is stepped several times per [`RobotSim::step`].

use mujoco_rs::prelude::MjtJoint;
use quadnav_physics::math::{Quat, Vec3, rotate_inverse};
use quadnav_physics::{Model, PhysicsError, Sim};

use crate::canonical::JointMap;
use crate::robot::{Robot, RobotError};

pub struct RobotSim {
    sim: Sim,
    base_body: usize,
    base_qpos: usize,
    base_dof: usize,
    qpos_adr: [usize; 12],
    dof_adr: [usize; 12],
    foot_geoms: [usize; 4],
    map: JointMap,
    default_pose: [f64; 12],
    standing_height: f64,
    /// Gains and limits in use; the environment randomizes them per episode.
    pub kp: [f64; 12],
    pub kd: [f64; 12],
    pub torque_limit: [f64; 12],
    torques: [f64; 12],
    /// The file's own passive joint damping and friction loss, which randomization adds to.
    own_losses: [(f64, f64); 12],
}

impl RobotSim {
    /// Binds `robot` to a compiled scene that contains it (see [`Robot::compile`]).
    pub fn new(robot: &Robot, model: &Model) -> Result<Self, RobotError> {
        let raw = model.raw();
        let missing = |what: &str, name: &str| RobotError::NotAQuadruped(format!("the scene has no {what} '{name}'"));
        let joint =
            |name: &str| model.id(quadnav_physics::MjtObjBase::mjOBJ_JOINT, name).ok_or_else(|| missing("joint", name));
        let base_body = model.body_id(&robot.base_body).ok_or_else(|| missing("body", &robot.base_body))?;
        let free = (0..raw.ffi().njnt as usize)
            .find(|&j| raw.jnt_type()[j] == MjtJoint::mjJNT_FREE && raw.jnt_bodyid()[j] as usize == base_body)
            .ok_or_else(|| missing("free joint on", &robot.base_body))?;
        let mut qpos_adr = [0; 12];
        let mut dof_adr = [0; 12];
        for (i, name) in robot.joints.iter().enumerate() {
            let j = joint(name)?;
            qpos_adr[i] = raw.jnt_qposadr()[j] as usize;
            dof_adr[i] = raw.jnt_dofadr()[j] as usize;
        }
        let geom_body = raw.geom_bodyid();
        let mut foot_geoms = [0; 4];
        for (i, foot) in robot.feet.iter().enumerate() {
            let body = model.body_id(&foot.body).ok_or_else(|| missing("body", &foot.body))?;
            foot_geoms[i] = (0..geom_body.len())
                .filter(|&g| geom_body[g] as usize == body)
                .nth(foot.geom_in_body)
                .ok_or_else(|| missing("foot geom in", &foot.body))?;
        }
        let mut robot_sim = Self {
            sim: Sim::new(model),
            base_body,
            base_qpos: raw.jnt_qposadr()[free] as usize,
            base_dof: raw.jnt_dofadr()[free] as usize,
            qpos_adr,
            dof_adr,
            foot_geoms,
            map: robot.joint_map,
            default_pose: robot.default_pose,
            standing_height: robot.standing_height,
            kp: robot.kp,
            kd: robot.kd,
            torque_limit: robot.torque_limit,
            torques: [0.0; 12],
            own_losses: dof_adr.map(|d| (raw.dof_damping()[d], raw.dof_frictionloss()[d])),
        };
        robot_sim.reset_standing([0.0, 0.0], 0.0, 0.0);
        Ok(robot_sim)
    }

    /// Puts the robot in its default pose at rest, heading `yaw`, feet `clearance` metres
    /// above z = 0 at (x, y).
    pub fn reset_standing(&mut self, xy: [f64; 2], yaw: f64, clearance: f64) {
        self.sim.reset();
        let (s, c) = (0.5 * yaw).sin_cos();
        let base = [xy[0], xy[1], self.standing_height + clearance, c, 0.0, 0.0, s];
        let adr = self.base_qpos;
        let pose = self.map.to_file(self.default_pose);
        let q = self.sim.qpos_mut();
        q[adr..adr + 7].copy_from_slice(&base);
        for i in 0..12 {
            q[self.qpos_adr[i]] = pose[i];
        }
        self.torques = [0.0; 12];
        self.sim.forward();
    }

    /// Advances [`quadnav_physics::TIMESTEP`] (one of the policy's four steps at 50 Hz) with the
    /// PD tracking `targets` (absolute joint angles, canonical order).
    ///
    /// A model whose physics step is smaller (a stiff file, see [`crate::external`]) takes as
    /// many steps as reach the next multiple of the stack's step, the PD recomputed before
    /// each: 2 with 2.5 ms, 5 with 1 ms, and 3 and 2 in turn with 2 ms, so the policy's 20 ms
    /// are 10 steps exactly. Counting from the simulated time keeps that true across a
    /// restored state.
    pub fn step(&mut self, targets: &[f64; 12]) -> Result<(), PhysicsError> {
        let h = self.sim.model().opt().timestep;
        let t = self.sim.time();
        let period = quadnav_physics::TIMESTEP;
        let end = ((t / period).round() + 1.0) * period;
        let substeps = ((end - t) / h).round().max(1.0) as usize;
        for _ in 0..substeps {
            let q = self.joint_pos();
            let qd = self.joint_vel();
            for i in 0..12 {
                let tau = self.kp[i] * (targets[i] - q[i]) - self.kd[i] * qd[i];
                self.torques[i] = tau.clamp(-self.torque_limit[i], self.torque_limit[i]);
            }
            let (dofs, torques) = (self.dof_adr, self.map.to_file(self.torques));
            let applied = self.sim.qfrc_applied_mut();
            for i in 0..12 {
                applied[dofs[i]] = torques[i];
            }
            self.sim.step()?;
        }
        Ok(())
    }

    /// Adds passive damping (`damping` × the joint's nominal Kd) and friction loss (`friction` ×
    /// its torque limit) to the file's own: real joints have both (the Menagerie Go2 declares
    /// 2 N·m·s/rad and 0.2 N·m), our generated ones none.
    pub fn set_joint_losses(&mut self, robot: &Robot, damping: f64, friction: f64) {
        for i in 0..12 {
            let (own_damping, own_friction) = self.own_losses[i];
            self.sim.set_dof_losses(
                self.dof_adr[i],
                own_damping + damping * robot.kd[i],
                own_friction + friction * robot.torque_limit[i],
            );
        }
    }

    pub fn default_pose(&self) -> &[f64; 12] {
        &self.default_pose
    }

    pub fn standing_height(&self) -> f64 {
        self.standing_height
    }

    /// Joint angles in canonical order and direction.
    pub fn joint_pos(&self) -> [f64; 12] {
        let q = self.sim.qpos();
        self.map.to_canonical(self.qpos_adr.map(|a| q[a]))
    }

    /// Joint velocities in canonical order and direction.
    pub fn joint_vel(&self) -> [f64; 12] {
        let v = self.sim.qvel();
        self.map.to_canonical(self.dof_adr.map(|a| v[a]))
    }

    /// The joint map this simulation applies (the robot's).
    pub fn joint_map(&self) -> &JointMap {
        &self.map
    }

    /// The torques the PD applied in the last physics step, canonical.
    pub fn torques(&self) -> &[f64; 12] {
        &self.torques
    }

    pub fn base_pos(&self) -> Vec3 {
        self.sim.body_pos(self.base_body)
    }

    pub fn base_quat(&self) -> Quat {
        self.sim.body_quat(self.base_body)
    }

    /// Base linear velocity in the base frame (a free joint's qvel holds it in the world frame).
    pub fn base_lin_vel(&self) -> Vec3 {
        let v = &self.sim.qvel()[self.base_dof..self.base_dof + 3];
        rotate_inverse(self.base_quat(), [v[0], v[1], v[2]])
    }

    /// Base angular velocity in the base frame (a free joint's qvel holds it that way already).
    pub fn base_ang_vel(&self) -> Vec3 {
        let w = &self.sim.qvel()[self.base_dof + 3..self.base_dof + 6];
        [w[0], w[1], w[2]]
    }

    pub fn base_body(&self) -> usize {
        self.base_body
    }

    /// Adds `dv` (world frame) to the base's linear velocity: a push.
    pub fn push(&mut self, dv: [f64; 3]) {
        self.sim.add_velocity(self.base_dof, dv);
    }

    pub fn foot_geoms(&self) -> &[usize; 4] {
        &self.foot_geoms
    }

    pub fn sim(&self) -> &Sim {
        &self.sim
    }

    pub fn sim_mut(&mut self) -> &mut Sim {
        &mut self.sim
    }
}

/// The outcome of [`stand_test`].
#[derive(Clone, Debug, serde::Serialize)]
pub struct StandReport {
    pub seconds: f64,
    /// Base height over the nominal standing height: the worst after the first 0.5 s, and at the end.
    pub worst_height_ratio: f64,
    pub final_height_ratio: f64,
    /// Largest tilt of the base from upright over the whole run, degrees.
    pub max_tilt_deg: f64,
    pub stands: bool,
}

/// Drops `robot` from 2 cm onto flat ground in its default pose and lets the nominal PD hold
/// that pose for `seconds`. It stands when the base stays within 15 % of its nominal height
/// (after 0.5 s to land) and tilts less than 10°.
pub fn stand_test(robot: &Robot, seconds: f64) -> Result<StandReport, RobotError> {
    let model = robot.compile(crate::FLAT_GROUND)?;
    let mut sim = RobotSim::new(robot, &model)?;
    sim.reset_standing([0.0, 0.0], 0.3, 0.02);
    let targets = *sim.default_pose();
    let steps = (seconds / quadnav_physics::TIMESTEP).round() as usize;
    let settle = (0.5 / quadnav_physics::TIMESTEP).round() as usize;
    let (mut worst_ratio, mut max_tilt) = (1.0f64, 0.0f64);
    for step in 0..steps {
        sim.step(&targets)?;
        max_tilt = max_tilt.max(quadnav_physics::math::tilt(sim.base_quat()).to_degrees());
        let ratio = sim.base_pos()[2] / robot.standing_height;
        if step >= settle && (ratio - 1.0).abs() > (worst_ratio - 1.0).abs() {
            worst_ratio = ratio;
        }
    }
    let final_height_ratio = sim.base_pos()[2] / robot.standing_height;
    Ok(StandReport {
        seconds,
        worst_height_ratio: worst_ratio,
        final_height_ratio,
        max_tilt_deg: max_tilt,
        stands: (worst_ratio - 1.0).abs() < 0.15 && max_tilt < 10.0,
    })
}
