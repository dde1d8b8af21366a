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
    std::fs::metadata(path).map_err(|e| {
        RobotError::Physics(quadnav_physics::PhysicsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })
    })?;
    let spec = MjSpec::from_xml(path).map_err(load_error)?;
    let name = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "robot".into());
    from_spec(spec, &name, Origin::File(path.display().to_string()))
}

/// Loads a robot from MJCF or URDF text, for models embedded in the binary.
pub fn load_text(name: &str, text: &str) -> Result<Robot, RobotError> {
    let spec = MjSpec::from_xml_string(text).map_err(load_error)?;
    from_spec(spec, name, Origin::File(format!("{name} (embedded)")))
}

fn from_spec(mut spec: MjSpec, name: &str, origin: Origin) -> Result<Robot, RobotError> {
    // MuJoCo fixes a URDF's root link to the world; a robot needs a floating base.
    if !has_free_joint(&spec)
        && let Some(root) = spec.world_body_mut().body_iter_mut().next()
        && root.joint_iter(false).next().is_none()
    {
        root.add_free_joint();
    }
    // Simulation options are the stack's, as for generated bodies (DESIGN: 200 Hz, implicitfast):
    // a file's timestep (MuJoCo's 2 ms default where it names none) made each of the policy's
    // actions, 4 physics steps, last 8 ms instead of 20, and the friction cone applies to the
    // world's contacts too (the Menagerie files' elliptic cones with impratio 100 cost 2-3× the
    // physics time; docs/robots.md has what each did to the policy).
    let option = spec.option_mut();
    option.timestep = quadnav_physics::TIMESTEP;
    option.integrator = mujoco_rs::prelude::MjtIntegrator::mjINT_IMPLICITFAST as i32;
    option.cone = mujoco_rs::prelude::MjtCone::mjCONE_PYRAMIDAL as i32;
    option.impratio = 1.0;
    spec.compile().map_err(load_error)?;
    let mjcf = spec.save_xml_string(XML_BUFFER).map_err(load_error)?;
    Robot::describe(name, origin, None, mjcf, (1.0, 1.0))
}

fn load_error(e: impl std::fmt::Display) -> RobotError {
    RobotError::Physics(quadnav_physics::PhysicsError::Load(quadnav_physics::one_line(&e.to_string())))
}

fn has_free_joint(spec: &MjSpec) -> bool {
    spec.joint_iter().any(|j| j.type_() == mujoco_rs::prelude::MjtJoint::mjJNT_FREE)
}

/// A generated robot from its morphology, validated against the paper's ranges.
pub fn generated(name: &str, origin: Origin, morphology: Morphology) -> Result<Robot, RobotError> {
    generated_in(name, origin, morphology, "").map(|(robot, _)| robot)
}

/// A generated robot and its scene with `world`, compiled once (see [`Robot::describe_in`]).
pub fn generated_in(
    name: &str,
    origin: Origin,
    morphology: Morphology,
    world: &str,
) -> Result<(Robot, quadnav_physics::Model), RobotError> {
    morphology.validate()?;
    let mjcf = builder::mjcf(name, &morphology);
    let gains = (morphology.motor_p_gain, morphology.motor_d_gain);
    Robot::describe_in(name, origin, Some(morphology), mjcf, gains, world)
}

/// Resolves what a user typed: `go2`, `a1`, `seed:N` (a sampled body), a morphology as a JSON
/// file (the fields of [`Morphology`]), or a path to an MJCF or URDF file.
pub fn resolve(what: &str) -> Result<Robot, RobotError> {
    if let Some(m) = presets::by_name(what) {
        return generated(what, Origin::Preset(what.to_string()), m);
    }
    if let Some(seed) = what.strip_prefix("seed:") {
        let seed: u64 = seed.parse().map_err(|_| RobotError::Unknown(what.to_string()))?;
        return sampled(seed);
    }
    let path = Path::new(what);
    if path.extension().is_some_and(|e| e == "json") {
        let text = std::fs::read_to_string(path).map_err(|e| {
            RobotError::Physics(quadnav_physics::PhysicsError::Io { path: what.to_string(), reason: e.to_string() })
        })?;
        let morphology: Morphology =
            serde_json::from_str(&text).map_err(|e| RobotError::BadMorphologyFile(format!("{what}: {e}")))?;
        let name = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
        return generated(&name, Origin::Morphology, morphology);
    }
    if path.extension().is_some() || path.exists() {
        return load(path);
    }
    Err(RobotError::Unknown(what.to_string()))
}

/// The body the sampler draws for `seed`.
pub fn sampled(seed: u64) -> Result<Robot, RobotError> {
    generated(&format!("sampled_{seed}"), Origin::Sampled { seed }, Morphology::sample(seed))
}
