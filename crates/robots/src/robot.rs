//! What quadnav knows about a quadruped, whatever file it came from: the canonical joint
//! mapping, the feet, the default pose, the motor limits and PD gains, and the measured sizes.
//!
//! Generated robots and loaded files go through the same [`Robot::describe`], which reads the
//! compiled MuJoCo model, so the builder is checked by the same code that checks a user's file.

use std::collections::BTreeMap;

use mujoco_rs::prelude::{MjtGeomBase, MjtJoint};
use quadnav_physics::math::{norm, sub};
use quadnav_physics::{MjtObjBase, Model, Sim};
use serde::{Deserialize, Serialize};

use crate::Morphology;

/// Leg order of the canonical joint layout (DESIGN §3).
pub const LEGS: [&str; 4] = ["FL", "FR", "RL", "RR"];

/// Joint roles within a leg, in canonical order.
pub const ROLES: [&str; 3] = ["hip", "thigh", "calf"];

pub const GRAVITY: f64 = 9.81;

/// Standing height as a share of the stretched leg length (hip to foot centre). Unitree's own
/// poses sit between 0.62 (Go2 `home`) and 0.73 (legged_gym's Go2 defaults).
const STANCE_HEIGHT_FRACTION: f64 = 0.7;

/// The canonical joint name for index `i` in 0..12 (`FL_hip`, `FL_thigh`, …, `RR_calf`).
pub fn canonical_joint(i: usize) -> String {
    format!("{}_{}", LEGS[i / 3], ROLES[i % 3])
}

/// Motor and PD parameters that scale with the robot's size and mass, so that every sampled
/// body can stand and walk.
///
/// The scale is `load = m g ℓ / 4`: a quarter of the robot's weight on a lever as long as the
/// leg (ℓ = thigh + calf). For a Go2 (15.2 kg, ℓ = 0.426 m) it is 15.9 N·m, and the factors
/// below give Unitree's own limits (23.7 N·m hip and thigh, 45.4 N·m knee) and standing gains
/// of Kp 70 N·m/rad, Kd 1.75 N·m·s/rad (with the ℓ / L factor below).
///
/// Kp grows further by ℓ / L (L: front-to-rear hip spacing) where the legs are longer than the
/// trunk: a tall body on a short footprint sits back on its rear legs, which compress, which
/// moves the centre of mass further back; below that stiffness one sampled body in five tipped
/// over backward within 3 s (measured on 100 seeds; with this rule none of 1000 did, worst tilt
/// 2.2°). The armature (reflected rotor inertia) scales with the motor: it keeps the explicit PD
/// damping stable at 200 Hz for the lightest calves.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotorRule {
    pub kp: f64,
    pub kd: f64,
    /// Hip (abduction), thigh and knee torque limits, N·m.
    pub torque_limit: [f64; 3],
    pub armature: f64,
    /// Passive joint damping declared in generated files.
    pub damping: f64,
}

pub fn motor_rule(total_mass: f64, leg_length: f64, hip_spacing: f64) -> MotorRule {
    let load = total_mass * GRAVITY * leg_length / 4.0;
    let kp = 4.0 * load * (leg_length / hip_spacing).max(1.0);
    MotorRule {
        kp,
        kd: 0.025 * kp,
        torque_limit: [1.5 * load, 1.5 * load, 2.9 * load],
        armature: 0.01 * load / 16.0,
        damping: 0.0,
    }
}

