//! The MuJoCo boundary of quadnav.
//!
//! Everything that touches MuJoCo goes through this crate: loading a model (MJCF or URDF) with a
//! one-line error instead of MuJoCo's multi-line report, stepping with divergence detection, and
//! the few state accessors the robots, the environment and the navigation stack need. MuJoCo is
//! reached through `mujoco-rs`, whose safe API covers nearly all of this; the only `unsafe` blocks
//! edit values of a simulation's own model copy (terrain heights, friction, mass), each with its reason.

use std::path::Path;
use std::sync::{Arc, Once};

use mujoco_rs::prelude::*;
pub use mujoco_rs::prelude::{MjModel, MjtGeom, MjtJoint, MjtObjBase};

pub mod math;
#[cfg(feature = "render")]
pub mod render;
#[cfg(feature = "viewer")]
pub mod viewer;

/// Simulation time step used throughout quadnav (docs/design.md §1: physics at 200 Hz): every generated
/// body's, and a loaded file's unless its model needs a smaller one (`quadnav_robots::external`);
/// a robot's simulation always advances this much per step it is asked for.
pub const TIMESTEP: f64 = 0.005;

/// A joint speed (rad/s or m/s) beyond which a state is treated as diverged. MuJoCo's own check
/// only fires at 1e10; exploding robots reach 1e5 rad/s long before (docs/design.md §2).
pub const MAX_SPEED: f64 = 1.0e3;

#[derive(Debug, thiserror::Error)]
pub enum PhysicsError {
    #[error("cannot read {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("MuJoCo rejected the model: {0}")]
    Load(String),
    #[error("the simulation diverged at t = {time:.3} s ({reason})")]
    Diverged { time: f64, reason: String },
}

static LOG_HOOK: Once = Once::new();

/// Routes MuJoCo's console messages (warnings about unstable states, mostly) to the `log` crate,
/// so that a diverging environment does not flood the terminal; divergence is reported through
/// [`PhysicsError::Diverged`] instead. MuJoCo's own handler also appends every warning to
/// MUJOCO_LOG.TXT in the working directory. [`Model`]'s constructors call this; code that uses
/// MuJoCo another way (mujoco-rs's `MjSpec`) calls it first.
pub fn quiet_mujoco() {
    LOG_HOOK.call_once(|| {
        // SAFETY: mujoco-rs requires that no other thread uses MuJoCo during this call. Every
        // use of MuJoCo in quadnav starts here: models are created through `Model`, whose
        // constructors all pass through this `Once`, and the one other entry (`MjSpec` in
        // quadnav-robots) calls this first; a thread that arrives while it runs blocks here
        // until it has finished.
        unsafe { install_logging_hook() };
    });
}

