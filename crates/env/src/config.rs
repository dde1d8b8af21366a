//! Everything the environment does that one might want to change without recompiling, as TOML.
//! Unknown keys are refused, so a typo never silently keeps a default.

use serde::{Deserialize, Serialize};

pub use quadnav_terrain::{CurriculumConfig, Progress};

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
    /// The critic also sees the ground ahead of the body (`obs::HEIGHT_SCAN_AHEAD`), which the blind
    /// actor does not: its values can then foresee a step before the feet touch it.
    pub critic_height_scan: bool,
    /// How long the trunk may touch the ground without a break before the robot has fallen, s.
    /// 0 ends the episode at the first touch (legged_gym's base-contact termination). The paper's
    /// fall is the tilt alone: a trunk that brushes a step's edge and climbs on has not fallen,
    /// one that lies on the ground has.
    pub trunk_rest_seconds: f64,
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
            critic_height_scan: false,
            trunk_rest_seconds: 0.0,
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
    /// walking (docs/design.md §4's trap).
    pub vx_min_fraction: f64,
    /// Share of commands that are exactly zero (stand still).
    pub zero_probability: f64,
    /// Share of commands that turn on the spot: vx = vy = 0 and |wz| drawn from
    /// [vx_min_fraction, 1] × wz_max. The paper's commands always walk forward or back at
    /// least `vx_min_fraction` of full speed, so a policy trained on them alone need not turn
    /// in place, which the navigation loop asks for at every look-around and sharp turn.
    pub turn_probability: f64,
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
            turn_probability: 0.0,
        }
    }
}

/// Weights of the reward terms (paper Table 2 as docs/design.md §4 reads it, plus two that are off by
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
    /// Weight of the swing-foot clearance penalty (see `rewards::feet_clearance`).
    pub feet_clearance: f64,
    /// The clearance it asks for, as a share of the leg's length (thigh + calf).
    pub swing_height_fraction: f64,
    /// Weight of the stumble penalty, per foot pushing against a riser.
    pub stumble: f64,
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
            feet_clearance: 0.0,
            swing_height_fraction: 0.25,
            stumble: 0.0,
            only_positive: false,
        }
    }
}

/// Per-episode domain randomization (docs/design.md §4: legged_gym's ranges).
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
    /// Soft feet, drawn per episode: 0 is MuJoCo's default contact (solimp 0.9 0.95 0.001), 1 a
    /// rubber foot like the Menagerie Go2's and A1's, whose contact starts at 1.5 % of full
    /// stiffness and reaches it 3.1 cm deep (solimp 0.015 1 0.031). [0, 0] keeps the body's
    /// own feet. The Menagerie Go2 walks flat ground 3 times in 10 with a foot of 0.3 instead
    /// of 0.015 and every time with the default (docs/robots.md).
    pub foot_softness: [f64; 2],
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
            foot_softness: [0.0, 0.0],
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

/// `Err` with the field's name unless `ok`.
fn check(ok: bool, field: &str, why: &str) -> Result<(), String> {
    if ok { Ok(()) } else { Err(format!("{field} {why}")) }
}

/// Every float in the table, by its dotted name, must be finite.
fn check_finite(table: &toml::Table, prefix: &str) -> Result<(), String> {
    for (key, value) in table {
        let name = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        match value {
            toml::Value::Float(x) if !x.is_finite() => return Err(format!("{name} must be a finite number, got {x}")),
            toml::Value::Array(items) if items.iter().any(|v| v.as_float().is_some_and(|x| !x.is_finite())) => {
                return Err(format!("{name} must hold finite numbers"));
            }
            toml::Value::Table(inner) => check_finite(inner, &name)?,
            _ => {}
        }
    }
    Ok(())
}

impl EnvConfig {
    pub fn from_toml(text: &str, source: &str) -> Result<Self, ConfigError> {
        let config: Self =
            toml::from_str(text).map_err(|e| ConfigError::Parse(source.to_string(), e.message().to_string()))?;
        config.validate().map_err(|e| ConfigError::Parse(source.to_string(), e))?;
        Ok(config)
    }

