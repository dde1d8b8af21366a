//! The robot-side loop: readings in, joint targets out, at the policy's rate.
//!
//! This is a code path of its own, built from `deploy.json` alone: it shares nothing with the
//! training environment's observation code, so that it is what a program on the robot would
//! do (a test checks that both give the same observation for the same state).

use std::f64::consts::PI;
use std::path::Path;

use quadnav_physics::math::projected_gravity;

use crate::DeployError;
use crate::description::DeployDescription;
use crate::onnx::OnnxPolicy;

/// What the robot's state estimator reports, in the base frame (x forward, y left, z up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Imu {
    /// The base's orientation in the world, a (w, x, y, z) quaternion.
    pub orientation: [f64; 4],
    /// The gyroscope: angular velocity, rad/s.
    pub angular_velocity: [f64; 3],
    /// The estimated linear velocity, m/s.
    pub linear_velocity: [f64; 3],
}

/// What fills one field of a frame.
#[derive(Clone, Copy, Debug)]
enum Source {
    LinearVelocity,
    AngularVelocity,
    ProjectedGravity,
    JointPositionOffset,
    JointVelocity,
    Command,
    LastAction,
    GaitClock,
}

impl Source {
    /// The source of a field by its name in `deploy.json`, with the size it must have.
    fn named(name: &str) -> Option<(Self, usize)> {
        Some(match name {
            "base_lin_vel" => (Self::LinearVelocity, 3),
            "base_ang_vel" => (Self::AngularVelocity, 3),
            "projected_gravity" => (Self::ProjectedGravity, 3),
            "joint_pos_offset" => (Self::JointPositionOffset, 12),
            "joint_vel" => (Self::JointVelocity, 12),
            "command" => (Self::Command, 3),
            "last_action" => (Self::LastAction, 12),
            "gait_clock" => (Self::GaitClock, 2),
            _ => return None,
        })
    }
}

/// The exported policy driving a robot described by `deploy.json`, one step per control period
/// (50 Hz): it builds the observation (scales, history, last action, gait clock), runs the ONNX
/// model and returns joint position targets for the robot's PD, in the file's joint directions.
///
/// The example is a complete program; `cargo test` only compiles it (`no_run`): rustdoc links
/// doctests outside `target/`, where the MuJoCo runtime's rpath does not reach. It runs where
/// the runtime is on the library path (`LD_LIBRARY_PATH=third_party/mujoco/lib`).
///
/// ```no_run
/// use quadnav_deploy::{Controller, Imu, export};
///
/// // Export the shipped policy for the Go2 preset, then drive it for one step.
/// let dir = std::env::temp_dir().join(format!("quadnav-doc-{}", std::process::id()));
/// export::write(std::path::Path::new("../../assets/policies/loco.safetensors"), "go2", &dir)?;
/// let mut controller = Controller::load(&dir.join(export::ONNX), &dir.join(export::DEPLOY))?;
/// let standing: [f64; 12] = std::array::from_fn(|i| controller.description().joints[i].default_position);
/// let imu = Imu { orientation: [1.0, 0.0, 0.0, 0.0], angular_velocity: [0.0; 3], linear_velocity: [0.0; 3] };
/// let targets = controller.step(&imu, &standing, &[0.0; 12], [0.5, 0.0, 0.0])?;
/// // The targets go to the robot's PD: tau = kp (target - q) - kd q̇, clipped to the torque limit.
/// assert!(targets.iter().zip(&standing).all(|(t, q)| (t - q).abs() < 1.0));
/// # std::fs::remove_dir_all(&dir).ok();
/// # Ok::<(), quadnav_deploy::DeployError>(())
/// ```
pub struct Controller {
    policy: OnnxPolicy,
    description: DeployDescription,
    fields: Vec<(Source, Vec<f64>)>,
    frame_size: usize,
    /// The policy's input: the current frame followed by the past ones, newest first.
    observation: Vec<f32>,
    started: bool,
    last_action: [f64; 12],
    phase: f64,
}

