//! Everything the environment does that one might want to change without recompiling, as TOML.
//! Unknown keys are refused, so a typo never silently keeps a default.

use serde::{Deserialize, Serialize};

pub use quadnav_terrain::CurriculumConfig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    pub num_envs: usize,
    pub seed: u64,
    /// Past frames in the actor's observation besides the current one (H).
    pub history: usize,
    pub episode_seconds: f64,
    /// MuJoCo steps of 5 ms per policy step (4: the policy runs at 50 Hz).
    pub decimation: usize,
    /// Joint targets are `default + action_scale * action`.
    pub action_scale: f64,
    /// Actions are clipped to ± this before scaling.
    pub action_clip: f64,
    /// `sampled` (a new body from paper Table 1a every episode, drawn from `body_pool` bodies),
    /// `sampled_fixed` (one body per environment for the whole run), or any robot name the CLI
    /// takes (`go2`, `a1`, a file).
    pub robots: String,
    /// How many distinct sampled bodies training draws from (the paper trains 4096).
    pub body_pool: usize,
    /// `curriculum`, or a terrain name (`flat`, `rough`, `stairs_eval`, …) for every environment.
    pub terrain: String,
    /// Environments start at random points of their first episode, so that resets spread out.
    pub randomize_start: bool,
    pub commands: CommandConfig,
    pub rewards: RewardConfig,
    pub domain: DomainConfig,
    pub observation: ObservationConfig,
    pub curriculum: CurriculumConfig,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            num_envs: 64,
            seed: 0,
            history: 5,
            episode_seconds: 20.0,
            decimation: 4,
            action_scale: 0.25,
            action_clip: 10.0,
            robots: "sampled".into(),
            body_pool: 4096,
            terrain: "curriculum".into(),
            randomize_start: true,
            commands: CommandConfig::default(),
            rewards: RewardConfig::default(),
            domain: DomainConfig::default(),
            observation: ObservationConfig::default(),
            curriculum: CurriculumConfig::default(),
        }
    }
}

/// Velocity commands, resampled every `resample_seconds`.
///
/// Ranges scale with the leg length ℓ (thigh + calf) by Froude similarity: a body walks
/// dynamically alike at speeds ∝ √(g ℓ), so every limit below is for a reference leg of
/// `reference_leg_m` (the Go2's 0.426 m) and is multiplied by √(ℓ / reference_leg_m). A robot
/// with 0.28 m legs is asked for at most 0.81 of the Go2's speed, one with 0.85 m legs 1.41.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CommandConfig {
    pub resample_seconds: f64,
    pub reference_leg_m: f64,
    pub vx_max: f64,
    pub vy_max: f64,
    pub wz_max: f64,
    /// |vx| is drawn from [vx_min_fraction, 1] × vx_max: standing still must not pay as well as
    /// walking (DESIGN §4's trap).
    pub vx_min_fraction: f64,
    /// Share of commands that are exactly zero (stand still).
    pub zero_probability: f64,
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            resample_seconds: 10.0,
            reference_leg_m: 0.426,
            vx_max: 1.0,
            vy_max: 0.5,
            wz_max: 1.0,
            vx_min_fraction: 0.4,
            zero_probability: 0.1,
        }
    }
}

/// Weights of the reward terms (paper Table 2 as DESIGN §4 reads it, plus two that are off by
/// default). Each term is multiplied by its weight and by the policy step (0.02 s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    pub tracking_lin_vel: f64,
    pub tracking_ang_vel: f64,
    pub collision: f64,
    pub fall: f64,
    pub lin_vel_z: f64,
    pub ang_vel_xy: f64,
    pub torques: f64,
    pub dof_acc: f64,
    pub action_rate: f64,
    pub action_smoothness: f64,
    pub swing_foot_force: f64,
    pub stance_foot_velocity: f64,
    pub feet_slide: f64,
    pub joint_deviation: f64,
    pub orientation: f64,
    pub feet_air_time: f64,
    pub alive: f64,
    /// σ² of the tracking kernels exp(-err² / σ²).
    pub tracking_sigma: f64,
    /// Trot frequency for the reference leg, Hz; scaled by √(reference / ℓ) per body.
    pub gait_frequency: f64,
    /// Air time that `feet_air_time` rewards above, seconds.
    pub air_time_threshold: f64,
    /// Negative totals (all terms but the fall) are clipped to zero before the fall penalty is
    /// added (legged_gym's `only_positive_rewards`). Without it, per-step penalties larger than
    /// the tracking reward make an early fall the best policy (seen: episodes of 0.27 s after
    /// 50 iterations with the paper's weights).
    pub only_positive: bool,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            tracking_lin_vel: 3.0,
            tracking_ang_vel: 1.5,
            collision: -40.0,
            fall: -300.0,
            lin_vel_z: -2.0,
            ang_vel_xy: -0.05,
            torques: -2e-4,
            dof_acc: -2.5e-8,
            action_rate: -0.05,
            action_smoothness: -0.05,
            swing_foot_force: -5.0,
            stance_foot_velocity: -15.0,
            feet_slide: -5.0,
            joint_deviation: -0.5,
            orientation: 0.0,
            feet_air_time: 0.0,
            alive: 0.0,
            tracking_sigma: 0.25,
            gait_frequency: 2.0,
            air_time_threshold: 0.25,
            only_positive: false,
        }
    }
}

