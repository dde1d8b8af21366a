//! Robots from files: any 12-joint quadruped as MJCF or URDF.
//!
//! MuJoCo parses the file (defaults, includes and URDF conversion included) into a model spec;
//! a URDF's root link, which MuJoCo fixes to the world, gets a free joint; the spec is written
//! back as one MJCF document and read by [`Robot::describe`] like any generated robot, which
//! maps its joints to the canonical order and direction ([`crate::canonical`]).
//!
//! The physics step is chosen here, per file: the stack's 5 ms unless the model needs less
//! ([`TIMESTEPS`]): a contact whose time constant is under two steps cannot be resolved at
//! that step (MuJoCo then silently softens it to two steps), and a model that diverges in a
//! short stand test at load would diverge in every episode. The policy's rate is unchanged:
//! [`crate::RobotSim::step`] always advances 5 ms.

use std::path::Path;

use mujoco_rs::prelude::{MjModel, MjSpec};

use crate::canonical::PoseSource;
use crate::robot::{Origin, Robot, RobotError};
use crate::{Morphology, builder, presets, stand_test};

/// MJCF documents of real robots are a few hundred kilobytes at most once meshes are assets.
const XML_BUFFER: usize = 1 << 22;

/// Loads a robot from an MJCF or URDF file.
pub fn load(path: &Path) -> Result<Robot, RobotError> {
    let io = |reason: String| {
        RobotError::Physics(quadnav_physics::PhysicsError::Io { path: path.display().to_string(), reason })
    };
    // MuJoCo reads a folder as a file (and reports it as one over 2 GB).
    if std::fs::metadata(path).map_err(|e| io(e.to_string()))?.is_dir() {
        return Err(io("it is a directory, not an MJCF or URDF file".into()));
    }
    quadnav_physics::quiet_mujoco();
    let spec = MjSpec::from_xml(path).map_err(load_error)?;
    let name = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "robot".into());
    from_spec(spec, &name, Origin::File(path.display().to_string()))
}

/// Loads a robot from MJCF or URDF text, for models embedded in the binary.
pub fn load_text(name: &str, text: &str) -> Result<Robot, RobotError> {
    quadnav_physics::quiet_mujoco();
    let spec = MjSpec::from_xml_string(text).map_err(load_error)?;
    from_spec(spec, name, Origin::File(format!("{name} (embedded)")))
}

/// Physics steps a file may get (s), largest first: the stack's, then the largest of the
/// smaller ones that is stable. Each divides the policy's 20 ms.
pub const TIMESTEPS: [f64; 4] = [quadnav_physics::TIMESTEP, 0.0025, 0.002, 0.001];

/// Hip heights the stand search tries, as shares of the stretched leg, until one stands.
const STAND_FRACTIONS: [f64; 4] = [0.7, 0.65, 0.75, 0.6];

/// Simulated seconds of the stand test at load: enough for a drop to settle or diverge.
const LOAD_STAND_SECONDS: f64 = 2.0;

