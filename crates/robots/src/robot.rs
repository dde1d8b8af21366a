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
use crate::canonical::{
    JointMap, KneeBend, LEGS, PoseSource, axis_sign, into_range, knee_bend, knee_configuration, knee_opening,
    level_thigh_axis, signed_angle, wrap_angle,
};

pub const GRAVITY: f64 = 9.81;

/// Standing height as a share of the stretched leg length (hip to foot centre). Unitree's own
/// poses sit between 0.62 (Go2 `home`) and 0.73 (legged_gym's Go2 defaults).
const STANCE_HEIGHT_FRACTION: f64 = 0.7;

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
    standing_pose_at(thigh_length, calf_length, foot_x, STANCE_HEIGHT_FRACTION)
}

/// [`standing_pose`] with the hip at `height_fraction` of the stretched leg instead of
/// [`STANCE_HEIGHT_FRACTION`] (the stand search tries a few).
pub fn standing_pose_at(thigh_length: f64, calf_length: f64, foot_x: f64, height_fraction: f64) -> (f64, f64) {
    let (a, b) = (thigh_length, calf_length);
    let calf_down = 0.5 * (b + (4.0 * a * a - 3.0 * b * b).max(0.0).sqrt());
    let h = (height_fraction * (a + b)).max(calf_down).min(0.95 * (a + b));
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

/// How a user named the robot, as `robot info` says it.
impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Origin::Preset(name) => write!(f, "preset {name}"),
            Origin::Sampled { seed } => write!(f, "sampled from the paper's ranges, seed {seed}"),
            Origin::Morphology => write!(f, "built from a morphology"),
            Origin::File(path) => write!(f, "file {path}"),
        }
    }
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
    /// The sign of each joint against the canonical direction, read from the geometry.
    /// [`crate::RobotSim`] applies it; everything below is already canonical.
    #[serde(default)]
    pub joint_map: JointMap,
    pub feet: [Foot; 4],
    /// Canonical joint angles: knees bent back, flexion negative.
    pub default_pose: [f64; 12],
    /// Where the default pose came from.
    #[serde(default = "keyframe_home")]
    pub pose_source: PoseSource,
    /// How the file's own keyframe bends each knee (FL, FR, RL, RR); `None` without one. The
    /// default pose always bends them back.
    #[serde(default)]
    pub file_knees: Option<[KneeBend; 4]>,
    pub kp: [f64; 12],
    pub kd: [f64; 12],
    pub torque_limit: [f64; 12],
    /// Canonical joint ranges (a file's range mapped through its signs); equal bounds: unlimited.
    pub joint_range: [[f64; 2]; 12],
    /// The physics step the model is compiled with (s). [`crate::RobotSim::step`] advances
    /// [`quadnav_physics::TIMESTEP`] in as many of them as that takes, so the policy's rate never
    /// changes.
    #[serde(default = "stack_timestep")]
    pub timestep: f64,
    /// Why the step is smaller than the stack's, where it is.
    #[serde(default)]
    pub timestep_reason: Option<String>,
    pub total_mass: f64,
    pub thigh_length: f64,
    pub calf_length: f64,
    /// Height of the base frame above flat ground in the default pose, feet touching.
    pub standing_height: f64,
    /// The site the planner's camera is mounted on, where the file has one.
    pub camera_site: Option<String>,
}

fn keyframe_home() -> PoseSource {
    PoseSource::Keyframe { name: "home".to_string() }
}

fn stack_timestep() -> f64 {
    quadnav_physics::TIMESTEP
}