/// Joins MuJoCo's multi-line error report into one line.
pub fn one_line(message: &str) -> String {
    message
        .replace("model load failed: ", "")
        .replace("Error: ", "")
        .lines()
        .map(str::trim)
        .filter(|line| !line.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// A compiled MuJoCo model, shareable between threads.
#[derive(Clone, Debug)]
pub struct Model {
    raw: Arc<MjModel>,
}

impl Model {
    /// Compiles MJCF text.
    pub fn from_mjcf(xml: &str) -> Result<Self, PhysicsError> {
        quiet_mujoco();
        let raw = MjModel::from_xml_string(xml).map_err(|e| PhysicsError::Load(one_line(&e.to_string())))?;
        Ok(Self { raw: Arc::new(raw) })
    }

    /// Compiles an MJCF or URDF file (MuJoCo reads both); relative asset paths resolve against
    /// the file's folder.
    pub fn from_file(path: &Path) -> Result<Self, PhysicsError> {
        quiet_mujoco();
        if let Err(e) = std::fs::metadata(path) {
            return Err(PhysicsError::Io { path: path.display().to_string(), reason: e.to_string() });
        }
        let raw = MjModel::from_xml(path).map_err(|e| PhysicsError::Load(one_line(&e.to_string())))?;
        Ok(Self { raw: Arc::new(raw) })
    }

    /// Turns off every actuator the file declares: quadnav drives joints with its own PD
    /// through applied generalized forces (docs/design.md §3), whatever actuators a loaded file has.
    pub fn without_actuation(self) -> Self {
        let mut raw = Arc::unwrap_or_clone(self.raw);
        raw.opt_mut().disableflags |= MjtDisableBit::mjDSBL_ACTUATION as i32;
        Self { raw: Arc::new(raw) }
    }

    /// The underlying mujoco-rs model, for read-only inspection.
    pub fn raw(&self) -> &MjModel {
        &self.raw
    }

    pub fn timestep(&self) -> f64 {
        self.raw.opt().timestep
    }

    pub fn id(&self, kind: MjtObjBase, name: &str) -> Option<usize> {
        self.raw.name_to_id(kind, name)
    }

    pub fn name(&self, kind: MjtObjBase, id: usize) -> Option<&str> {
        self.raw.id_to_name(kind, id).filter(|n| !n.is_empty())
    }

    pub fn body_id(&self, name: &str) -> Option<usize> {
        self.id(MjtObjBase::mjOBJ_BODY, name)
    }
}

/// One model with its own state. Each environment owns one, so a diverged robot is reset alone
/// (docs/design.md §2), and its copy of the model can be edited in place (terrain heights, friction,
/// payload) without recompiling.
pub struct Sim {
    data: MjData<Box<MjModel>>,
}

impl Sim {
    pub fn new(model: &Model) -> Self {
        let data = MjData::new(Box::new(MjModel::clone(&model.raw)));
        Self { data }
    }

    /// This simulation's own copy of the model.
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The values of the model's custom numeric `name` (MJCF `<custom><numeric>`), if it has one.
    pub fn custom_numeric(&self, name: &str) -> Option<&[f64]> {
        let model = self.model();
        let id = model.name_to_id(MjtObjBase::mjOBJ_NUMERIC, name)?;
        let (adr, size) = (model.numeric_adr()[id] as usize, model.numeric_size()[id] as usize);
        model.numeric_data().get(adr..adr + size)
    }

    /// Overwrites a heightfield's elevations (normalized to [0, 1], row-major from -y, as in
    /// MJCF). Collisions read them directly; nothing needs recompiling.
    pub fn set_hfield(&mut self, hfield: usize, elevations: &[f32]) {
        let model = self.data.model();
        let adr = model.hfield_adr()[hfield] as usize;
        let n = (model.hfield_nrow()[hfield] * model.hfield_ncol()[hfield]) as usize;
        assert_eq!(elevations.len(), n, "heightfield {hfield} holds {n} elevations");
        // SAFETY: only the values of the elevation array change, not its size or any address
        // or count, which is what `model_mut` requires.
        let model = unsafe { self.data.model_mut() };
        model.hfield_data_mut()[adr..adr + n].copy_from_slice(elevations);
    }

    pub fn set_geom_friction(&mut self, geom: usize, sliding: f64) {
        // SAFETY: only a value changes, no counts or addresses.
        let model = unsafe { self.data.model_mut() };
        model.geom_friction_mut()[geom][0] = sliding;
    }

    /// A geom's contact impedance (MuJoCo's solimp: dmin, dmax, width, midpoint, power) and its
    /// weight when two geoms' parameters are mixed (solmix).
    pub fn set_geom_impedance(&mut self, geom: usize, solimp: [f64; 5], solmix: f64) {
        // SAFETY: only values change, no counts or addresses.
        let model = unsafe { self.data.model_mut() };
        model.geom_solimp_mut()[geom] = solimp;
        model.geom_solmix_mut()[geom] = solmix;
    }

    pub fn set_body_mass(&mut self, body: usize, mass: f64) {
        // SAFETY: only a value changes, no counts or addresses.
        let model = unsafe { self.data.model_mut() };
        model.body_mass_mut()[body] = mass;
    }

    /// A degree of freedom's passive viscous damping (N·m·s/rad) and Coulomb friction loss (N·m).
    pub fn set_dof_losses(&mut self, dof: usize, damping: f64, frictionloss: f64) {
        // SAFETY: only values change, no counts or addresses.
        let model = unsafe { self.data.model_mut() };
        model.dof_damping_mut()[dof] = damping;
        model.dof_frictionloss_mut()[dof] = frictionloss;
    }

    /// Resets to the model's reference configuration (`qpos0`), zero velocity and time.
    pub fn reset(&mut self) {
        self.data.reset();
    }

    /// Advances one time step. A state that MuJoCo found unstable (and reset), or one with a
    /// non-finite or absurd velocity, is reported as [`PhysicsError::Diverged`]; the caller
    /// decides how to restart.
    pub fn step(&mut self) -> Result<(), PhysicsError> {
        let warnings_before = self.instability_warnings();
        self.data.step();
        if self.instability_warnings() != warnings_before {
            return Err(self.diverged("MuJoCo found a non-finite or huge position, velocity or acceleration"));
        }
        if let Some(v) = self.data.qvel().iter().find(|v| !v.is_finite() || v.abs() > MAX_SPEED) {
            return Err(self.diverged(&format!("a velocity of {v:.3e}")));
        }
        Ok(())
    }

    fn diverged(&self, reason: &str) -> PhysicsError {
        PhysicsError::Diverged { time: self.data.time(), reason: reason.to_string() }
    }

    fn instability_warnings(&self) -> i32 {
        let w = self.data.warning();
        [MjtWarning::mjWARN_BADQPOS, MjtWarning::mjWARN_BADQVEL, MjtWarning::mjWARN_BADQACC]
            .iter()
            .map(|&kind| w[kind as usize].number)
            .sum()
    }

    /// Everything the next step depends on (MuJoCo's integration state: time, positions,
    /// velocities, warm start, applied forces), for exact save and restore.
    pub fn integration_state(&self) -> Vec<f64> {
        self.data.state(MjtState::mjSTATE_INTEGRATION as u32).into_vec()
    }

    /// Restores [`Sim::integration_state`] and recomputes the derived quantities.
    pub fn set_integration_state(&mut self, state: &[f64]) -> Result<(), PhysicsError> {
        self.data
            .set_state(state, MjtState::mjSTATE_INTEGRATION as u32)
            .map_err(|e| PhysicsError::Load(format!("cannot restore a saved state: {e}")))?;
        self.data.forward();
        Ok(())
    }

    /// Simulated time (s) since the last reset.
    pub fn time(&self) -> f64 {
        self.data.time()
    }

    /// Recomputes positions, velocities and contacts after the state was written by hand.
    pub fn forward(&mut self) {
        self.data.forward();
    }

    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    pub fn qpos_mut(&mut self) -> &mut [f64] {
        self.data.qpos_mut()
    }

    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    pub fn qvel_mut(&mut self) -> &mut [f64] {
        self.data.qvel_mut()
    }

    /// Generalized forces applied on top of everything else; quadnav's PD torques go here.
    pub fn qfrc_applied_mut(&mut self) -> &mut [f64] {
        self.data.qfrc_applied_mut()
    }

    /// World position of a body's frame.
    pub fn body_pos(&self, body: usize) -> [f64; 3] {
        self.data.xpos()[body]
    }

    /// World orientation of a body's frame, as a (w, x, y, z) quaternion.
    pub fn body_quat(&self, body: usize) -> [f64; 4] {
        self.data.xquat()[body]
    }

    /// World position of a joint's anchor.
    pub fn joint_anchor(&self, joint: usize) -> [f64; 3] {
        self.data.xanchor()[joint]
    }

    pub fn site_pos(&self, site: usize) -> [f64; 3] {
        self.data.site_xpos()[site]
    }

    pub fn geom_pos(&self, geom: usize) -> [f64; 3] {
        self.data.geom_xpos()[geom]
    }

    /// Geom pairs in contact now.
    pub fn contacts(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.data.contact().iter().map(|c| (c.geom[0] as usize, c.geom[1] as usize))
    }

    /// Geom pairs in contact with the force between them in the world frame (MuJoCo gives it in
    /// the contact's frame, whose rows are the normal and two tangents).
    pub fn contact_forces(&self) -> impl Iterator<Item = (usize, usize, [f64; 3])> + '_ {
        self.data.contact().iter().enumerate().map(|(i, c)| {
            let f = self.data.contact_force(i);
            let world = std::array::from_fn(|k| (0..3).map(|j| f[j] * c.frame[3 * j + k]).sum());
            (c.geom[0] as usize, c.geom[1] as usize, world)
        })
    }

    /// A geom's linear velocity in the world frame.
    pub fn geom_lin_vel(&self, geom: usize) -> [f64; 3] {
        let v = self.data.object_velocity(MjtObjBase::mjOBJ_GEOM, geom, false);
        [v[3], v[4], v[5]]
    }

    /// Adds `dv` to the linear velocity of a free joint whose velocity starts at `dof` (a push).
    /// Distances (m) along rays from `origin` in `directions` (unit vectors) to the first geom of
    /// a group in `groups` (MuJoCo's geom groups 0–5), or `None` past `max_range`.
    pub fn ray_distances(
        &mut self,
        origin: [f64; 3],
        directions: &[[f64; 3]],
        groups: [bool; 6],
        max_range: f64,
    ) -> Vec<Option<f64>> {
        let mask = groups.map(u8::from);
        let (hits, distances) = self.data.multi_ray(&origin, directions, Some(&mask), true, None, max_range, None);
        hits.iter().zip(distances).map(|(hit, d)| hit.filter(|_| d >= 0.0 && d <= max_range).map(|_| d)).collect()
    }

    pub fn add_velocity(&mut self, dof: usize, dv: [f64; 3]) {
        let v = self.data.qvel_mut();
        for k in 0..3 {
            v[dof + k] += dv[k];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BALL: &str = "<mujoco><worldbody><geom type='plane' size='5 5 1'/>\
        <body pos='0 0 1'><freejoint/><geom size='0.1'/></body></worldbody></mujoco>";

    #[test]
    fn a_dropped_ball_comes_to_rest_on_the_floor() {
        let model = Model::from_mjcf(BALL).unwrap();
        let mut sim = Sim::new(&model);
        for _ in 0..1000 {
            sim.step().unwrap();
        }
        let z = sim.qpos()[2];
        assert!((z - 0.1).abs() < 0.01, "ball rests at z = {z}");
        assert!(sim.contacts().count() >= 1);
    }

    #[test]
    fn load_errors_are_one_line() {
        let err = Model::from_mjcf("<mujoco><worldbody><body><geom size='-1'/></body></worldbody></mujoco>")
            .unwrap_err()
            .to_string();
        assert!(!err.contains('\n'), "{err}");
        assert!(err.contains("size"), "{err}");
        let err = Model::from_file(Path::new("/nonexistent/robot.xml")).unwrap_err().to_string();
        assert!(err.starts_with("cannot read /nonexistent/robot.xml"), "{err}");
    }

    #[test]
    fn absurd_velocities_are_reported_as_divergence() {
        let model = Model::from_mjcf(BALL).unwrap();
        let mut sim = Sim::new(&model);
        sim.qvel_mut()[3] = 1.0e6;
        assert!(matches!(sim.step(), Err(PhysicsError::Diverged { .. })));
        sim.reset();
        sim.qvel_mut()[0] = f64::NAN;
        assert!(matches!(sim.step(), Err(PhysicsError::Diverged { .. })));
    }

    #[test]
    fn actuation_can_be_switched_off() {
        // A file's position servo pulls its joint (about z, so gravity does not) toward ctrl = 0.
        let xml = "<mujoco><worldbody><body><joint name='j' type='hinge' damping='5'/><geom size='0.1' pos='0.2 0 0'/>\
            </body></worldbody><actuator><position joint='j' kp='50'/></actuator></mujoco>";
        let angle_after = |model: &Model| {
            let mut sim = Sim::new(model);
            sim.qpos_mut()[0] = 1.0;
            for _ in 0..1000 {
                sim.step().unwrap();
            }
            sim.qpos()[0]
        };
        let actuated = Model::from_mjcf(xml).unwrap();
        assert!(angle_after(&actuated) < 0.5, "the servo moves the joint: {}", angle_after(&actuated));
        let model = actuated.without_actuation();
        let flags = model.raw().opt().disableflags;
        assert_ne!(flags & MjtDisableBit::mjDSBL_ACTUATION as i32, 0);
        assert_eq!(angle_after(&model), 1.0, "switched off, the servo does nothing");
    }
}