/// Thigh and knee angles that put the foot `foot_x` ahead of the hip (negative: behind) and
/// [`STANCE_HEIGHT_FRACTION`] of the stretched leg below it, knee pointing backward (Unitree's
/// convention: positive thigh angles swing the knee back, knee angles are negative).
///
/// A thigh much longer than the calf would fold the calf up at that height, the knee below the
/// foot; the hip then stands higher, so that the calf leans at most 60° from the line between
/// foot and hip: `b² + h² - a² = b h`.
pub fn standing_pose(thigh_length: f64, calf_length: f64, foot_x: f64) -> (f64, f64) {
    let (a, b) = (thigh_length, calf_length);
    let calf_down = 0.5 * (b + (4.0 * a * a - 3.0 * b * b).max(0.0).sqrt());
    let h = (STANCE_HEIGHT_FRACTION * (a + b)).max(calf_down).min(0.95 * (a + b));
    let d = (h * h + foot_x * foot_x).sqrt();
    let knee_interior = ((a * a + b * b - d * d) / (2.0 * a * b)).clamp(-1.0, 1.0).acos();
    let thigh_from_foot_line = ((a * a + d * d - b * b) / (2.0 * a * d)).clamp(-1.0, 1.0).acos();
    let foot_line = (-foot_x).atan2(h);
    (foot_line + thigh_from_foot_line, -(std::f64::consts::PI - knee_interior))
}

/// Where a robot came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    Preset(String),
    Sampled { seed: u64 },
    Morphology,
    File(String),
}