#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error(transparent)]
    Physics(#[from] quadnav_physics::PhysicsError),
    #[error(transparent)]
    Morphology(#[from] crate::MorphologyError),
    #[error("not a 12-joint quadruped: {0}")]
    NotAQuadruped(String),
    /// A 12-joint quadruped the stack cannot walk, with the reason.
    #[error("unsupported quadruped: {0}")]
    Unsupported(String),
    #[error("not a morphology: {0}")]
    BadMorphologyFile(String),
    #[error("{0} is not a finite number")]
    NonFinite(String),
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
    /// and their legs, the feet, each joint's sign against the canonical direction
    /// ([`crate::canonical`]), the default pose, the torque limits (the file's actuators, else
    /// [`motor_rule`]) and the nominal gains ([`motor_rule`] times `gain_factors`).
    ///
    /// The default pose is the `home` keyframe, else the first keyframe, as long as it bends
    /// every knee back. Without a keyframe, or where one bends a knee forward, it is the stand
    /// search's ([`Kinematics::stand_search`]): the policy only knows knees that point back, so a
    /// forward knee is turned back where the joint ranges allow it and refused where they do not.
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
        Self::describe_with(name, origin, morphology, mjcf, gain_factors, world, STANCE_HEIGHT_FRACTION)
    }

    /// [`Robot::describe_in`] with the stand search's hip height (a share of the stretched leg).
    pub(crate) fn describe_with(
        name: &str,
        origin: Origin,
        morphology: Option<Morphology>,
        mjcf: String,
        gain_factors: (f64, f64),
        world: &str,
        stand_fraction: f64,
    ) -> Result<(Self, Model), RobotError> {
        let model = Model::from_mjcf(&with_world(&mjcf, world))?;
        check_finite(model.raw())?;
        let raw = model.raw();
        let tree = Tree { joint_body: raw.jnt_bodyid(), parent: raw.body_parentid() };
        let joint_name =
            |j: usize| model.name(MjtObjBase::mjOBJ_JOINT, j).map(str::to_string).unwrap_or(format!("joint {j}"));
        let (free_joint, base) = floating_base(raw.jnt_type(), &tree, &joint_name)?;
        let chains = leg_chains(raw.jnt_type(), &tree)?;

        let mut sim = Sim::new(&model);
        // Legs and feet are found in the reference configuration. The hips sit in the base body
        // and a foot is the end of its calf, so neither depends on the file's zero pose.
        sim.forward();
        let base_pos = sim.body_pos(base);
        let base_quat = sim.body_quat(base);
        let in_base = |p: [f64; 3]| quadnav_physics::math::rotate_inverse(base_quat, sub(p, base_pos));
        let hips: Vec<[f64; 3]> = chains.iter().map(|chain| in_base(sim.joint_anchor(chain[0]))).collect();
        let legs = assign_legs(&chains, &hips, &joint_name)?;
        let LegGeometry { feet, foot_geoms, thigh_length, calf_length } =
            leg_geometry(&model, &sim, &tree, &legs, &joint_name)?;
        let hip_x = |leg: usize| in_base(sim.joint_anchor(legs[leg][0]))[0];
        let hip_spacing = 0.5 * (hip_x(0) + hip_x(1) - hip_x(2) - hip_x(3));

        let canonical: Vec<usize> = legs.iter().flatten().copied().collect();
        let qposadr = raw.jnt_qposadr();
        let jnt_range = raw.jnt_range();
        let file_range: [[f64; 2]; 12] = std::array::from_fn(|i| jnt_range[canonical[i]]);
        let mut kin = Kinematics {
            sim,
            base,
            free_adr: qposadr[free_joint] as usize,
            qpos_adr: std::array::from_fn(|i| qposadr[canonical[i]] as usize),
            joints: std::array::from_fn(|i| canonical[i]),
            joint_body: std::array::from_fn(|i| tree.joint_body[canonical[i]] as usize),
            local_axis: std::array::from_fn(|i| raw.jnt_axis()[canonical[i]]),
            foot_geoms,
        };
        let name_of = |i: usize| joint_name(canonical[i]);
        let DefaultPose { pose: file_pose, source: pose_source, file_knees } =
            default_pose(&model, &mut kin, &file_range, stand_fraction, &name_of)?;
        kin.set(&file_pose);
        let joint_map = kin.joint_map(&name_of)?;
        let default_pose = joint_map.to_canonical(file_pose);
        let joint_range: [[f64; 2]; 12] = std::array::from_fn(|i| joint_map.range_to_canonical(i, file_range[i]));

        let total_mass: f64 = (1..raw.ffi().nbody as usize)
            .filter(|&b| b == base || tree.is_ancestor(base, b))
            .map(|b| raw.body_mass()[b])
            .sum();
        let rule = motor_rule(total_mass, thigh_length + calf_length, hip_spacing);
        let actuator_limits = actuator_torque_limits(raw);
        let torque_limit: [f64; 12] =
            std::array::from_fn(|i| actuator_limits.get(&canonical[i]).copied().unwrap_or(rule.torque_limit[i % 3]));

        // Standing height: base at the origin, default pose, lowest foot bottom below it.
        kin.set(&file_pose);
        let lowest =
            (0..4).map(|leg| kin.sim.geom_pos(kin.foot_geoms[leg])[2] - feet[leg].radius).fold(f64::INFINITY, f64::min);
        let standing_height = kin.sim.body_pos(base)[2] - lowest;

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
            joint_map,
            feet: feet.try_into().expect("four feet"),
            default_pose,
            pose_source,
            file_knees,
            kp: [rule.kp * gain_factors.0; 12],
            kd: [rule.kd * gain_factors.1; 12],
            torque_limit,
            joint_range,
            timestep: model.timestep(),
            timestep_reason: None,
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

/// The model's kinematic tree: each joint's body and each body's parent (the world is body 0).
struct Tree<'a> {
    joint_body: &'a [i32],
    parent: &'a [i32],
}

impl Tree<'_> {
    /// Whether body `a` lies on the path from body `b` to the world.
    fn is_ancestor(&self, a: usize, mut b: usize) -> bool {
        while b != 0 {
            b = self.parent[b] as usize;
            if b == a {
                return true;
            }
        }
        false
    }

    /// Whether joint `k` moves joint `j`'s body.
    fn moves(&self, k: usize, j: usize) -> bool {
        self.is_ancestor(self.joint_body[k] as usize, self.joint_body[j] as usize)
    }
}