impl Controller {
    /// Refuses a policy and a description that do not fit each other: fields it cannot fill,
    /// an input or output width other than the description's.
    pub fn new(policy: OnnxPolicy, description: DeployDescription) -> Result<Self, DeployError> {
        description.validate().map_err(DeployError::Invalid)?;
        let mut fields = Vec::new();
        for field in &description.observation.frame {
            let (source, size) = Source::named(&field.name).ok_or_else(|| {
                DeployError::Invalid(format!(
                    "deploy.json has an observation field '{}' no robot reading fills",
                    field.name
                ))
            })?;
            if size != field.size {
                return Err(DeployError::Invalid(format!(
                    "deploy.json's field {} has {} values; it has {size}",
                    field.name, field.size
                )));
            }
            fields.push((source, field.scale.clone()));
        }
        let size = description.observation.size;
        if policy.input_size() != size {
            return Err(DeployError::Invalid(format!(
                "the ONNX policy takes {} observation values, deploy.json describes {size} ({} frames of {}): \
                 the two come from different exports",
                policy.input_size(),
                description.observation.history + 1,
                size / (description.observation.history + 1)
            )));
        }
        if policy.output_size() != description.joints.len() {
            return Err(DeployError::Invalid(format!(
                "the ONNX policy returns {} actions, deploy.json describes {} joints",
                policy.output_size(),
                description.joints.len()
            )));
        }
        Ok(Self {
            frame_size: size / (description.observation.history + 1),
            observation: vec![0.0; size],
            policy,
            description,
            fields,
            started: false,
            last_action: [0.0; 12],
            phase: 0.0,
        })
    }

    pub fn load(onnx: &Path, deploy: &Path) -> Result<Self, DeployError> {
        Self::new(OnnxPolicy::load(onnx)?, DeployDescription::load(deploy)?)
    }

    pub fn description(&self) -> &DeployDescription {
        &self.description
    }

    /// The gait clock's phase in [0, 1); it starts at 0 and advances with every step.
    pub fn phase(&self) -> f64 {
        self.phase
    }

    pub fn set_phase(&mut self, phase: f64) {
        self.phase = phase.rem_euclid(1.0);
    }

    /// The observation the last step gave the policy.
    pub fn observation(&self) -> &[f32] {
        &self.observation
    }

    /// Forgets the history and the last action: the next step starts as the first did.
    pub fn reset(&mut self) {
        self.started = false;
        self.last_action = [0.0; 12];
        self.phase = 0.0;
    }

    /// One control period: joint positions and velocities come in the policy's joint order
    /// (`deploy.json`'s `joints`) and the file's directions, the command is vx, vy (m/s) and
    /// wz (rad/s) in the base frame; returns the joint position targets, same order and
    /// directions.
    pub fn step(
        &mut self,
        imu: &Imu,
        joint_pos: &[f64; 12],
        joint_vel: &[f64; 12],
        command: [f64; 3],
    ) -> Result<[f64; 12], DeployError> {
        let readings = imu.orientation.iter().chain(&imu.angular_velocity).chain(&imu.linear_velocity);
        if readings.chain(joint_pos).chain(joint_vel).chain(&command).any(|v| !v.is_finite()) {
            return Err(DeployError::Invalid("a reading or the command is not a finite number".into()));
        }
        let frame = self.frame(imu, joint_pos, joint_vel, command);
        if self.started {
            let past = self.observation.len() - self.frame_size;
            self.observation.copy_within(..past, self.frame_size);
            self.observation[..self.frame_size].copy_from_slice(&frame);
        } else {
            for past in self.observation.chunks_mut(self.frame_size) {
                past.copy_from_slice(&frame);
            }
            self.started = true;
        }
        let raw = self.policy.run(&self.observation)?;
        if raw.iter().any(|a| !a.is_finite()) {
            return Err(DeployError::Invalid("the policy returned a non-finite action".into()));
        }
        let a = &self.description.action;
        self.last_action = std::array::from_fn(|i| f64::from(raw[i]).clamp(-a.clip, a.clip));
        self.phase = (self.phase + self.description.gait_frequency_hz / self.description.control_hz).rem_euclid(1.0);
        let joints = &self.description.joints;
        Ok(std::array::from_fn(|i| joints[i].default_position + joints[i].sign * a.scale * self.last_action[i]))
    }

    /// The current frame, scaled, in the policy's joint directions.
    fn frame(&self, imu: &Imu, joint_pos: &[f64; 12], joint_vel: &[f64; 12], command: [f64; 3]) -> Vec<f32> {
        let joints = &self.description.joints;
        let mut frame = Vec::with_capacity(self.frame_size);
        for (source, scale) in &self.fields {
            let values: Vec<f64> = match source {
                Source::LinearVelocity => imu.linear_velocity.to_vec(),
                Source::AngularVelocity => imu.angular_velocity.to_vec(),
                Source::ProjectedGravity => projected_gravity(imu.orientation).to_vec(),
                Source::JointPositionOffset => {
                    (0..12).map(|i| joints[i].sign * (joint_pos[i] - joints[i].default_position)).collect()
                }
                Source::JointVelocity => (0..12).map(|i| joints[i].sign * joint_vel[i]).collect(),
                Source::Command => command.to_vec(),
                Source::LastAction => self.last_action.to_vec(),
                Source::GaitClock => {
                    let angle = 2.0 * PI * self.phase;
                    vec![angle.sin(), angle.cos()]
                }
            };
            frame.extend(values.iter().zip(scale).map(|(v, s)| (v * s) as f32));
        }
        frame
    }
}
