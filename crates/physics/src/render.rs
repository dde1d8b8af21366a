//! Offscreen rendering of a simulation with MuJoCo's renderer (EGL; Mesa's software EGL where
//! there is no GPU, installed by `scripts/setup.sh --render`).

use mujoco_rs::prelude::{MjtObj, MjvCamera, MjvGeom};
use mujoco_rs::renderer::MjRenderer;

use crate::math::{cross, norm};
use crate::{PhysicsError, Sim};

/// Held by every call into the GL driver (a context's creation, scene uploads, draws, its
/// release): one renderer at a time in a process. Without it Mesa's software driver (llvmpipe,
/// Mesa 22.3) crashed with SIGSEGV in swrast_dri under `mjr_render` while a second thread drew
/// through the same code in its own context (core dump): 16 times in 400 navigation episodes
/// of textured buildings. Drawing is a small part of an episode, so the wait costs little there;
/// data collection, which is mostly drawing, runs about half as fast.
static GL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn gl_lock() -> std::sync::MutexGuard<'static, ()> {
    GL.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

pub struct Renderer {
    /// Dropped by hand, under [`GL`] (`Drop for Renderer`).
    inner: std::mem::ManuallyDrop<MjRenderer>,
    pub width: u32,
    pub height: u32,
    /// The geoms of one group that never move, drawn only in the views that can see them
    /// ([`Renderer::cull_static_groups`]); empty until then.
    static_geoms: Vec<MjvGeom>,
}

fn render_error(e: impl std::fmt::Display) -> PhysicsError {
    PhysicsError::Load(format!("rendering failed: {e} (is an EGL driver installed? run scripts/setup.sh --render)"))
}

impl Renderer {
    /// A renderer for `sim`'s model; width and height at most the model's offscreen buffer
    /// (MuJoCo's default 640 × 480).
    pub fn new(sim: &Sim, width: u32, height: u32) -> Result<Self, PhysicsError> {
        let gl = gl_lock();
        let mut inner = MjRenderer::builder()
            .width(width)
            .height(height)
            .rgb(true)
            // Room for every geom of the model in the user scene, which carries the culled
            // static geoms into each view.
            .num_visual_user_geom(sim.model().ffi().ngeom as u32)
            .build(sim.model())
            .map_err(render_error)?;
        drop(gl);
        // Group 3 too: robot files whose visual meshes were left out (our Menagerie copies)
        // keep only their collision geoms there, which MuJoCo hides by default.
        inner.opts_mut().geomgroup[3] = 1;
        Ok(Self { inner: std::mem::ManuallyDrop::new(inner), width, height, static_geoms: Vec::new() })
    }

    /// From now on the geoms of `groups` are drawn in a [`Self::view`] only when their bounding
    /// sphere reaches into its frustum. MuJoCo draws every geom of a scene in every view, and with
    /// software rendering a frame's cost is per vertex, not per pixel: a fisheye's five views of a
    /// building paid five times for all of it. Only geoms that never move can be culled: a group
    /// holding any geom not attached to the world body (a robot file's visual geoms may be in
    /// one) is drawn as before.
    pub fn cull_static_groups(&mut self, sim: &mut Sim, groups: &[usize]) -> Result<(), PhysicsError> {
        let model = sim.model();
        let (geom_group, bodies) = (model.geom_group(), model.geom_bodyid());
        let groups: Vec<usize> = groups
            .iter()
            .copied()
            .filter(|&g| (0..geom_group.len()).all(|id| geom_group[id] as usize != g || bodies[id] == 0))
            .collect();
        let saved = self.inner.opts().geomgroup;
        for &g in &groups {
            self.inner.opts_mut().geomgroup[g] = 1;
        }
        self.inner.set_camera(MjvCamera::new_free(sim.model()));
        let synced = {
            let _gl = gl_lock();
            self.inner.sync_data(&mut sim.data).map_err(render_error)
        };
        self.inner.opts_mut().geomgroup = saved;
        synced?;
        let geom_group = sim.model().geom_group();
        let scene = self.inner.scene().ffi();
        // SAFETY: `geoms` holds `ngeom` initialized geoms, written by the scene update above.
        let geoms = unsafe { std::slice::from_raw_parts(scene.geoms, scene.ngeom as usize) };
        self.static_geoms = geoms
            .iter()
            .filter(|g| {
                g.objtype == MjtObj::mjOBJ_GEOM as i32 && groups.contains(&(geom_group[g.objid as usize] as usize))
            })
            .cloned()
            .collect();
        for &g in &groups {
            self.inner.opts_mut().geomgroup[g] = 0;
        }
        Ok(())
    }

    /// An RGB image (rows top to bottom) from a camera that follows `body` at `distance`,
    /// `azimuth` and `elevation` (degrees).
    pub fn chase(
        &mut self,
        sim: &mut Sim,
        body: usize,
        distance: f64,
        azimuth: f64,
        elevation: f64,
    ) -> Result<Vec<u8>, PhysicsError> {
        let mut camera = MjvCamera::new_tracking(body);
        camera.distance = distance;
        camera.azimuth = azimuth;
        camera.elevation = elevation;
        // A chase view sees from anywhere: every culled geom is drawn.
        if !self.static_geoms.is_empty() {
            self.show_static(|_| true)?;
        }
        self.capture(sim, camera)
    }

