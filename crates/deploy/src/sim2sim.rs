//! Sim-to-sim: the [`Controller`] driving a robot's file in MuJoCo on flat ground, the way it
//! would drive the robot — joints found by the names in `deploy.json`, readings in the file's
//! directions, the PD with `deploy.json`'s gains and limits — with nothing of the training
//! environment in between. The file is prepared as every robot file is for quadnav (the
//! stack's simulation options, its own actuators off); that is the simulator's side, which the
//! controller never sees.

use std::path::{Path, PathBuf};

use quadnav_env::env::FALL_TILT;
use quadnav_loco::eval::Vte;
use quadnav_loco::video::{VideoOptions, VideoWriter};
use quadnav_physics::math::{rotate_inverse, tilt};
use quadnav_physics::render::Renderer;
use quadnav_physics::{MjtJoint, MjtObjBase, Model, Sim};
use quadnav_robots::{FLAT_GROUND, Robot};

use crate::DeployError;
use crate::controller::{Controller, Imu};
use crate::description::DeployDescription;

/// The robot's base starts this far above its standing height, as in training.
const DROP_M: f64 = 0.02;

/// What a sim-to-sim run measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DeployReport {
    pub robot: String,
    pub command: [f64; 3],
    /// Simulated seconds until the end or the fall.
    pub seconds: f64,
    pub fell: bool,
    /// Mean |command − actual| per control step, base frame: vx, vy (m/s), wz (rad/s).
    pub vte: Vte,
    pub video: Option<PathBuf>,
}

/// A robot file in MuJoCo, seen through its joints' names.
struct SimRobot {
    sim: Sim,
    base_body: usize,
    base_qpos: usize,
    base_dof: usize,
    qpos_adr: [usize; 12],
    dof_adr: [usize; 12],
    /// Physics steps per control period.
    substeps: usize,
}

impl SimRobot {
    /// Binds the description's joints to the compiled model, refusing names the file lacks.
    fn new(model: &Model, description: &DeployDescription) -> Result<Self, DeployError> {
        let raw = model.raw();
        let hinges: Vec<String> = (0..raw.ffi().njnt as usize)
            .filter(|&j| raw.jnt_type()[j] == MjtJoint::mjJNT_HINGE)
            .filter_map(|j| model.name(MjtObjBase::mjOBJ_JOINT, j).map(str::to_string))
            .collect();
        let mut qpos_adr = [0; 12];
        let mut dof_adr = [0; 12];
        for (i, joint) in description.joints.iter().enumerate() {
            let j = model
                .id(MjtObjBase::mjOBJ_JOINT, &joint.file_name)
                .filter(|&j| raw.jnt_type()[j] == MjtJoint::mjJNT_HINGE)
                .ok_or_else(|| {
                    DeployError::Invalid(format!(
                        "deploy.json names joint '{}' ({}), which the robot's file does not have as a hinge \
                         (its hinges: {}); the description was made for another robot",
                        joint.file_name,
                        joint.policy_name,
                        hinges.join(", ")
                    ))
                })?;
            qpos_adr[i] = raw.jnt_qposadr()[j] as usize;
            dof_adr[i] = raw.jnt_dofadr()[j] as usize;
        }
        if hinges.len() != description.joints.len() {
            return Err(DeployError::Invalid(format!(
                "the robot's file has {} hinge joints, deploy.json describes {}",
                hinges.len(),
                description.joints.len()
            )));
        }
        let free = (0..raw.ffi().njnt as usize)
            .find(|&j| raw.jnt_type()[j] == MjtJoint::mjJNT_FREE)
            .ok_or_else(|| DeployError::Invalid("the robot's file has no floating base".into()))?;
        let period = 1.0 / description.control_hz;
        Ok(Self {
            sim: Sim::new(model),
            base_body: raw.jnt_bodyid()[free] as usize,
            base_qpos: raw.jnt_qposadr()[free] as usize,
            base_dof: raw.jnt_dofadr()[free] as usize,
            qpos_adr,
            dof_adr,
            substeps: (period / model.timestep()).round().max(1.0) as usize,
        })
    }

