//! `deploy.json`: everything a program on the robot needs to feed the exported policy and turn its
//! output into joint targets, in the robot file's own joint names and directions.

use quadnav_env::{EnvConfig, ObservationLayout};
use quadnav_robots::Robot;
use serde::{Deserialize, Serialize};

use crate::DeployError;

/// Written into every description; a file without it is not one.
pub const FORMAT: &str = "quadnav-deploy-1";

/// One joint, in the policy's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joint {
    /// The policy's name for it (`FL_hip`, …, `RR_calf`).
    pub policy_name: String,
    /// The joint's name in the robot's file.
    pub file_name: String,
    /// +1 where the file's angle is the policy's, −1 where it is negated.
    pub sign: f64,
    /// The default pose's angle, in the file's direction (rad).
    pub default_position: f64,
    /// PD gains, N·m/rad and N·m·s/rad.
    pub kp: f64,
    pub kd: f64,
    /// The motor's torque limit, N·m.
    pub torque_limit: f64,
}

/// One field of an observation frame, in order, with the scale of each of its values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Field {
    pub name: String,
    pub size: usize,
    pub scale: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Observation {
    pub frame: Vec<Field>,
    /// Frames before the current one in the policy's input, which holds the current frame
    /// followed by these, newest first.
    pub history: usize,
    /// `frame size × (history + 1)`: the ONNX input's width.
    pub size: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Action {
    /// Joint targets are `default + scale × action` (policy direction).
    pub scale: f64,
    /// Actions are clipped to ± this first.
    pub clip: f64,
}

/// The command ranges the policy was trained with for this robot's leg length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandRanges {
    pub vx: [f64; 2],
    pub vy: [f64; 2],
    pub wz: [f64; 2],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeployDescription {
    pub format: String,
    pub robot: String,
    pub joints: Vec<Joint>,
    pub action: Action,
    /// The policy's rate (Hz): one observation and one action per period.
    pub control_hz: f64,
    /// The rate the PD runs at in simulation, every physics step of this robot's model (Hz);
    /// the targets hold over each control period.
    pub physics_hz: f64,
    /// The gait clock's frequency for this robot (Hz); the clock's phase advances by
    /// `gait_frequency_hz / control_hz` after every action.
    pub gait_frequency_hz: f64,
    pub observation: Observation,
    pub commands: CommandRanges,
}

impl DeployDescription {
    /// The description of `robot` driven by a policy trained with `env` and `layout`.
    pub fn new(robot: &Robot, env: &EnvConfig, layout: &ObservationLayout) -> Self {
        let mut scales = layout.frame_scales.iter().copied();
        let frame = layout
            .frame
            .iter()
            .map(|(name, size)| Field { name: name.clone(), size: *size, scale: scales.by_ref().take(*size).collect() })
            .collect();
        let joints = (0..12)
            .map(|i| {
                let sign = robot.joint_map.sign[i];
                Joint {
                    policy_name: layout.joint_order[i].clone(),
                    file_name: robot.joints[i].clone(),
                    sign,
                    default_position: sign * robot.default_pose[i] + 0.0,
                    kp: robot.kp[i],
                    kd: robot.kd[i],
                    torque_limit: robot.torque_limit[i],
                }
            })
            .collect();
        // The environment's Froude scaling of commands and gait (docs/environment.md).
        let command_scale = ((robot.thigh_length + robot.calf_length) / env.commands.reference_leg_m).sqrt();
        let c = &env.commands;
        let range = |max: f64| [-max * command_scale, max * command_scale];
        let control_period = env.decimation as f64 * quadnav_physics::TIMESTEP;
        Self {
            format: FORMAT.into(),
            robot: robot.name.clone(),
            joints,
            action: Action { scale: layout.action_scale, clip: env.action_clip },
            control_hz: 1.0 / control_period,
            physics_hz: 1.0 / robot.timestep,
            gait_frequency_hz: env.rewards.gait_frequency / command_scale,
            observation: Observation { frame, history: layout.history, size: layout.actor_size },
            commands: CommandRanges { vx: range(c.vx_max), vy: range(c.vy_max), wz: range(c.wz_max) },
        }
    }

    pub fn load(path: &std::path::Path) -> Result<Self, DeployError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| DeployError::Io(shown.clone(), e.to_string()))?;
        let description: Self =
            serde_json::from_str(&text).map_err(|e| DeployError::Invalid(format!("{shown}: {e}")))?;
        description.validate().map_err(|e| DeployError::Invalid(format!("{shown}: {e}")))?;
        Ok(description)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("the description serializes")
    }

    /// Refuses a description no controller can run: not 12 joints, signs other than ±1,
    /// non-finite or negative gains, a frame whose sizes or scales do not add up.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!("not a quadnav deploy description (format '{}', expected '{FORMAT}')", self.format));
        }
        if self.joints.len() != 12 {
            return Err(format!("it describes {} joints; the policy drives 12", self.joints.len()));
        }
        for j in &self.joints {
            if j.sign != 1.0 && j.sign != -1.0 {
                return Err(format!("joint {} has sign {}; signs are 1 or -1", j.file_name, j.sign));
            }
            let values = [j.default_position, j.kp, j.kd, j.torque_limit];
            if values.iter().any(|v| !v.is_finite()) || j.kp < 0.0 || j.kd < 0.0 || j.torque_limit <= 0.0 {
                return Err(format!(
                    "joint {} needs a finite pose, gains >= 0 and a positive torque limit",
                    j.file_name
                ));
            }
        }
        for (name, v) in [
            ("control_hz", self.control_hz),
            ("physics_hz", self.physics_hz),
            ("action.scale", self.action.scale),
            ("action.clip", self.action.clip),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, got {v}"));
            }
        }
        if !(self.gait_frequency_hz.is_finite() && self.gait_frequency_hz >= 0.0) {
            return Err(format!("gait_frequency_hz must not be negative, got {}", self.gait_frequency_hz));
        }
        let o = &self.observation;
        if let Some(f) = o.frame.iter().find(|f| f.scale.len() != f.size) {
            return Err(format!("observation field {} has size {} but {} scales", f.name, f.size, f.scale.len()));
        }
        let frame: usize = o.frame.iter().map(|f| f.size).sum();
        if frame * (o.history + 1) != o.size {
            return Err(format!(
                "observation.size is {}, but a frame of {frame} values with {} past frames makes {}",
                o.size,
                o.history,
                frame * (o.history + 1)
            ));
        }
        Ok(())
    }
}