    /// An RGB image (rows top to bottom) seen from `eye` looking along azimuth and elevation
    /// (degrees; MuJoCo's free camera: forward = (cos e cos a, cos e sin a, sin e), image up =
    /// (−sin e cos a, −sin e sin a, cos e)), with the model's `visual/global/fovy`.
    /// With `facing`, static geoms wholly behind the plane through `eye` normal to it are left
    /// out too (a wide camera sampling only the front half of its side views).
    pub fn view(
        &mut self,
        sim: &mut Sim,
        eye: [f64; 3],
        azimuth: f64,
        elevation: f64,
        facing: Option<[f64; 3]>,
    ) -> Result<Vec<u8>, PhysicsError> {
        let (a, e) = (azimuth.to_radians(), elevation.to_radians());
        let forward = [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()];
        let up = [-e.sin() * a.cos(), -e.sin() * a.sin(), e.cos()];
        if !self.static_geoms.is_empty() {
            let tan_v = (sim.model().vis().global.fovy as f64 / 2.0).to_radians().tan();
            let tan_h = tan_v * self.width as f64 / self.height as f64;
            let facing = facing.map(|v| v.map(|x| x / norm(v)));
            let frustum = Frustum { eye, forward, right: cross(forward, up), up, tan_h, tan_v, facing };
            self.show_static(|g| frustum.reaches(g))?;
        }
        let mut camera = MjvCamera::new_free(sim.model());
        // The camera sits `distance` behind `lookat`: a short distance keeps it at `eye`.
        let distance = 0.05;
        camera.lookat =
            [eye[0] + distance * forward[0], eye[1] + distance * forward[1], eye[2] + distance * forward[2]];
        camera.distance = distance;
        camera.azimuth = azimuth;
        camera.elevation = elevation;
        self.capture(sim, camera)
    }

    /// Puts the static geoms that `shown` keeps into the user scene, which the next render adds
    /// to the scene.
    fn show_static(&mut self, shown: impl Fn(&MjvGeom) -> bool) -> Result<(), PhysicsError> {
        let user = self.inner.user_scene_mut();
        user.clear_geom();
        // SAFETY: the user scene was made with room for every geom of the model, so `ngeom`
        // stays within `maxgeom`; the geoms copied came from a scene of the same model, so their
        // material, texture and object ids index this renderer's context.
        let scene = unsafe { user.ffi_mut() };
        for geom in self.static_geoms.iter().filter(|g| shown(g)) {
            if scene.ngeom >= scene.maxgeom {
                return Err(render_error("the user scene is full"));
            }
            unsafe { scene.geoms.add(scene.ngeom as usize).write(geom.clone()) };
            scene.ngeom += 1;
        }
        Ok(())
    }

    fn capture(&mut self, sim: &mut Sim, camera: MjvCamera) -> Result<Vec<u8>, PhysicsError> {
        self.inner.set_camera(camera);
        let _gl = gl_lock();
        self.inner.sync_data(&mut sim.data).map_err(render_error)?;
        self.inner.render().map_err(render_error)?;
        let rgb = self.inner.rgb_flat().ok_or_else(|| render_error("no RGB buffer"))?;
        Ok(rgb.to_vec())
    }
}

impl Drop for Renderer {
    fn drop(&mut self) {
        let _gl = gl_lock();
        // SAFETY: `inner` is dropped here once and never used again.
        unsafe { std::mem::ManuallyDrop::drop(&mut self.inner) };
    }
}

/// A pinhole view's frustum (without far plane) for culling by bounding sphere.
struct Frustum {
    eye: [f64; 3],
    forward: [f64; 3],
    right: [f64; 3],
    up: [f64; 3],
    /// Tangents of the horizontal and vertical half fields of view.
    tan_h: f64,
    tan_v: f64,
    facing: Option<[f64; 3]>,
}

impl Frustum {
    /// Whether a geom's bounding sphere is not wholly outside; a geom without bound (a plane)
    /// always is.
    fn reaches(&self, geom: &MjvGeom) -> bool {
        let radius = geom.modelrbound as f64;
        if radius <= 0.0 {
            return true;
        }
        let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let c = std::array::from_fn(|i| geom.pos[i] as f64 - self.eye[i]);
        let (z, x, y) = (dot(c, self.forward), dot(c, self.right), dot(c, self.up));
        // Each side plane's signed distance: (z tan − |offset|) / √(1 + tan²).
        let side = |offset: f64, tan: f64| (z * tan - offset.abs()) / (1.0 + tan * tan).sqrt() >= -radius;
        z >= -radius && side(x, self.tan_h) && side(y, self.tan_v) && self.facing.is_none_or(|n| dot(c, n) >= -radius)
    }
}
