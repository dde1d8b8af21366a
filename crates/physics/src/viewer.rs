//! MuJoCo's interactive viewer (mujoco-rs's, a winit window with OpenGL), showing a simulation
//! as it runs.

use mujoco_rs::viewer::MjViewer;

use crate::{PhysicsError, Sim};

pub struct Viewer {
    inner: MjViewer,
}

fn viewer_error(e: impl std::fmt::Display) -> PhysicsError {
    PhysicsError::Load(format!("the viewer failed: {}", crate::one_line(&e.to_string())))
}

impl Viewer {
    /// Opens a window on `sim`'s model; refuses at once where there is no display to open it on
    /// (winit would panic there).
    pub fn open(sim: &Sim) -> Result<Self, PhysicsError> {
        let display = ["DISPLAY", "WAYLAND_DISPLAY"].iter().any(|v| std::env::var_os(v).is_some_and(|d| !d.is_empty()));
        if !display {
            return Err(PhysicsError::Load(
                "the viewer needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set); write a video instead".into(),
            ));
        }
        let inner = MjViewer::builder().build_passive(sim.model()).map_err(viewer_error)?;
        Ok(Self { inner })
    }

    /// Shows `sim`'s current state; false once the window was closed.
    pub fn show(&mut self, sim: &mut Sim) -> Result<bool, PhysicsError> {
        if !self.inner.running() {
            return Ok(false);
        }
        self.inner.sync_data(&mut sim.data);
        self.inner.render().map_err(viewer_error)?;
        Ok(self.inner.running())
    }
}
