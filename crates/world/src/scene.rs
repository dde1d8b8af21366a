//! A robot in the building: one MuJoCo model, the robot's camera pose, and what `quadnav world
//! render` writes.

use std::path::Path;

use quadnav_physics::MjtObjBase;
use quadnav_physics::math::heading;
use quadnav_robots::{Robot, RobotError, RobotSim};

use crate::layout::Building;
use crate::map::Map;
use crate::mjcf::{PREFIX, RenderSettings, world_mjcf};
use crate::occupancy::OccupancyGrid;
use crate::sensors::{CameraPose, Fisheye};

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error(transparent)]
    Robot(#[from] RobotError),
    #[error(transparent)]
    Physics(#[from] quadnav_physics::PhysicsError),
    #[error("{0}")]
    Io(String),
    #[error("{0}")]
    Invalid(String),
}

pub struct Scene {
    pub building: Building,
    pub robot: RobotSim,
    camera: CameraMount,
    /// The floor geoms (not obstacles for collision counting).
    pub floor_geoms: Vec<usize>,
}

/// Where a robot's camera sits: its `front_camera` site (at the front of the trunk, so at the
/// robot's own height), or, for a file without one, 0.25 m ahead of the trunk's origin.
#[derive(Clone, Copy, Debug)]
pub struct CameraMount {
    site: Option<usize>,
}

/// Used where the robot's file has no camera site: ahead of the trunk's origin (m).
const CAMERA_OFFSET: f64 = 0.25;

impl CameraMount {
    pub fn new(robot: &Robot, sim: &RobotSim) -> Self {
        let model = sim.sim().model();
        Self { site: robot.camera_site.as_deref().and_then(|name| model.name_to_id(MjtObjBase::mjOBJ_SITE, name)) }
    }

    /// The camera level, facing the trunk's heading.
    pub fn pose(&self, sim: &RobotSim) -> CameraPose {
        let yaw = heading(sim.base_quat());
        let eye = match self.site {
            Some(site) => sim.sim().site_pos(site),
            None => {
                let b = sim.base_pos();
                [b[0] + CAMERA_OFFSET * yaw.cos(), b[1] + CAMERA_OFFSET * yaw.sin(), b[2]]
            }
        };
        CameraPose { eye, yaw }
    }
}

/// The floor geoms of a model compiled with `world_mjcf`.
pub fn floor_geoms(model: &quadnav_physics::MjModel) -> Vec<usize> {
    (0..model.ffi().ngeom as usize)
        .filter(|&g| {
            model.id_to_name(MjtObjBase::mjOBJ_GEOM, g).is_some_and(|n| n.starts_with(&format!("{PREFIX}floor")))
        })
        .collect()
}

impl Scene {
    pub fn new(building: Building, robot: &Robot, render: RenderSettings) -> Result<Self, WorldError> {
        let model = robot.compile(&world_mjcf(&building, render)?)?;
        let floor_geoms = floor_geoms(model.raw());
        let sim = RobotSim::new(robot, &model)?;
        let camera = CameraMount::new(robot, &sim);
        Ok(Self { building, robot: sim, camera, floor_geoms })
    }

    /// Puts the robot standing at `xy` facing `yaw`.
    pub fn place(&mut self, xy: [f64; 2], yaw: f64) {
        self.robot.reset_standing(xy, yaw, 0.0);
    }

    pub fn camera_pose(&self) -> CameraPose {
        self.camera.pose(&self.robot)
    }

    /// What `camera` sees with the robot standing at `xy` facing `yaw`.
    pub fn view(&mut self, camera: &mut Fisheye, xy: [f64; 2], yaw: f64) -> Result<image::RgbImage, WorldError> {
        self.place(xy, yaw);
        let pose = self.camera_pose();
        Ok(camera.render(self.robot.sim_mut(), pose)?)
    }
}

/// `map.png` (with the shortest routes from the reception to the other goals),
/// `goal_<i>.png` (the fisheye image at each goal, as the robot sees it), `goals.png` (all of
/// them in a row, three times the size) and `goals.json` in `dir`.
pub fn render_goals(building: &Building, robot: &Robot, dir: &Path) -> Result<(), WorldError> {
    let io = |e: &dyn std::fmt::Display| WorldError::Io(format!("{}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(|e| io(&e))?;
    let grid = OccupancyGrid::new(building, 0.1);
    let mut map = Map::new(building, &grid);
    // The shortest routes from the reception to the other goals, for a body of 0.3 m radius.
    let clearance = grid.inflated(0.3);
    for (i, goal) in building.goals.iter().enumerate().skip(1) {
        if let Some(path) = clearance.path(building.goals[0].pos, goal.pos) {
            map.draw_path(&path, i);
        }
    }
    map.image.save(dir.join("map.png")).map_err(|e| io(&e))?;
    let mut scene = Scene::new(building.clone(), robot, RenderSettings::default())?;
    let mut camera = Fisheye::paper(scene.robot.sim())?;
    let mut images = Vec::new();
    for (i, goal) in building.goals.iter().enumerate() {
        let image = scene.view(&mut camera, goal.pos, goal.yaw)?;
        image.save(dir.join(format!("goal_{i}.png"))).map_err(|e| io(&e))?;
        images.push(image);
    }
    let (w, h) = (camera.size as u32, camera.size as u32);
    let mut row = image::RgbImage::new(w * images.len() as u32, h);
    for (i, image) in images.iter().enumerate() {
        image::imageops::replace(&mut row, image, i64::from(w) * i as i64, 0);
    }
    let row = image::imageops::resize(&row, row.width() * 3, h * 3, image::imageops::FilterType::Nearest);
    row.save(dir.join("goals.png")).map_err(|e| io(&e))?;
    let goals = match &building.scene {
        Some(scene) => serde_json::json!({
            "scene": scene.path,
            "extent_m": scene.extent,
            "goals": building.goals,
        }),
        None => serde_json::json!({
            "seed": building.seed,
            "family": building.config.family,
            "views": building.config.views,
            "size_m": [building.config.width, building.config.depth],
            "rooms": building.rooms(),
            "goals": building.goals,
        }),
    };
    std::fs::write(dir.join("goals.json"), serde_json::to_string_pretty(&goals).expect("JSON")).map_err(|e| io(&e))?;
    Ok(())
}
