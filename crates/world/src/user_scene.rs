//! A user's own scene as a building: an MJCF file of static geometry and a goals file, read into
//! the same `Building` the generated floors are, so that its occupancy grid, map, goal images
//! and episodes come from the same code.

use std::path::Path;

use quadnav_physics::math::{quat_mul, rotate};
use quadnav_physics::{MjtGeom, Model, Sim};
use serde::Serialize;

use crate::layout::{Building, BuildingConfig, Goal, Mesh, Rect, Shape, Solid};
use crate::occupancy::{OccupancyGrid, ROBOT_CLEARANCE_M};
use crate::scene::WorldError;

/// What a user's scene holds besides its obstacles (`Building::solids`).
#[derive(Clone, Debug, Serialize)]
pub struct UserScene {
    /// The MJCF file it was read from.
    pub path: String,
    /// The rectangle [x0, y0, x1, y1] (m) round the floors, the obstacles and the goals.
    pub extent: Rect,
    /// The floor geoms, walked on and rendered as they are.
    pub floors: Vec<Solid>,
    /// The finite floors' footprints; `None` where a plane without bounds floors everything.
    pub floor_rects: Option<Vec<Rect>>,
    /// Geoms that collide with nothing: rendered, no obstacle.
    pub visuals: Vec<Solid>,
}

impl UserScene {
    pub fn on_floor(&self, x: f64, y: f64) -> bool {
        self.floor_rects.as_ref().is_none_or(|rects| rects.iter().any(|r| inside(r, x, y)))
    }
}

fn inside(r: &Rect, x: f64, y: f64) -> bool {
    x >= r[0] && x <= r[2] && y >= r[1] && y <= r[3]
}

/// How far (m) a floor's top may lie from z = 0, where robots stand.
const FLOOR_LEVEL_TOLERANCE_M: f64 = 0.01;
/// Space kept round everything in the scene's extent (m).
const EXTENT_MARGIN_M: f64 = 0.5;
/// The largest extent side (m) a scene may have: its grid has 0.1 m cells.
const MAX_EXTENT_M: f64 = 500.0;

/// The scene's file, as far as its root element goes: MuJoCo reads URDF too, which is no scene.
fn check_mjcf(path: &Path, text: &str) -> Result<(), WorldError> {
    let mut rest = text.trim_start();
    // Past the XML declaration and comments to the root element.
    loop {
        if let Some(after) = rest.strip_prefix("<?") {
            rest = after.split_once("?>").map_or("", |(_, r)| r).trim_start();
        } else if let Some(after) = rest.strip_prefix("<!--") {
            rest = after.split_once("-->").map_or("", |(_, r)| r).trim_start();
        } else {
            break;
        }
    }
    let root_is_mujoco =
        rest.strip_prefix("<mujoco").is_some_and(|r| r.starts_with(|c: char| c == '>' || c.is_whitespace()));
    if root_is_mujoco {
        Ok(())
    } else {
        Err(WorldError::Invalid(format!("{} is not an MJCF file: its root element is not <mujoco>", path.display())))
    }
}