    /// At rest in the description's default pose, level, the base `height` above the ground.
    fn reset(&mut self, description: &DeployDescription, height: f64) {
        self.sim.reset();
        let base = self.base_qpos;
        let q = self.sim.qpos_mut();
        q[base..base + 7].copy_from_slice(&[0.0, 0.0, height, 1.0, 0.0, 0.0, 0.0]);
        for (i, joint) in description.joints.iter().enumerate() {
            q[self.qpos_adr[i]] = joint.default_position;
        }
        self.sim.forward();
    }

    /// The state estimate a robot's IMU and odometry would give (here exact).
    fn imu(&self) -> Imu {
        let v = &self.sim.qvel()[self.base_dof..self.base_dof + 6];
        let orientation = self.sim.body_quat(self.base_body);
        Imu {
            orientation,
            // A free joint's angular velocity is in the body frame already, its linear one in the world's.
            angular_velocity: [v[3], v[4], v[5]],
            linear_velocity: rotate_inverse(orientation, [v[0], v[1], v[2]]),
        }
    }

    /// Joint positions and velocities as the file has them, in the description's order.
    fn joints(&self) -> ([f64; 12], [f64; 12]) {
        let (q, v) = (self.sim.qpos(), self.sim.qvel());
        (self.qpos_adr.map(|a| q[a]), self.dof_adr.map(|a| v[a]))
    }

    /// One control period of the joint PD tracking `targets`, recomputed every physics step.
    fn step(&mut self, description: &DeployDescription, targets: &[f64; 12]) -> Result<(), DeployError> {
        for _ in 0..self.substeps {
            let (q, qd) = self.joints();
            let applied = self.sim.qfrc_applied_mut();
            for (i, joint) in description.joints.iter().enumerate() {
                let tau = joint.kp * (targets[i] - q[i]) - joint.kd * qd[i];
                applied[self.dof_adr[i]] = tau.clamp(-joint.torque_limit, joint.torque_limit);
            }
            self.sim.step()?;
        }
        Ok(())
    }
}

/// Drives `robot` (its file, prepared by quadnav) with `controller` under a fixed `command` for
/// `seconds`, writing a chase-camera video to `video` where given.
pub fn run(
    controller: &mut Controller,
    robot: &Robot,
    command: [f64; 3],
    seconds: f64,
    video: Option<(&Path, &VideoOptions)>,
) -> Result<DeployReport, DeployError> {
    let description = controller.description().clone();
    let model = robot.compile(FLAT_GROUND)?;
    let mut sim = SimRobot::new(&model, &description)?;
    sim.reset(&description, robot.standing_height + DROP_M);
    controller.reset();
    let mut writer = match video {
        Some((path, options)) => {
            let every = quadnav_loco::play::steps_per_frame(options.frames_per_second);
            let rate = (description.control_hz as usize / every).max(1);
            let writer = VideoWriter::create(path, &VideoOptions { frames_per_second: rate, ..*options })?;
            Some((writer, Renderer::new(&sim.sim, options.width, options.height)?, every))
        }
        None => None,
    };
    let steps = (seconds * description.control_hz).round() as usize;
    let mut error = [0.0; 3];
    let (mut done, mut fell) = (0, false);
    for step in 0..steps {
        let imu = sim.imu();
        let (q, qd) = sim.joints();
        let targets = controller.step(&imu, &q, &qd, command)?;
        sim.step(&description, &targets)?;
        let after = sim.imu();
        if tilt(after.orientation) > FALL_TILT {
            fell = true;
            break;
        }
        let actual = [after.linear_velocity[0], after.linear_velocity[1], after.angular_velocity[2]];
        for k in 0..3 {
            error[k] += (command[k] - actual[k]).abs();
        }
        done += 1;
        if let Some((writer, renderer, every)) = writer.as_mut()
            && step % *every == 0
        {
            let distance = 1.0 + 4.0 * robot.standing_height;
            let rgb = renderer.chase(&mut sim.sim, sim.base_body, distance, 135.0, -20.0)?;
            writer.frame(&rgb)?;
        }
    }
    if let Some((writer, _, _)) = writer {
        writer.finish()?;
    }
    let n = done.max(1) as f64;
    Ok(DeployReport {
        robot: robot.name.clone(),
        command,
        seconds: done as f64 / description.control_hz,
        fell,
        vte: Vte { vx: error[0] / n, vy: error[1] / n, wz: error[2] / n },
        video: video.map(|(p, _)| p.to_path_buf()),
    })
}