    /// Refuses values no run can use (non-finite numbers, empty ranges, zero counts, durations
    /// that would never end), naming the field.
    pub fn validate(&self) -> Result<(), String> {
        // TOML integers are signed 64-bit: a larger seed could not be written into run.toml.
        check(self.seed <= i64::MAX as u64, "seed", "must be at most 9223372036854775807")?;
        check_finite(&toml::Table::try_from(self).expect("the config serializes"), "")?;
        check((1..=65_536).contains(&self.num_envs), "num_envs", "must be between 1 and 65536")?;
        check(self.history <= 100, "history", "must be at most 100 frames")?;
        check(self.episode_seconds > 0.0 && self.episode_seconds <= 3600.0, "episode_seconds", "must be in (0, 3600]")?;
        check((1..=100).contains(&self.decimation), "decimation", "must be between 1 and 100")?;
        check(self.trunk_rest_seconds >= 0.0, "trunk_rest_seconds", "must not be negative")?;
        check(self.action_scale > 0.0 && self.action_scale <= 10.0, "action_scale", "must be in (0, 10]")?;
        check(self.action_clip > 0.0, "action_clip", "must be positive")?;
        check((1..=1_000_000).contains(&self.body_pool), "body_pool", "must be between 1 and 1000000")?;
        let c = &self.commands;
        check(c.resample_seconds > 0.0, "commands.resample_seconds", "must be positive")?;
        check(c.reference_leg_m > 0.0, "commands.reference_leg_m", "must be positive")?;
        for (name, v) in [("vx_max", c.vx_max), ("vy_max", c.vy_max), ("wz_max", c.wz_max)] {
            check(v >= 0.0, &format!("commands.{name}"), "must not be negative")?;
        }
        for (name, p) in [
            ("vx_min_fraction", c.vx_min_fraction),
            ("zero_probability", c.zero_probability),
            ("turn_probability", c.turn_probability),
        ] {
            check((0.0..=1.0).contains(&p), &format!("commands.{name}"), "must be in [0, 1]")?;
        }
        let r = &self.rewards;
        check(r.tracking_sigma > 0.0, "rewards.tracking_sigma", "must be positive")?;
        check(r.gait_frequency >= 0.0, "rewards.gait_frequency", "must not be negative")?;
        check(r.air_time_threshold >= 0.0, "rewards.air_time_threshold", "must not be negative")?;
        check(r.swing_height_fraction >= 0.0, "rewards.swing_height_fraction", "must not be negative")?;
        let d = &self.domain;
        for (name, [lo, hi]) in [
            ("friction", d.friction),
            ("payload", d.payload),
            ("gain_factor", d.gain_factor),
            ("push_interval", d.push_interval),
            ("joint_damping", d.joint_damping),
            ("joint_friction", d.joint_friction),
            ("foot_softness", d.foot_softness),
        ] {
            check(lo <= hi, &format!("domain.{name}"), "must be a range [low, high] with low <= high")?;
        }
        check(d.friction[0] >= 0.0, "domain.friction", "must not be negative")?;
        check(d.gain_factor[0] > 0.0, "domain.gain_factor", "must be positive")?;
        check(d.push_interval[0] > 0.0, "domain.push_interval", "must be positive")?;
        check(d.joint_damping[0] >= 0.0, "domain.joint_damping", "must not be negative")?;
        check(d.joint_friction[0] >= 0.0, "domain.joint_friction", "must not be negative")?;
        check(d.foot_softness[0] >= 0.0 && d.foot_softness[1] <= 1.0, "domain.foot_softness", "must lie in [0, 1]")?;
        check(d.push_velocity >= 0.0, "domain.push_velocity", "must not be negative")?;
        check(d.action_noise >= 0.0, "domain.action_noise", "must not be negative")?;
        let o = &self.observation;
        for (name, v) in [
            ("level", o.level),
            ("lin_vel", o.lin_vel),
            ("ang_vel", o.ang_vel),
            ("gravity", o.gravity),
            ("joint_pos", o.joint_pos),
            ("joint_vel", o.joint_vel),
        ] {
            check(v >= 0.0, &format!("observation.{name}"), "must not be negative")?;
        }
        let k = &self.curriculum;
        check((1..=100).contains(&k.levels), "curriculum.levels", "must be between 1 and 100")?;
        check((1..=1000).contains(&k.columns), "curriculum.columns", "must be between 1 and 1000")?;
        let shares = [("stairs", k.stairs), ("boxes", k.boxes), ("rough", k.rough), ("slopes", k.slopes)];
        for (name, v) in shares {
            check(v >= 0.0, &format!("curriculum.{name}"), "must not be negative")?;
        }
        check(shares.iter().map(|s| s.1).sum::<f64>() > 0.0, "curriculum", "needs a positive share of some terrain")?;
        check(k.max_initial_level < k.levels, "curriculum.max_initial_level", "must be below curriculum.levels")?;
        Ok(())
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
        let config: Self = merged.try_into().map_err(parse)?;
        config.validate().map_err(|e| ConfigError::Parse(source.to_string(), e))?;
        Ok(config)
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

    #[test]
    fn values_no_run_can_use_are_refused_with_the_field_named() {
        let base = EnvConfig::default();
        for (text, field) in [
            ("episode_seconds = nan", "episode_seconds"),
            ("decimation = 0", "decimation"),
            ("action_scale = inf", "action_scale"),
            ("[rewards]\nfall = nan", "rewards.fall"),
            ("[domain]\nfriction = [1.0, 0.5]", "domain.friction"),
            ("[domain]\npayload = [0.0, nan]", "domain.payload"),
            ("[curriculum]\nlevels = 0", "curriculum.levels"),
            ("[commands]\nzero_probability = 2.0", "commands.zero_probability"),
            ("num_envs = 0", "num_envs"),
        ] {
            let err = EnvConfig::from_toml_over(text, "bad.toml", &base).unwrap_err().to_string();
            assert!(err.contains("bad.toml") && err.contains(field), "{text}: {err}");
        }
        assert!(EnvConfig::default().validate().is_ok());
    }
}