/// A geom of the compiled scene as a solid in world coordinates, or why it cannot be one.
fn solid(model: &quadnav_physics::MjModel, sim: &Sim, g: usize, name: String) -> Result<Solid, String> {
    let size = model.geom_size()[g];
    let kind = model.geom_type()[g] as i32;
    let shape = if kind == MjtGeom::mjGEOM_BOX as i32 {
        Shape::Box(size)
    } else if kind == MjtGeom::mjGEOM_CYLINDER as i32 {
        Shape::Cylinder(size[0], size[1])
    } else if kind == MjtGeom::mjGEOM_SPHERE as i32 {
        Shape::Sphere(size[0])
    } else if kind == MjtGeom::mjGEOM_CAPSULE as i32 {
        Shape::Capsule(size[0], size[1])
    } else if kind == MjtGeom::mjGEOM_ELLIPSOID as i32 {
        Shape::Ellipsoid(size)
    } else if kind == MjtGeom::mjGEOM_PLANE as i32 {
        Shape::Plane([size[0], size[1]])
    } else if kind == MjtGeom::mjGEOM_MESH as i32 {
        let mesh = model.geom_dataid()[g] as usize;
        let (vert, nvert) = (model.mesh_vertadr()[mesh] as usize, model.mesh_vertnum()[mesh] as usize);
        let (face, nface) = (model.mesh_faceadr()[mesh] as usize, model.mesh_facenum()[mesh] as usize);
        Shape::Mesh(Box::new(Mesh {
            vertices: model.mesh_vert()[vert..vert + nvert].to_vec(),
            faces: model.mesh_face()[face..face + nface].to_vec(),
        }))
    } else {
        return Err(format!(
            "geom '{name}' is of a type a scene cannot hold here (boxes, cylinders, spheres, capsules, ellipsoids, meshes and floor planes)"
        ));
    };
    let body = model.geom_bodyid()[g] as usize;
    let material = model.geom_matid()[g];
    let rgba = if material >= 0 { model.mat_rgba()[material as usize] } else { model.geom_rgba()[g] };
    Ok(Solid {
        name,
        shape,
        pos: sim.geom_pos(g),
        yaw: 0.0,
        orientation: Some(quat_mul(sim.body_quat(body), model.geom_quat()[g])),
        rgb: [rgba[0], rgba[1], rgba[2]],
        is_wall: false,
    })
}

impl Building {
    /// The building of a user's scene: `scene` an MJCF file of static geometry with a floor at
    /// z = 0 (a plane facing up, or geoms whose tops are there), `goals` a JSON list of
    /// `{"name": …, "pos": [x, y], "yaw": rad}`. Refuses a scene without a floor or free space,
    /// and goals off the free space or out of reach of the first goal, where starts are drawn.
    pub fn from_scene(scene: &Path, goals: &Path) -> Result<Self, WorldError> {
        let at = |message: String| WorldError::Invalid(format!("{}: {message}", scene.display()));
        let text = std::fs::read_to_string(scene)
            .map_err(|e| WorldError::Io(format!("cannot read {}: {e}", scene.display())))?;
        check_mjcf(scene, &text)?;
        let goals = read_goals(goals)?;
        let model = Model::from_file(scene).map_err(|e| at(e.to_string()))?;
        let raw = model.raw();
        if raw.ffi().njnt > 0 {
            return Err(at(format!("a scene is static geometry, but it has joints ({})", raw.ffi().njnt)));
        }
        let mut sim = Sim::new(&model);
        sim.forward();
        let (mut solids, mut floors, mut visuals) = (Vec::new(), Vec::new(), Vec::new());
        let mut floor_rects = Some(Vec::new());
        for g in 0..raw.ffi().ngeom as usize {
            let name =
                model.name(quadnav_physics::MjtObjBase::mjOBJ_GEOM, g).map_or(format!("geom {g}"), str::to_string);
            let collides = raw.geom_contype()[g] != 0 || raw.geom_conaffinity()[g] != 0;
            let solid = solid(raw, &sim, g, name).map_err(at)?;
            let [x0, y0, _, x1, y1, z1] = solid.bounds();
            if !collides {
                visuals.push(solid);
            } else if let Shape::Plane([hx, hy]) = solid.shape {
                let up = rotate(solid.quat(), [0.0, 0.0, 1.0]);
                if up[2] < 0.999 || solid.pos[2].abs() > FLOOR_LEVEL_TOLERANCE_M {
                    return Err(at(format!(
                        "plane '{}' is not a floor facing up at z = 0, the only plane a scene may hold",
                        solid.name
                    )));
                }
                // Half sizes of zero: a plane without bounds floors everything.
                match floor_rects.as_mut() {
                    Some(rects) if hx > 0.0 && hy > 0.0 => rects.push([x0, y0, x1, y1]),
                    _ => floor_rects = None,
                }
                floors.push(solid);
            } else if z1.abs() <= FLOOR_LEVEL_TOLERANCE_M {
                if let Some(rects) = floor_rects.as_mut() {
                    rects.push([x0, y0, x1, y1]);
                }
                floors.push(solid);
            } else {
                solids.push(solid);
            }
        }
        if floors.is_empty() {
            return Err(at("no floor: a plane facing up at z = 0, or a geom whose top is at z = 0".into()));
        }
        let extent = extent(&floor_rects, &solids, &goals);
        if extent[2] - extent[0] > MAX_EXTENT_M || extent[3] - extent[1] > MAX_EXTENT_M {
            return Err(at(format!("the scene spans more than {MAX_EXTENT_M} m")));
        }
        let building = Building {
            seed: 0,
            config: BuildingConfig { width: extent[2] - extent[0], depth: extent[3] - extent[1], ..Default::default() },
            areas: Vec::new(),
            solids,
            goals,
            openings: Vec::new(),
            scene: Some(UserScene { path: scene.display().to_string(), extent, floors, floor_rects, visuals }),
        };
        building.check_goals().map_err(at)?;
        Ok(building)
    }