/// The one free joint and the body it floats, refusing joints other than hinges besides it.
fn floating_base(
    joint_type: &[MjtJoint],
    tree: &Tree,
    joint_name: &impl Fn(usize) -> String,
) -> Result<(usize, usize), RobotError> {
    let free: Vec<usize> = (0..joint_type.len()).filter(|&j| joint_type[j] == MjtJoint::mjJNT_FREE).collect();
    let (free_joint, base) = match free.as_slice() {
        [j] => (*j, tree.joint_body[*j] as usize),
        [] => return Err(not_quadruped("no free joint: the base must be a floating body")),
        _ => return Err(not_quadruped(format!("{} free joints: expected one robot", free.len()))),
    };
    let others: Vec<String> = (0..joint_type.len())
        .filter(|&j| !matches!(joint_type[j], MjtJoint::mjJNT_FREE | MjtJoint::mjJNT_HINGE))
        .map(joint_name)
        .collect();
    if !others.is_empty() {
        return Err(not_quadruped(format!(
            "ball or slide joints ({}) where only hinges are expected",
            others.join(", ")
        )));
    }
    Ok((free_joint, base))
}

/// The 12 hinges as four chains of three in series (hip abduction, thigh, knee; root to tip),
/// in the order their roots come in the file.
fn leg_chains(joint_type: &[MjtJoint], tree: &Tree) -> Result<Vec<Vec<usize>>, RobotError> {
    let hinges: Vec<usize> = (0..joint_type.len()).filter(|&j| joint_type[j] == MjtJoint::mjJNT_HINGE).collect();
    if hinges.len() != 12 {
        return Err(not_quadruped(format!("{} hinge joints; a quadruped has 12, three per leg", hinges.len())));
    }
    let depth = |j: usize| hinges.iter().filter(|&&k| k != j && tree.moves(k, j)).count();
    let mut chains: Vec<Vec<usize>> = Vec::new();
    for &root in hinges.iter().filter(|&&j| depth(j) == 0) {
        let mut chain: Vec<usize> = hinges.iter().copied().filter(|&k| k == root || tree.moves(root, k)).collect();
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
    Ok(chains)
}

/// The chains in canonical leg order (FL, FR, RL, RR): by the joints' names where they say,
/// checked against where each hip sits (`hips`, in the base frame), else by the hip's place.
fn assign_legs(
    chains: &[Vec<usize>],
    hips: &[[f64; 3]],
    joint_name: &impl Fn(usize) -> String,
) -> Result<Vec<Vec<usize>>, RobotError> {
    let mut legs: [Option<Vec<usize>>; 4] = Default::default();
    for (chain, hip) in chains.iter().zip(hips) {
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
                        chain_names(chain, joint_name)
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
    Ok(legs.into_iter().map(|l| l.expect("four distinct legs")).collect())
}

/// The feet and the legs' mean segment lengths.
struct LegGeometry {
    feet: Vec<Foot>,
    foot_geoms: [usize; 4],
    thigh_length: f64,
    calf_length: f64,
}

/// Each leg's foot (below the knee, the geom reaching farthest from it, spheres first) and its
/// thigh and calf lengths, in the reference configuration `sim` holds.
fn leg_geometry(
    model: &Model,
    sim: &Sim,
    tree: &Tree,
    legs: &[Vec<usize>],
    joint_name: &impl Fn(usize) -> String,
) -> Result<LegGeometry, RobotError> {
    let raw = model.raw();
    let geom_body = raw.geom_bodyid();
    let geom_type = raw.geom_type();
    let geom_size = raw.geom_size();
    let rbound = raw.geom_rbound();
    let mut feet = Vec::new();
    let mut foot_geoms = [0; 4];
    let (mut thigh_lengths, mut calf_lengths) = (Vec::new(), Vec::new());
    for (leg, chain) in legs.iter().enumerate() {
        let knee_body = tree.joint_body[chain[2]] as usize;
        let below_knee = |g: usize| {
            let b = geom_body[g] as usize;
            b == knee_body || tree.is_ancestor(knee_body, b)
        };
        let candidates: Vec<usize> = (0..geom_body.len()).filter(|&g| below_knee(g)).collect();
        let spheres: Vec<usize> =
            candidates.iter().copied().filter(|&g| geom_type[g] == MjtGeomBase::mjGEOM_SPHERE).collect();
        let pool = if spheres.is_empty() { &candidates } else { &spheres };
        let knee = sim.joint_anchor(chain[2]);
        let reach = |g: usize| norm(sub(sim.geom_pos(g), knee)) + rbound[g];
        let foot = pool
            .iter()
            .copied()
            .max_by(|&a, &b| reach(a).total_cmp(&reach(b)))
            .ok_or_else(|| not_quadruped(format!("no geom below the knee {} to stand on", joint_name(chain[2]))))?;
        foot_geoms[leg] = foot;
        let body = geom_body[foot] as usize;
        let geom_in_body = (0..foot).filter(|&g| geom_body[g] as usize == body).count();
        let radius = if geom_type[foot] == MjtGeomBase::mjGEOM_SPHERE { geom_size[foot][0] } else { rbound[foot] };
        let body = model.name(MjtObjBase::mjOBJ_BODY, body).unwrap_or_default().to_string();
        if body.is_empty() {
            return Err(not_quadruped(format!("the body holding the foot of {} has no name", LEGS[leg])));
        }
        feet.push(Foot { body, geom_in_body, radius });
        thigh_lengths.push(norm(sub(sim.joint_anchor(chain[2]), sim.joint_anchor(chain[1]))));
        calf_lengths.push(norm(sub(sim.geom_pos(foot), sim.joint_anchor(chain[2]))));
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    Ok(LegGeometry { feet, foot_geoms, thigh_length: mean(&thigh_lengths), calf_length: mean(&calf_lengths) })
}

/// The default pose as [`default_pose`] chooses it.
struct DefaultPose {
    /// The file's joint angles, in canonical order.
    pose: [f64; 12],
    source: PoseSource,
    /// How the file's keyframe bends the knees; `None` without one.
    file_knees: Option<[KneeBend; 4]>,
}

/// The default pose: the keyframe where it bends every knee back, else the stand search's.
fn default_pose(
    model: &Model,
    kin: &mut Kinematics,
    file_range: &[[f64; 2]; 12],
    stand_fraction: f64,
    name_of: &impl Fn(usize) -> String,
) -> Result<DefaultPose, RobotError> {
    let raw = model.raw();
    let zero: [f64; 12] = std::array::from_fn(|i| raw.qpos0()[kin.qpos_adr[i]]);
    // A key that is unnamed and holds exactly the reference pose was only sized (`<size
    // nkey>`), never written; it says nothing about standing.
    let nq = raw.ffi().nq as usize;
    let written = |k: usize| {
        model.name(MjtObjBase::mjOBJ_KEY, k).is_some() || raw.key_qpos()[k * nq..(k + 1) * nq] != *raw.qpos0()
    };
    let key = (0..raw.ffi().nkey as usize).find(|&k| model.name(MjtObjBase::mjOBJ_KEY, k) == Some("home")).or((0..raw
        .ffi()
        .nkey
        as usize)
        .find(|&k| written(k)));
    let Some(k) = key else {
        let searched = kin.stand_search(zero, file_range, stand_fraction, name_of).map_err(|e| {
            RobotError::Unsupported(format!(
                "the file has no keyframe and the stand search found no standing pose with the knees back: {e}; \
                 the policy walks on knees that point back"
            ))
        })?;
        let why = "the file has no keyframe".to_string();
        let source = PoseSource::StandSearch { height_fraction: stand_fraction, why };
        return Ok(DefaultPose { pose: searched, source, file_knees: None });
    };
    let key_name = model.name(MjtObjBase::mjOBJ_KEY, k).map(str::to_string).unwrap_or(format!("{k}"));
    let q = &raw.key_qpos()[k * nq..(k + 1) * nq];
    let pose: [f64; 12] = std::array::from_fn(|i| q[kin.qpos_adr[i]]);
    for (i, (&q, range)) in pose.iter().zip(file_range).enumerate() {
        if range[0] < range[1] && !(range[0] - 1e-6..=range[1] + 1e-6).contains(&q) {
            return Err(not_quadruped(format!(
                "the default pose puts {} at {q:.3} rad, outside its range [{:.3}, {:.3}]",
                name_of(i),
                range[0],
                range[1]
            )));
        }
    }
    kin.set(&pose);
    let map = kin.joint_map(name_of)?;
    let knees = kin.knees(&map);
    if knees.iter().all(|&b| b == KneeBend::Back) {
        return Ok(DefaultPose { pose, source: PoseSource::Keyframe { name: key_name }, file_knees: Some(knees) });
    }
    let bent: Vec<&str> = (0..4).filter(|&l| knees[l] == KneeBend::Forward).map(|l| LEGS[l]).collect();
    let what =
        format!("keyframe '{key_name}' bends the {} knees forward ({})", bent.join(", "), knee_configuration(&knees));
    let searched = kin.stand_search(pose, file_range, stand_fraction, name_of).map_err(|e| {
        RobotError::Unsupported(format!(
            "{what} and they cannot stand bent back: {e}; the policy walks on knees that point back"
        ))
    })?;
    let source = PoseSource::StandSearch { height_fraction: stand_fraction, why: what };
    Ok(DefaultPose { pose: searched, source, file_knees: Some(knees) })
}

/// At most this many rounds of the stand search per leg; a planar leg needs two.
const STAND_SEARCH_ROUNDS: usize = 20;

/// The robot's kinematics on its own model, base at the origin, for reading axes, anchors and
/// feet at any joint angles (given as the file's, in canonical order).
struct Kinematics {
    sim: Sim,
    base: usize,
    free_adr: usize,
    qpos_adr: [usize; 12],
    joints: [usize; 12],
    joint_body: [usize; 12],
    local_axis: [[f64; 3]; 12],
    foot_geoms: [usize; 4],
}

impl Kinematics {
    fn set(&mut self, pose: &[f64; 12]) {
        let q = self.sim.qpos_mut();
        q[self.free_adr..self.free_adr + 7].copy_from_slice(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        for i in 0..12 {
            q[self.qpos_adr[i]] = pose[i];
        }
        self.sim.forward();
    }

    fn in_base(&self, p: [f64; 3]) -> [f64; 3] {
        quadnav_physics::math::rotate_inverse(self.sim.body_quat(self.base), sub(p, self.sim.body_pos(self.base)))
    }

    /// Joint `i`'s axis in the base frame, in the file's direction.
    fn axis(&self, i: usize) -> [f64; 3] {
        let world = quadnav_physics::math::rotate(self.sim.body_quat(self.joint_body[i]), self.local_axis[i]);
        quadnav_physics::math::rotate_inverse(self.sim.body_quat(self.base), world)
    }

    fn anchor(&self, i: usize) -> [f64; 3] {
        self.in_base(self.sim.joint_anchor(self.joints[i]))
    }

    fn foot(&self, leg: usize) -> [f64; 3] {
        self.in_base(self.sim.geom_pos(self.foot_geoms[leg]))
    }

    /// Each joint's sign against its canonical axis at the current pose.
    fn joint_map(&self, name: &impl Fn(usize) -> String) -> Result<JointMap, RobotError> {
        let mut map = JointMap::default();
        for i in 0..12 {
            map.sign[i] = axis_sign(i % 3, self.axis(i)).map_err(|e| {
                not_quadruped(format!("{} joint {} {e}", ["abduction", "thigh", "knee"][i % 3], name(i)))
            })?;
        }
        Ok(map)
    }

    /// How each knee bends at the current pose, seen about its canonical axis.
    fn knees(&self, map: &JointMap) -> [KneeBend; 4] {
        std::array::from_fn(|leg| {
            let (t, k) = (3 * leg + 1, 3 * leg + 2);
            let axis = quadnav_physics::math::scale(self.axis(k), map.sign[k]);
            knee_bend(knee_opening(self.anchor(t), self.anchor(k), self.foot(leg), axis))
        })
    }

    /// The stand search: joint angles (the file's) that stand each leg in a vertical plane with
    /// its foot under the thigh joint, the hip at `fraction` of the stretched leg (as
    /// [`standing_pose_at`]) and the knee bent back, found from the axes and anchors the model
    /// has rather than from its zero pose, so a file whose zero folds or stretches the legs
    /// stands like one whose zero hangs them straight. Starting from `start`, per leg: the hip
    /// turns the thigh axis level, the knee opens to the angle the height needs, the thigh
    /// swings the foot under itself, repeated until nothing moves (legs that are not quite planar
    /// couple the three).
    fn stand_search(
        &mut self,
        start: [f64; 12],
        ranges: &[[f64; 2]; 12],
        fraction: f64,
        name: &impl Fn(usize) -> String,
    ) -> Result<[f64; 12], String> {
        let mut q = start;
        for leg in 0..4 {
            let (h, t, k) = (3 * leg, 3 * leg + 1, 3 * leg + 2);
            for _ in 0..STAND_SEARCH_ROUNDS {
                let before = [q[h], q[t], q[k]];
                self.set(&q);
                q[h] += level_thigh_axis(self.axis(h), self.axis(t));
                self.set(&q);
                let st = axis_sign(1, self.axis(t)).map_err(|e| format!("thigh joint {} {e}", name(t)))?;
                let sk = axis_sign(2, self.axis(k)).map_err(|e| format!("knee joint {} {e}", name(k)))?;
                let (yt, yk) =
                    (quadnav_physics::math::scale(self.axis(t), st), quadnav_physics::math::scale(self.axis(k), sk));
                let (hip, knee, foot) = (self.anchor(t), self.anchor(k), self.foot(leg));
                let planar = |v: [f64; 3], axis: [f64; 3]| {
                    let n = quadnav_physics::math::scale(axis, 1.0 / norm(axis));
                    let along = v[0] * n[0] + v[1] * n[1] + v[2] * n[2];
                    norm(sub(v, quadnav_physics::math::scale(n, along)))
                };
                let (a, b) = (planar(sub(knee, hip), yt), planar(sub(foot, knee), yk));
                let (_, knee_angle) = standing_pose_at(a, b, 0.0, fraction);
                let opening = std::f64::consts::PI + knee_angle;
                q[k] += sk * wrap_angle(opening - knee_opening(hip, knee, foot, yk));
                self.set(&q);
                let (hip, foot) = (self.anchor(t), self.foot(leg));
                q[t] += st * signed_angle(sub(foot, hip), [0.0, 0.0, -1.0], yt);
                if before.iter().zip([q[h], q[t], q[k]]).all(|(a, b)| (a - b).abs() < 1e-12) {
                    break;
                }
            }
            for j in [h, t, k] {
                q[j] = into_range(q[j], ranges[j], start[j]).ok_or_else(|| {
                    format!(
                        "{} would stand at {:.3} rad, outside its range [{:.3}, {:.3}]",
                        name(j),
                        wrap_angle(q[j]),
                        ranges[j][0],
                        ranges[j][1]
                    )
                })?;
            }
        }
        self.set(&q);
        let map = self.joint_map(name).map_err(|e| e.to_string())?;
        let knees = self.knees(&map);
        for (leg, (bend, leg_name)) in knees.iter().zip(LEGS).enumerate() {
            let (t, k) = (3 * leg + 1, 3 * leg + 2);
            let (hip, foot) = (self.anchor(t), self.foot(leg));
            if (foot[0] - hip[0]).abs() > 0.01 || foot[2] > hip[2] || *bend != KneeBend::Back {
                return Err(format!(
                    "no pose of {} and {} puts the {leg_name} foot under its hip with the knee back",
                    name(t),
                    name(k)
                ));
            }
        }
        Ok(q)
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
/// Refuses a model parameter that is NaN or infinite, by element and attribute: MuJoCo compiles
/// some (a body's offset, a joint's range) with no more than a warning, and writing the model
/// back as MJCF then drops them, so that the robot silently loses a leg offset or a joint limit.
pub(crate) fn check_finite(raw: &quadnav_physics::MjModel) -> Result<(), RobotError> {
    fn rows<const N: usize>(rows: &[[f64; N]]) -> Option<usize> {
        rows.iter().position(|r| r.iter().any(|x| !x.is_finite()))
    }
    fn scalars(values: &[f64]) -> Option<usize> {
        values.iter().position(|x| !x.is_finite())
    }
    let of_dof = |dof: Option<usize>| dof.map(|d| raw.dof_jntid()[d] as usize);
    let nq = raw.ffi().nq.max(1) as usize;
    let (body, joint, geom, actuator) =
        (MjtObjBase::mjOBJ_BODY, MjtObjBase::mjOBJ_JOINT, MjtObjBase::mjOBJ_GEOM, MjtObjBase::mjOBJ_ACTUATOR);
    let checks = [
        (body, "body", "pos", rows(raw.body_pos())),
        (body, "body", "quat", rows(raw.body_quat())),
        (body, "body", "mass", scalars(raw.body_mass())),
        (body, "body", "inertia", rows(raw.body_inertia())),
        (body, "body", "ipos", rows(raw.body_ipos())),
        (joint, "joint", "pos", rows(raw.jnt_pos())),
        (joint, "joint", "axis", rows(raw.jnt_axis())),
        (joint, "joint", "range", rows(raw.jnt_range())),
        (joint, "joint", "actuatorfrcrange", rows(raw.jnt_actfrcrange())),
        (joint, "joint", "damping", of_dof(scalars(raw.dof_damping()))),
        (joint, "joint", "armature", of_dof(scalars(raw.dof_armature()))),
        (joint, "joint", "frictionloss", of_dof(scalars(raw.dof_frictionloss()))),
        (geom, "geom", "size", rows(raw.geom_size())),
        (geom, "geom", "pos", rows(raw.geom_pos())),
        (geom, "geom", "quat", rows(raw.geom_quat())),
        (geom, "geom", "friction", rows(raw.geom_friction())),
        (actuator, "actuator", "gear", rows(raw.actuator_gear())),
        (actuator, "actuator", "ctrlrange", rows(raw.actuator_ctrlrange())),
        (actuator, "actuator", "forcerange", rows(raw.actuator_forcerange())),
        (MjtObjBase::mjOBJ_KEY, "keyframe", "qpos", scalars(raw.key_qpos()).map(|i| i / nq)),
    ];
    for (kind, what, attribute, bad) in checks {
        if let Some(i) = bad {
            let name = raw.id_to_name(kind, i).filter(|n| !n.is_empty());
            let element = name.map_or(format!("{what} {i}"), |n| format!("{what} '{n}'"));
            return Err(RobotError::NonFinite(format!("the {attribute} of {element}")));
        }
    }
    Ok(())
}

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
