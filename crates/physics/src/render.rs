//! Offscreen rendering of a simulation with MuJoCo's renderer (EGL; Mesa's software EGL where
//! there is no GPU, installed by `scripts/setup.sh --render`).

use mujoco_rs::prelude::MjvCamera;
use mujoco_rs::renderer::MjRenderer;

use crate::{PhysicsError, Sim};

pub struct Renderer {
    inner: MjRenderer,
    pub width: u32,
    pub height: u32,
}

fn render_error(e: impl std::fmt::Display) -> PhysicsError {
    PhysicsError::Load(format!("rendering failed: {e} (is an EGL driver installed? run scripts/setup.sh --render)"))
}

impl Renderer {
    /// A renderer for `sim`'s model; width and height at most the model's offscreen buffer
    /// (MuJoCo's default 640 × 480).
    pub fn new(sim: &Sim, width: u32, height: u32) -> Result<Self, PhysicsError> {
        let mut inner =
            MjRenderer::builder().width(width).height(height).rgb(true).build(sim.model()).map_err(render_error)?;
        // Group 3 too: robot files whose visual meshes were left out (our Menagerie copies)
        // keep only their collision geoms there, which MuJoCo hides by default.
        inner.opts_mut().geomgroup[3] = 1;
        Ok(Self { inner, width, height })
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
        self.capture(sim, camera)
    }

    /// An RGB image (rows top to bottom) seen from `eye` looking along azimuth and elevation
    /// (degrees; MuJoCo's free camera: forward = (cos e cos a, cos e sin a, sin e), image up =
    /// (−sin e cos a, −sin e sin a, cos e)), with the model's `visual/global/fovy`.
    pub fn view(
        &mut self,
        sim: &mut Sim,
        eye: [f64; 3],
        azimuth: f64,
        elevation: f64,
    ) -> Result<Vec<u8>, PhysicsError> {
        let (a, e) = (azimuth.to_radians(), elevation.to_radians());
        let forward = [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()];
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

    fn capture(&mut self, sim: &mut Sim, camera: MjvCamera) -> Result<Vec<u8>, PhysicsError> {
        self.inner.set_camera(camera);
        self.inner.sync_data(&mut sim.data).map_err(render_error)?;
        self.inner.render().map_err(render_error)?;
        let rgb = self.inner.rgb_flat().ok_or_else(|| render_error("no RGB buffer"))?;
        Ok(rgb.to_vec())
    }
}