/// A foot: a geom given by its body and its index among that body's geoms, which stays valid
/// when the robot is placed in a scene (scenes only add world geoms).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Foot {
    pub body: String,
    pub geom_in_body: usize,
    pub radius: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Robot {
    pub name: String,
    pub origin: Origin,
    pub morphology: Option<Morphology>,
    /// A standalone MJCF document of the robot alone (no ground).
    pub mjcf: String,
    pub base_body: String,
    /// The file's joint names in canonical order (FL, FR, RL, RR × hip, thigh, calf).
    pub joints: [String; 12],
    pub feet: [Foot; 4],
    pub default_pose: [f64; 12],
    pub kp: [f64; 12],
    pub kd: [f64; 12],
    pub torque_limit: [f64; 12],
    pub joint_range: [[f64; 2]; 12],
    pub total_mass: f64,
    pub thigh_length: f64,
    pub calf_length: f64,
    /// Height of the base frame above flat ground in the default pose, feet touching.
    pub standing_height: f64,
    /// The site the planner's camera is mounted on, where the file has one.
    pub camera_site: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error(transparent)]
    Physics(#[from] quadnav_physics::PhysicsError),
    #[error(transparent)]
    Morphology(#[from] crate::MorphologyError),
    #[error("not a 12-joint quadruped: {0}")]
    NotAQuadruped(String),
    #[error("not a morphology: {0}")]
    BadMorphologyFile(String),
    #[error("unknown robot '{0}': expected go2, a1, seed:N, a morphology .json, or an MJCF or URDF file")]
    Unknown(String),
}

fn not_quadruped(msg: impl Into<String>) -> RobotError {
    RobotError::NotAQuadruped(msg.into())
}

/// The leg a joint name points to, from tokens like `FL`, `LF`, `front_left`, `lh` (left hind).
fn leg_from_name(name: &str) -> Option<usize> {
    let lower = name.to_ascii_lowercase();
    let tokens: Vec<&str> = lower.split(|c: char| !c.is_ascii_alphanumeric()).filter(|t| !t.is_empty()).collect();
    let code = |t: &str| match t {
        "fl" | "lf" => Some(0),
        "fr" | "rf" => Some(1),
        "rl" | "lr" | "hl" | "lh" | "bl" | "lb" => Some(2),
        "rr" | "hr" | "rh" | "br" | "rb" => Some(3),
        _ => None,
    };
    if let Some(leg) = tokens.iter().find_map(|t| code(t)) {
        return Some(leg);
    }
    let has = |words: &[&str]| tokens.iter().any(|t| words.contains(t));
    let front = has(&["front", "fore"]);
    let rear = has(&["rear", "hind", "back"]);
    let left = has(&["left"]);
    let right = has(&["right"]);
    match (front, rear, left, right) {
        (true, false, true, false) => Some(0),
        (true, false, false, true) => Some(1),
        (false, true, true, false) => Some(2),
        (false, true, false, true) => Some(3),
        _ => None,
    }
}

impl Robot {
    /// Reads a robot from a standalone MJCF document: finds the floating base, the 12 hinges
    /// and their legs, the feet, the default pose (the `home` keyframe, else the first
    /// keyframe, else [`standing_pose`]), the torque limits (the file's actuators, else
    /// [`motor_rule`]) and the nominal gains ([`motor_rule`] times `gain_factors`).
    pub fn describe(
        name: &str,
        origin: Origin,
        morphology: Option<Morphology>,
        mjcf: String,
        gain_factors: (f64, f64),
    ) -> Result<Self, RobotError> {
        Self::describe_in(name, origin, morphology, mjcf, gain_factors, "").map(|(robot, _)| robot)
    }

    /// [`Robot::describe`] with `world` added to the document, in one MuJoCo compile (half the
    /// cost of describing and then compiling the scene, which matters when every episode
    /// brings a new body). Returns the compiled scene too, its actuators switched off.
    pub fn describe_in(
        name: &str,
        origin: Origin,
        morphology: Option<Morphology>,
        mjcf: String,
        gain_factors: (f64, f64),
        world: &str,
    ) -> Result<(Self, Model), RobotError> {
        let model = Model::from_mjcf(&with_world(&mjcf, world))?;
        let raw = model.raw();
        let jnt_type = raw.jnt_type();
        let jnt_body = raw.jnt_bodyid();
        let parent = raw.body_parentid();
        let joint_name =
            |j: usize| model.name(MjtObjBase::mjOBJ_JOINT, j).map(str::to_string).unwrap_or(format!("joint {j}"));

        let free: Vec<usize> = (0..jnt_type.len()).filter(|&j| jnt_type[j] == MjtJoint::mjJNT_FREE).collect();
        let base = match free.as_slice() {
            [j] => jnt_body[*j] as usize,
            [] => return Err(not_quadruped("no free joint: the base must be a floating body")),
            _ => return Err(not_quadruped(format!("{} free joints: expected one robot", free.len()))),
        };
        let others: Vec<String> = (0..jnt_type.len())
            .filter(|&j| !matches!(jnt_type[j], MjtJoint::mjJNT_FREE | MjtJoint::mjJNT_HINGE))
            .map(joint_name)
            .collect();
        if !others.is_empty() {
            return Err(not_quadruped(format!(
                "ball or slide joints ({}) where only hinges are expected",
                others.join(", ")
            )));
        }
        let hinges: Vec<usize> = (0..jnt_type.len()).filter(|&j| jnt_type[j] == MjtJoint::mjJNT_HINGE).collect();
        if hinges.len() != 12 {
            return Err(not_quadruped(format!("{} hinge joints; a quadruped has 12, three per leg", hinges.len())));
        }
        let is_ancestor = |a: usize, mut b: usize| {
            while b != 0 {
                b = parent[b] as usize;
                if b == a {
                    return true;
                }
            }
            false
        };
        // Each leg is a chain of three hinges: hip (abduction), thigh, knee, root to tip.
        let depth = |j: usize| {
            hinges.iter().filter(|&&k| k != j && is_ancestor(jnt_body[k] as usize, jnt_body[j] as usize)).count()
        };
        let mut chains: Vec<Vec<usize>> = Vec::new();
        for &root in hinges.iter().filter(|&&j| depth(j) == 0) {
            let mut chain: Vec<usize> = hinges
                .iter()
                .copied()
                .filter(|&k| k == root || is_ancestor(jnt_body[root] as usize, jnt_body[k] as usize))
                .collect();
            chain.sort_by_key(|&k| depth(k));
            chains.push(chain);
        }
        if chains.len() != 4 || chains.iter().any(|c| c.len() != 3 || (0..3).any(|i| depth(c[i]) != i)) {
            let sizes: Vec<String> = chains.iter().map(|c| c.len().to_string()).collect();
            return Err(not_quadruped(format!(
                "the hinges form {} chains of sizes [{}]; a quadruped has four legs of three joints in series",
                chains.len(),
                sizes.join(", ")
            )));
        }

        let mut sim = Sim::new(&model);
        let key = (0..raw.ffi().nkey as usize)
            .find(|&k| model.name(MjtObjBase::mjOBJ_KEY, k) == Some("home"))
            .or(if raw.ffi().nkey > 0 { Some(0) } else { None });
        let qposadr = raw.jnt_qposadr();
        // Anchors and feet are read in the reference configuration, base at the origin.
        sim.forward();
        let base_pos = sim.body_pos(base);
        let base_quat = sim.body_quat(base);
        let in_base = |p: [f64; 3]| quadnav_physics::math::rotate_inverse(base_quat, sub(p, base_pos));

        // Legs: by the joints' names where they say, checked against where the hip sits.
        let mut legs: [Option<Vec<usize>>; 4] = Default::default();
        for chain in &chains {
            let hip = in_base(sim.joint_anchor(chain[0]));
            let by_position = match (hip[0] > 0.0, hip[1] > 0.0) {
                (true, true) => 0,
                (true, false) => 1,
                (false, true) => 2,
                (false, false) => 3,
            };
            let named: Vec<Option<usize>> = chain.iter().map(|&j| leg_from_name(&joint_name(j))).collect();
            let leg = match named.iter().flatten().next() {
                Some(&leg) => {
                    if named.iter().flatten().any(|&l| l != leg) {
                        return Err(not_quadruped(format!(
                            "the joint names of one leg disagree: {}",
                            chain_names(chain, &joint_name)
                        )));
                    }
                    if leg != by_position {
                        return Err(not_quadruped(format!(
                            "joint {} is named for the {} leg but its hip sits where the {} leg should be",
                            joint_name(chain[0]),
                            LEGS[leg],
                            LEGS[by_position]
                        )));
                    }
                    leg
                }
                None => by_position,
            };
            if legs[leg].replace(chain.clone()).is_some() {
                return Err(not_quadruped(format!("two legs map to {}", LEGS[leg])));
            }
        }
        let legs: Vec<Vec<usize>> = legs.into_iter().map(|l| l.expect("four distinct legs")).collect();

        // Feet: the lowest geom below each knee, spheres first.
        let geom_body = raw.geom_bodyid();
        let geom_type = raw.geom_type();
        let geom_size = raw.geom_size();
        let rbound = raw.geom_rbound();
        let mut feet = Vec::new();
        let (mut thigh_lengths, mut calf_lengths) = (Vec::new(), Vec::new());
        for chain in &legs {
            let knee_body = jnt_body[chain[2]] as usize;
            let below_knee = |g: usize| {
                let b = geom_body[g] as usize;
                b == knee_body || is_ancestor(knee_body, b)
            };
            let candidates: Vec<usize> = (0..geom_body.len()).filter(|&g| below_knee(g)).collect();
            let spheres: Vec<usize> =
                candidates.iter().copied().filter(|&g| geom_type[g] == MjtGeomBase::mjGEOM_SPHERE).collect();
            let pool = if spheres.is_empty() { &candidates } else { &spheres };
            let bottom = |g: usize| in_base(sim.geom_pos(g))[2] - rbound[g];
            let foot =
                pool.iter().copied().min_by(|&a, &b| bottom(a).total_cmp(&bottom(b))).ok_or_else(|| {
                    not_quadruped(format!("no geom below the knee {} to stand on", joint_name(chain[2])))
                })?;
            let body = geom_body[foot] as usize;
            let geom_in_body = (0..foot).filter(|&g| geom_body[g] as usize == body).count();
            let radius = if geom_type[foot] == MjtGeomBase::mjGEOM_SPHERE { geom_size[foot][0] } else { rbound[foot] };
            feet.push(Foot {
                body: model.name(MjtObjBase::mjOBJ_BODY, body).unwrap_or_default().to_string(),
                geom_in_body,
                radius,
            });
            if feet.last().unwrap().body.is_empty() {
                return Err(not_quadruped(format!(
                    "the body holding the foot of {} has no name",
                    LEGS[feet.len() - 1]
                )));
            }
            thigh_lengths.push(norm(sub(sim.joint_anchor(chain[2]), sim.joint_anchor(chain[1]))));
            calf_lengths.push(norm(sub(sim.geom_pos(foot), sim.joint_anchor(chain[2]))));
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let hip_x = |leg: usize| in_base(sim.joint_anchor(legs[leg][0]))[0];
        let hip_spacing = 0.5 * (hip_x(0) + hip_x(1) - hip_x(2) - hip_x(3));
        let (thigh_length, calf_length) = (mean(&thigh_lengths), mean(&calf_lengths));

        let canonical: Vec<usize> = legs.iter().flatten().copied().collect();
        let jnt_range = raw.jnt_range();
        let joint_range: [[f64; 2]; 12] = std::array::from_fn(|i| jnt_range[canonical[i]]);
        let default_pose: [f64; 12] = match key {
            Some(k) => {
                let nq = raw.ffi().nq as usize;
                let q = &raw.key_qpos()[k * nq..(k + 1) * nq];
                std::array::from_fn(|i| q[qposadr[canonical[i]] as usize])
            }
            None => {
                let (thigh, calf) = standing_pose(thigh_length, calf_length, 0.0);
                std::array::from_fn(|i| match i % 3 {
                    0 => 0.0,
                    1 => thigh,
                    _ => calf,
                })
            }
        };
        for (i, (&q, range)) in default_pose.iter().zip(joint_range).enumerate() {
            let limited = range[0] < range[1];
            if limited && !(range[0] - 1e-6..=range[1] + 1e-6).contains(&q) {
                return Err(not_quadruped(format!(
                    "the default pose puts {} at {q:.3} rad, outside its range [{:.3}, {:.3}]",
                    joint_name(canonical[i]),
                    range[0],
                    range[1]
                )));
            }
        }

        let total_mass: f64 = (1..raw.ffi().nbody as usize)
            .filter(|&b| b == base || is_ancestor(base, b))
            .map(|b| raw.body_mass()[b])
            .sum();
        let rule = motor_rule(total_mass, thigh_length + calf_length, hip_spacing);
        let actuator_limits = actuator_torque_limits(raw);
        let torque_limit: [f64; 12] =
            std::array::from_fn(|i| actuator_limits.get(&canonical[i]).copied().unwrap_or(rule.torque_limit[i % 3]));

        // Standing height: base at the origin, default pose, lowest foot bottom below it.
        {
            let adr = qposadr[free[0]] as usize;
            let q = sim.qpos_mut();
            q[adr..adr + 7].copy_from_slice(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
            for (i, &j) in canonical.iter().enumerate() {
                q[qposadr[j] as usize] = default_pose[i];
            }
        }
        sim.forward();
        let lowest = legs
            .iter()
            .zip(&feet)
            .map(|(_, foot)| {
                let body = model.body_id(&foot.body).expect("foot body exists");
                let g = (0..geom_body.len()).filter(|&g| geom_body[g] as usize == body).nth(foot.geom_in_body).unwrap();
                sim.geom_pos(g)[2] - foot.radius
            })
            .fold(f64::INFINITY, f64::min);
        let standing_height = sim.body_pos(base)[2] - lowest;

        let camera_site = model.id(MjtObjBase::mjOBJ_SITE, "front_camera").map(|_| "front_camera".to_string());
        let base_body = model.name(MjtObjBase::mjOBJ_BODY, base).unwrap_or("").to_string();
        if base_body.is_empty() {
            return Err(not_quadruped("the floating base body has no name"));
        }
        let robot = Self {
            name: name.to_string(),
            origin,
            morphology,
            base_body,
            joints: std::array::from_fn(|i| joint_name(canonical[i])),
            feet: feet.try_into().expect("four feet"),
            default_pose,
            kp: [rule.kp * gain_factors.0; 12],
            kd: [rule.kd * gain_factors.1; 12],
            torque_limit,
            joint_range,
            total_mass,
            thigh_length,
            calf_length,
            standing_height,
            camera_site,
            mjcf,
        };
        Ok((robot, model.without_actuation()))
    }

    /// The robot together with `world` (MJCF sections such as `<worldbody>` and `<asset>`
    /// holding ground, terrain or a building) as one MJCF document.
    pub fn scene_mjcf(&self, world: &str) -> String {
        with_world(&self.mjcf, world)
    }

    /// Compiles the robot with `world`, its own actuators switched off (quadnav's PD drives it).
    pub fn compile(&self, world: &str) -> Result<Model, RobotError> {
        Ok(Model::from_mjcf(&self.scene_mjcf(world))?.without_actuation())
    }
}

fn with_world(mjcf: &str, world: &str) -> String {
    let end = mjcf.rfind("</mujoco>").expect("an MJCF document ends with </mujoco>");
    format!("{}{}\n</mujoco>\n", &mjcf[..end], world)
}

/// Flat ground with a light, for standing tests, benchmarks and the demo.
pub const FLAT_GROUND: &str = r#"
  <worldbody>
    <light name="sun" pos="0 0 5" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" size="0 0 0.05" friction="1.0 0.005 0.0001" rgba="0.55 0.6 0.55 1"/>
  </worldbody>"#;

fn chain_names(chain: &[usize], joint_name: &impl Fn(usize) -> String) -> String {
    chain.iter().map(|&j| joint_name(j)).collect::<Vec<_>>().join(", ")
}

/// Torque limits that a file declares, by joint id: a joint's actuator force range (URDF
/// `effort` becomes one), else its actuator's force range, else the control range times the
/// gear for plain motors.
fn actuator_torque_limits(raw: &quadnav_physics::MjModel) -> BTreeMap<usize, f64> {
    use mujoco_rs::prelude::{MjtBias, MjtTrn};
    let mut limits = BTreeMap::new();
    for (j, range) in raw.jnt_actfrcrange().iter().enumerate() {
        if raw.jnt_actfrclimited()[j] && range[1] > range[0] {
            limits.insert(j, range[0].abs().max(range[1].abs()));
        }
    }
    for a in 0..raw.ffi().nu as usize {
        if raw.actuator_trntype()[a] != MjtTrn::mjTRN_JOINT {
            continue;
        }
        let joint = raw.actuator_trnid()[a][0] as usize;
        let force = raw.actuator_forcerange()[a];
        let ctrl = raw.actuator_ctrlrange()[a];
        let gear = raw.actuator_gear()[a][0].abs();
        let limit = if raw.actuator_forcelimited()[a] && force[1] > force[0] {
            force[0].abs().max(force[1].abs())
        } else if raw.actuator_ctrllimited()[a]
            && raw.actuator_biastype()[a] == MjtBias::mjBIAS_NONE
            && ctrl[1] > ctrl[0]
        {
            gear * ctrl[0].abs().max(ctrl[1].abs())
        } else {
            continue;
        };
        limits.entry(joint).or_insert(limit);
    }
    limits
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leg_names_in_common_conventions() {
        assert_eq!(leg_from_name("FL_hip_joint"), Some(0));
        assert_eq!(leg_from_name("RF_HAA"), Some(1));
        assert_eq!(leg_from_name("LH_KFE"), Some(2));
        assert_eq!(leg_from_name("rear_right_knee"), Some(3));
        assert_eq!(leg_from_name("knee"), None);
    }

    #[test]
    fn the_motor_rule_gives_unitree_like_numbers_for_a_go2() {
        let rule = motor_rule(15.2, 0.426, 0.387);
        assert!((rule.torque_limit[0] - 23.7).abs() < 1.0, "{rule:?}");
        assert!((rule.torque_limit[2] - 45.4).abs() < 2.0, "{rule:?}");
        assert!((rule.kp - 70.0).abs() < 1.0, "{rule:?}");
    }
}