/// Per-episode domain randomization (DESIGN §4: legged_gym's ranges).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DomainConfig {
    pub friction: [f64; 2],
    /// Mass added to the base, kg.
    pub payload: [f64; 2],
    /// Factors on Kp and Kd, on top of the body's own motor gain factors.
    pub gain_factor: [f64; 2],
    /// Seconds between pushes, drawn per push.
    pub push_interval: [f64; 2],
    /// Pushes add up to ± this to the base's x and y velocity, m/s.
    pub push_velocity: f64,
    /// Standard deviation of Gaussian noise on actions.
    pub action_noise: f64,
    /// Passive joint damping added, as a multiple of the body's nominal Kd (the Menagerie Go2's
    /// own is 1.1 × its Kd). Off by default (legged_gym has none); the `paper` preset and the
    /// fifth CPU stage draw [0, 1.5] and [0, 0.015], without which the Menagerie Go2 falls.
    pub joint_damping: [f64; 2],
    /// Joint friction loss added, as a fraction of the motor's torque limit (Go2: 0.0085).
    pub joint_friction: [f64; 2],
}

impl Default for DomainConfig {
    fn default() -> Self {
        Self {
            friction: [0.5, 1.25],
            payload: [-1.0, 3.0],
            gain_factor: [0.9, 1.1],
            push_interval: [10.0, 15.0],
            push_velocity: 0.5,
            action_noise: 0.01,
            joint_damping: [0.0, 0.0],
            joint_friction: [0.0, 0.0],
        }
    }
}

/// Uniform observation noise, in physical units before scaling (legged_gym's), times `level`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationConfig {
    pub level: f64,
    pub lin_vel: f64,
    pub ang_vel: f64,
    pub gravity: f64,
    pub joint_pos: f64,
    pub joint_vel: f64,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self { level: 1.0, lin_vel: 0.1, ang_vel: 0.2, gravity: 0.05, joint_pos: 0.01, joint_vel: 1.5 }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {0}: {1}")]
    Io(String, String),
    #[error("bad environment config {0}: {1}")]
    Parse(String, String),
}

impl EnvConfig {
    pub fn from_toml(text: &str, source: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse(source.to_string(), e.message().to_string()))
    }

    pub fn load(path: &std::path::Path) -> Result<Self, ConfigError> {
        Self::load_over(path, &Self::default())
    }

    /// `text`'s settings layered over `base`'s: a file names only what it changes (a training
    /// stage's few lines over its preset); tables merge key by key, unknown keys are refused.
    pub fn from_toml_over(text: &str, source: &str, base: &Self) -> Result<Self, ConfigError> {
        let parse = |e: toml::de::Error| ConfigError::Parse(source.to_string(), e.message().to_string());
        let overlay: toml::Table = toml::from_str(text).map_err(parse)?;
        let mut merged = toml::Table::try_from(base).expect("the config serializes");
        merge(&mut merged, overlay);
        merged.try_into().map_err(parse)
    }

    pub fn load_over(path: &std::path::Path, base: &Self) -> Result<Self, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| ConfigError::Io(path.display().to_string(), e.to_string()))?;
        Self::from_toml_over(&text, &path.display().to_string(), base)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("the config serializes")
    }
}

/// `overlay` written into `base`: tables recursively, every other value replaced.
fn merge(base: &mut toml::Table, overlay: toml::Table) {
    for (key, value) in overlay {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(inner)), toml::Value::Table(over)) => merge(inner, over),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_partial_files() {
        let c = EnvConfig::default();
        assert_eq!(EnvConfig::from_toml(&c.to_toml(), "default").unwrap(), c);
        let partial = EnvConfig::from_toml("num_envs = 8\n[rewards]\ntorques = -1e-5\n", "partial").unwrap();
        assert_eq!(partial.num_envs, 8);
        assert_eq!(partial.rewards.torques, -1e-5);
        assert_eq!(partial.rewards.tracking_lin_vel, 3.0);
        let err = EnvConfig::from_toml("[rewards]\ntorque = 1.0\n", "typo.toml").unwrap_err().to_string();
        assert!(err.contains("typo.toml") && err.contains("torque"), "{err}");
    }

    #[test]
    fn a_partial_file_layers_over_its_base() {
        let mut base = EnvConfig { num_envs: 4096, ..EnvConfig::default() };
        base.rewards.torques = -1e-5;
        base.domain.joint_damping = [0.0, 1.5];
        let stage = "[rewards]\nfall = -50.0\n[domain]\njoint_friction = [0.0, 0.01]\n";
        let layered = EnvConfig::from_toml_over(stage, "stage.toml", &base).unwrap();
        let mut expected = base.clone();
        expected.rewards.fall = -50.0;
        expected.domain.joint_friction = [0.0, 0.01];
        assert_eq!(layered, expected);
        let err = EnvConfig::from_toml_over("[domain]\nfriction_range = 1\n", "typo.toml", &base).unwrap_err();
        assert!(err.to_string().contains("typo.toml") && err.to_string().contains("friction_range"), "{err}");
    }
}