fn from_spec(mut spec: MjSpec, name: &str, origin: Origin) -> Result<Robot, RobotError> {
    // MuJoCo fixes a URDF's root link to the world; a robot needs a floating base. A keyframe
    // written for the fixed body gets the base's pose in front, or MuJoCo would refuse its size
    // before anything could say what kind of robot the file is.
    if !has_free_joint(&spec)
        && let Some(root) = spec.world_body_mut().body_iter_mut().next()
        && root.joint_iter(false).next().is_none()
    {
        let (pos, quat) = (*root.pos(), *root.quat());
        root.add_free_joint();
        for key in spec.key_iter_mut() {
            if !key.qpos().is_empty() {
                let qpos: Vec<f64> = pos.iter().chain(&quat).chain(key.qpos()).copied().collect();
                key.set_qpos(&qpos);
            }
            if !key.qvel().is_empty() {
                let qvel: Vec<f64> = [0.0; 6].iter().chain(key.qvel()).copied().collect();
                key.set_qvel(&qvel);
            }
        }
    }
    // Simulation options are the stack's, as for generated bodies (docs/design.md §3: 200 Hz, implicitfast):
    // a file's timestep (MuJoCo's 2 ms default where it names none) made each of the policy's
    // actions, 4 physics steps, last 8 ms instead of 20, and the friction cone applies to the
    // world's contacts too (the Menagerie files' elliptic cones with impratio 100 cost 2-3× the
    // physics time; docs/robots.md has what each did to the policy).
    let option = spec.option_mut();
    option.timestep = quadnav_physics::TIMESTEP;
    option.integrator = mujoco_rs::prelude::MjtIntegrator::mjINT_IMPLICITFAST as i32;
    option.cone = mujoco_rs::prelude::MjtCone::mjCONE_PYRAMIDAL as i32;
    option.impratio = 1.0;
    let compiled = spec.compile().map_err(load_error)?;
    crate::robot::check_finite(&compiled)?;
    let contact = shortest_contact_time_constant(&compiled);
    let mut reasons: Vec<String> = Vec::new();
    for &step in &TIMESTEPS {
        if let Some(tc) = contact
            && tc < 2.0 * step - 1e-12
        {
            let why = format!("a contact time constant of {tc} s needs steps of at most {} ms", tc / 2.0 * 1e3);
            if !reasons.contains(&why) {
                reasons.push(why);
            }
            continue;
        }
        spec.option_mut().timestep = step;
        spec.compile().map_err(load_error)?;
        let mjcf = spec.save_xml_string(XML_BUFFER).map_err(load_error)?;
        match stand_at_load(name, &origin, mjcf) {
            Ok(mut robot) => {
                robot.timestep_reason = (!reasons.is_empty()).then(|| reasons.join("; "));
                return Ok(robot);
            }
            Err(RobotError::Physics(quadnav_physics::PhysicsError::Diverged { time, .. })) => {
                reasons.push(format!("the stand test diverged at t = {time:.2} s with {} ms steps", step * 1e3));
            }
            Err(e) => return Err(e),
        }
    }
    Err(RobotError::Unsupported(format!(
        "no physics step down to {} ms simulates it stably: {}",
        TIMESTEPS[TIMESTEPS.len() - 1] * 1e3,
        reasons.join("; ")
    )))
}

/// Describes the robot and drops it in the stand test: a keyframe's pose is kept whether it
/// stands or not (`robot stand` reports that); a stand search's tries the next hip height
/// until one stands, else keeps the first. A divergence is returned as the error it is.
fn stand_at_load(name: &str, origin: &Origin, mjcf: String) -> Result<Robot, RobotError> {
    let mut first = None;
    for &fraction in &STAND_FRACTIONS {
        let (robot, _) = Robot::describe_with(name, origin.clone(), None, mjcf.clone(), (1.0, 1.0), "", fraction)?;
        let searched = matches!(robot.pose_source, PoseSource::StandSearch { .. });
        let report = stand_test(&robot, LOAD_STAND_SECONDS)?;
        if report.stands || !searched {
            return Ok(robot);
        }
        first.get_or_insert(robot);
    }
    Ok(first.expect("at least one hip height tried"))
}

/// The shortest contact time constant (`solref`'s first number where positive) among the
/// model's colliding geoms, explicit contact pairs and a global override, if any. Negative
/// `solref` values give stiffness and damping directly; those are left to the stand test.
fn shortest_contact_time_constant(model: &MjModel) -> Option<f64> {
    let geoms = (0..model.ffi().ngeom as usize)
        .filter(|&g| model.geom_contype()[g] != 0 || model.geom_conaffinity()[g] != 0)
        .map(|g| model.geom_solref()[g][0]);
    let pairs = model.pair_solref().iter().map(|r| r[0]);
    let opt = model.opt();
    let overridden = opt.enableflags & mujoco_rs::prelude::MjtEnableBit::mjENBL_OVERRIDE as i32 != 0;
    let global = overridden.then_some(opt.o_solref[0]);
    geoms.chain(pairs).chain(global).filter(|&tc| tc > 0.0).min_by(f64::total_cmp)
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