    /// Free space exists and every goal stands in it, reachable from the first (the free space
    /// is the evaluation's: the obstacles grown by `ROBOT_CLEARANCE_M`).
    fn check_goals(&self) -> Result<(), String> {
        let free = OccupancyGrid::new(self, 0.1).inflated(ROBOT_CLEARANCE_M);
        if free.occupied.iter().all(|&o| o) {
            return Err(format!(
                "no free space: every place on the floor is within {ROBOT_CLEARANCE_M} m of an obstacle or the floor's edge"
            ));
        }
        for goal in &self.goals {
            if !free.is_free(goal.pos[0], goal.pos[1]) {
                return Err(format!(
                    "goal '{}' at ({}, {}) is not in the free space: off the floor or within {ROBOT_CLEARANCE_M} m of an obstacle",
                    goal.name, goal.pos[0], goal.pos[1]
                ));
            }
        }
        let first = &self.goals[0];
        let distances = free.distances_from(first.pos[0], first.pos[1]);
        for goal in &self.goals[1..] {
            let cell = free.cell(goal.pos[0], goal.pos[1]).expect("a free goal lies on the grid");
            if !distances[cell].is_finite() {
                return Err(format!("goal '{}' cannot be reached from goal '{}'", goal.name, first.name));
            }
        }
        Ok(())
    }
}

/// The goals file: a non-empty JSON list of `{"name": …, "pos": [x, y], "yaw": rad}`.
fn read_goals(path: &Path) -> Result<Vec<Goal>, WorldError> {
    let text =
        std::fs::read_to_string(path).map_err(|e| WorldError::Io(format!("cannot read {}: {e}", path.display())))?;
    let goals: Vec<Goal> = serde_json::from_str(&text).map_err(|e| {
        WorldError::Invalid(format!(
            "{}: not a list of goals [{{\"name\": …, \"pos\": [x, y], \"yaw\": rad}}, …]: {e}",
            path.display()
        ))
    })?;
    if goals.is_empty() {
        return Err(WorldError::Invalid(format!("{}: the list of goals is empty", path.display())));
    }
    Ok(goals)
}

/// Round the finite floors, the obstacles and the goals, with a margin; floors bound it where
/// they are all finite.
fn extent(floor_rects: &Option<Vec<Rect>>, solids: &[Solid], goals: &[Goal]) -> Rect {
    let mut e = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    let mut grow = |r: Rect| e = [e[0].min(r[0]), e[1].min(r[1]), e[2].max(r[2]), e[3].max(r[3])];
    match floor_rects {
        Some(rects) => rects.iter().for_each(|&r| grow(r)),
        None => solids.iter().for_each(|s| grow(s.footprint())),
    }
    goals.iter().for_each(|g| grow([g.pos[0], g.pos[1], g.pos[0], g.pos[1]]));
    [e[0] - EXTENT_MARGIN_M, e[1] - EXTENT_MARGIN_M, e[2] + EXTENT_MARGIN_M, e[3] + EXTENT_MARGIN_M]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_mujoco_root_is_a_scene() {
        let p = Path::new("s.xml");
        assert!(check_mjcf(p, "<?xml version='1.0'?>\n<!-- a scene -->\n<mujoco model='x'>").is_ok());
        assert!(check_mjcf(p, "<mujoco>").is_ok());
        assert!(check_mjcf(p, "<robot name='dog'>").is_err());
        assert!(check_mjcf(p, "<mujocox>").is_err());
        assert!(check_mjcf(p, "plain text").is_err());
    }
}
