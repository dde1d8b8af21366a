//! Robots from files: any 12-joint quadruped as MJCF or URDF.
//!
//! MuJoCo parses the file (defaults, includes and URDF conversion included) into a model spec;
//! a URDF's root link, which MuJoCo fixes to the world, gets a free joint; the spec is written
//! back as one MJCF document and read by [`Robot::describe`] like any generated robot.

use std::path::Path;

use mujoco_rs::prelude::MjSpec;

use crate::robot::{Origin, Robot, RobotError};
use crate::{Morphology, builder, presets};

/// MJCF documents of real robots are a few hundred kilobytes at most once meshes are assets.
const XML_BUFFER: usize = 1 << 22;

/// Loads a robot from an MJCF or URDF file.
pub fn load(path: &Path) -> Result<Robot, RobotError> {
    let load_error = |reason: String| RobotError::Physics(quadnav_physics::PhysicsError::Load(reason));
    std::fs::metadata(path).map_err(|e| {
        RobotError::Physics(quadnav_physics::PhysicsError::Io { path: path.display().to_string(), reason: e.to_string() })
    })?;
    let mut spec = MjSpec::from_xml(path).map_err(|e| load_error(one_line(&e.to_string())))?;
    let is_urdf = std::fs::read_to_string(path).map(|t| t.contains("<robot")).unwrap_or(false) && !has_free_joint(&spec);
    if is_urdf {
        let root = spec
            .world_body_mut()
            .body_iter_mut()
            .next()
            .ok_or_else(|| RobotError::NotAQuadruped("the file has no links".into()))?;
        root.add_free_joint();
    }
    spec.compile().map_err(|e| load_error(one_line(&e.to_string())))?;
    let mjcf = spec.save_xml_string(XML_BUFFER).map_err(|e| load_error(one_line(&e.to_string())))?;
    let name = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "robot".into());
    Robot::describe(&name, Origin::File(path.display().to_string()), None, mjcf, (1.0, 1.0))
}

fn has_free_joint(spec: &MjSpec) -> bool {
    spec.joint_iter().any(|j| j.type_() == mujoco_rs::prelude::MjtJoint::mjJNT_FREE)
}

fn one_line(message: &str) -> String {
    message.lines().map(str::trim).filter(|l| !l.is_empty()).collect::<Vec<_>>().join("; ")
}

/// A generated robot from its morphology, validated against the paper's ranges.
pub fn generated(name: &str, origin: Origin, morphology: Morphology) -> Result<Robot, RobotError> {
    morphology.validate()?;
    let mjcf = builder::mjcf(name, &morphology);
    Robot::describe(name, origin, Some(morphology), mjcf, (morphology.motor_p_gain, morphology.motor_d_gain))
}

/// Resolves what a user typed: `go2`, `a1`, `seed:N` (a sampled body) or a path to a file.
pub fn resolve(what: &str) -> Result<Robot, RobotError> {
    if let Some(m) = presets::by_name(what) {
        return generated(what, Origin::Preset(what.to_string()), m);
    }
    if let Some(seed) = what.strip_prefix("seed:") {
        let seed: u64 = seed.parse().map_err(|_| RobotError::Unknown(what.to_string()))?;
        return sampled(seed);
    }
    let path = Path::new(what);
    if path.extension().is_some() || path.exists() {
        return load(path);
    }
    Err(RobotError::Unknown(what.to_string()))
}

/// The body the sampler draws for `seed`.
pub fn sampled(seed: u64) -> Result<Robot, RobotError> {
    generated(&format!("sampled_{seed}"), Origin::Sampled { seed }, Morphology::sample(seed))
}
