//! The building as an MJCF world fragment, which a robot's scene takes in place of the terrain
//! (`Robot::compile(&world_mjcf(..))`).

use std::fmt::Write;

use crate::decor::{Decor, Views, decorate};
use crate::layout::{AreaKind, Building, Mesh, Rect, Shape, Solid, WALL_HEIGHT};
use crate::scene::WorldError;

/// MuJoCo's geom group of every building geom: visible by default and the only group the depth
/// scan sees (robot geoms are in groups 0 and 3).
pub const BUILDING_GROUP: usize = 2;
/// Every building geom's name starts with this.
pub const PREFIX: &str = "building_";
/// The free camera's vertical field of view, which the fisheye's pinhole views need (°).
pub const VIEW_FOVY: f64 = 90.0;

#[derive(Clone, Copy, Debug)]
pub struct RenderSettings {
    pub shadows: bool,
    /// Multisample anti-aliasing samples (0 = off).
    pub antialias: u32,
    /// Three ceiling spot lights over the lobby and the largest corridor or hall, besides the
    /// camera's headlight.
    pub ceiling_lights: bool,
}

impl Default for RenderSettings {
    /// All off: MuJoCo's default shadows make software rendering about 20 times slower
    /// (docs/world.md).
    fn default() -> Self {
        Self { shadows: false, antialias: 0, ceiling_lights: false }
    }
}

pub(crate) fn rgba(c: [f32; 3]) -> String {
    format!("{:.3} {:.3} {:.3} 1", c[0], c[1], c[2])
}

/// The building as an MJCF fragment; for rich views its textures are written into the texture
/// cache first (the one thing that can fail).
pub fn world_mjcf(building: &Building, render: RenderSettings) -> Result<String, WorldError> {
    let (w, d) = (building.config.width, building.config.depth);
    let decor = match (building.config.views, &building.scene) {
        (Views::Rich, None) => Some(decorate(building, &wall_colours(building)).map_err(WorldError::Io)?),
        _ => None,
    };
    let shadow = if render.shadows { 2048 } else { 0 };
    let headlight = decor.as_ref().map_or(([0.5; 3], [0.5; 3]), |d| d.headlight);
    let colour = |c: [f32; 3]| c.map(|v| ((v * 1000.0).round() / 1000.0).to_string()).join(" ");
    let mut s = String::new();
    writeln!(
        s,
        r#"  <visual>
    <global fovy="{VIEW_FOVY}" offwidth="640" offheight="480"/>
    <!-- Coarse tessellation: with software rendering a frame's cost is the vertices drawn,
         and at 48-pixel faces 8 slices of a cylinder look as round as MuJoCo's default 28. -->
    <quality shadowsize="{shadow}" offsamples="{}" numslices="8" numstacks="4" numquads="1"/>
    <!-- The near plane is this fraction of the model's extent (the building's ~30 m): 1.5 cm,
         so the floor under a low camera is not clipped away. -->
    <map znear="0.0005"/>
    <headlight ambient="{}" diffuse="{}" specular="0 0 0"/>
  </visual>
  <worldbody>"#,
        render.antialias,
        colour(headlight.0),
        colour(headlight.1),
    )
    .unwrap();
    if building.scene.is_some() {
        // A user's scene brings its own floor; meshes are assets of their own.
        let geoms: Vec<(String, &Solid, bool)> = scene_geoms(building).collect();
        for (name, solid, collides) in &geoms {
            write_geom(&mut s, name, solid, &rgba_attribute(solid.rgb), *collides);
        }
        s += "  </worldbody>\n";
        let meshes: Vec<String> = geoms
            .iter()
            .filter_map(|(name, solid, _)| match &solid.shape {
                Shape::Mesh(mesh) => Some(mesh_asset(name, mesh)),
                _ => None,
            })
            .collect();
        if !meshes.is_empty() {
            s += &format!("  <asset>\n{}  </asset>\n", meshes.concat());
        }
        return Ok(s);
    }
    generated_floor(&mut s, building, render, decor.as_ref(), w, d);
    for solid in &building.solids {
        let colour = wall_colour(building, solid);
        let look = match decor.as_ref().and_then(|d| d.wall_material(colour)).filter(|_| solid.is_wall) {
            Some(material) => format!(r#"material="{material}""#),
            None => rgba_attribute(colour),
        };
        write_geom(&mut s, &format!("{PREFIX}{}", solid.name), solid, &look, true);
    }
    if let Some(decor) = &decor {
        s += &decor.worldbody;
    }
    s += "  </worldbody>\n";
    if let Some(decor) = &decor {
        s += &format!("  <asset>\n{}  </asset>\n  <custom>\n{}  </custom>\n", decor.assets, decor.custom);
    }
    Ok(s)
}

/// A solid's colour: walls take the colour of the area they bound where they have one.
fn wall_colour(building: &Building, solid: &Solid) -> [f32; 3] {
    let [x, y, _] = solid.pos;
    if solid.is_wall {
        building.area_at(x, y).map(|a| a.wall_rgb).filter(|_| !solid.name.starts_with("outer")).unwrap_or(solid.rgb)
    } else {
        solid.rgb
    }
}

/// The distinct colours of a building's walls, in the order they first appear.
fn wall_colours(building: &Building) -> Vec<[f32; 3]> {
    let mut colours: Vec<[f32; 3]> = Vec::new();
    for solid in building.solids.iter().filter(|s| s.is_wall) {
        let c = wall_colour(building, solid);
        if !colours.contains(&c) {
            colours.push(c);
        }
    }
    colours
}

fn rgba_attribute(c: [f32; 3]) -> String {
    format!(r#"rgba="{}""#, rgba(c))
}

/// A user's scene's geoms with their names and whether they collide: the floors (named so that
/// `scene::floor_geoms` finds them), the geoms that collide with nothing, the obstacles.
fn scene_geoms(building: &Building) -> impl Iterator<Item = (String, &Solid, bool)> {
    let scene = building.scene.as_ref();
    let floors = scene
        .into_iter()
        .flat_map(|s| s.floors.iter().enumerate().map(|(i, f)| (format!("{PREFIX}floor_{i}"), f, true)));
    let visuals = scene
        .into_iter()
        .flat_map(|s| s.visuals.iter().enumerate().map(|(i, v)| (format!("{PREFIX}visual_{i}"), v, false)));
    let solids = building.solids.iter().enumerate().map(|(i, solid)| (format!("{PREFIX}solid_{i}"), solid, true));
    floors.chain(visuals).chain(solids)
}

/// A mesh asset named after the geom that uses it, its vertices and faces written out.
fn mesh_asset(geom: &str, mesh: &Mesh) -> String {
    let vertices: Vec<String> = mesh.vertices.iter().map(|v| format!("{:.5} {:.5} {:.5}", v[0], v[1], v[2])).collect();
    let faces: Vec<String> = mesh.faces.iter().map(|f| format!("{} {} {}", f[0], f[1], f[2])).collect();
    format!("    <mesh name=\"{geom}_mesh\" vertex=\"{}\" face=\"{}\"/>\n", vertices.join(" "), faces.join(" "))
}

/// One geom for `solid`. A quaternion rather than Euler angles: the robot's file decides whether
/// angles are in degrees or radians.
fn write_geom(s: &mut String, name: &str, solid: &Solid, look: &str, collides: bool) {
    let [x, y, z] = solid.pos;
    let (kind, size) = match &solid.shape {
        Shape::Box([hx, hy, hz]) => ("box", format!("{hx:.3} {hy:.3} {hz:.3}")),
        Shape::Cylinder(r, hz) => ("cylinder", format!("{r:.3} {hz:.3}")),
        Shape::Sphere(r) => ("sphere", format!("{r:.3}")),
        Shape::Capsule(r, hz) => ("capsule", format!("{r:.3} {hz:.3}")),
        Shape::Ellipsoid([a, b, c]) => ("ellipsoid", format!("{a:.3} {b:.3} {c:.3}")),
        // Half sizes of zero: without bounds.
        Shape::Plane([hx, hy]) => ("plane", format!("{hx:.3} {hy:.3} 5")),
        Shape::Mesh(_) => ("mesh", String::new()),
    };
    let size = match &solid.shape {
        Shape::Mesh(_) => format!(r#"mesh="{name}_mesh""#),
        _ => format!(r#"size="{size}""#),
    };
    let quat = match solid.orientation {
        None => format!("{:.6} 0 0 {:.6}", (solid.yaw / 2.0).cos(), (solid.yaw / 2.0).sin()),
        Some(q) => format!("{:.6} {:.6} {:.6} {:.6}", q[0], q[1], q[2], q[3]),
    };
    let contact = if collides { "" } else { r#" contype="0" conaffinity="0""# };
    writeln!(
        s,
        r#"    <geom name="{name}" type="{kind}" pos="{x:.3} {y:.3} {z:.3}" quat="{quat}" {size} {look}{contact} group="{BUILDING_GROUP}"/>"#
    )
    .unwrap();
}

/// A generated building's floor (a collision plane under each area's colour), ceiling and
/// ceiling lights. The plane's third size sets the grid MuJoCo draws it as (cells of twice
/// it): 5 m rather than a fine grid, whose 40,000 quads per view (MuJoCo's cap) were most of a
/// fisheye frame's cost. The area floor layers cover the plane; lighting is per vertex, so the
/// coarse cells shade spot lights coarsely, and the headlight and directional lights evenly.
fn generated_floor(s: &mut String, building: &Building, render: RenderSettings, decor: Option<&Decor>, w: f64, d: f64) {
    writeln!(
        s,
        r#"    <geom name="{PREFIX}floor" type="plane" pos="{} {} 0" size="{} {} 5" rgba="0.5 0.5 0.5 1" group="{BUILDING_GROUP}"/>
    <geom name="{PREFIX}ceiling" type="box" pos="{} {} {}" size="{} {} 0.05" rgba="0.92 0.92 0.9 1" contype="0" conaffinity="0" group="{BUILDING_GROUP}"/>"#,
        w / 2.0,
        d / 2.0,
        w / 2.0 + 1.0,
        d / 2.0 + 1.0,
        w / 2.0,
        d / 2.0,
        WALL_HEIGHT + 0.05,
        w / 2.0 + 0.5,
        d / 2.0 + 0.5
    )
    .unwrap();
    // Ceiling lights over the lobby and along the largest corridor or hall, pointing down.
    let lobby = building.areas[0].rect;
    let size = |r: &Rect| (r[2] - r[0]) * (r[3] - r[1]);
    let corridor = building.areas[1..]
        .iter()
        .filter(|a| a.kind != AreaKind::Room)
        .map(|a| a.rect)
        .max_by(|a, b| size(a).total_cmp(&size(b)))
        .unwrap_or(lobby);
    let along = |share: f64| {
        let [x0, y0, x1, y1] = corridor;
        if x1 - x0 >= y1 - y0 {
            [x0 + (x1 - x0) * share, (y0 + y1) / 2.0]
        } else {
            [(x0 + x1) / 2.0, y0 + (y1 - y0) * share]
        }
    };
    let lights = [[(lobby[0] + lobby[2]) / 2.0, (lobby[1] + lobby[3]) / 2.0], along(0.25), along(0.75)];
    for (i, [x, y]) in lights.iter().enumerate().filter(|_| render.ceiling_lights) {
        writeln!(s, r#"    <light name="{PREFIX}light_{i}" pos="{x:.2} {y:.2} {:.2}" dir="0 0 -1" diffuse="0.35 0.35 0.33" attenuation="1 0.02 0" cutoff="80" castshadow="{}"/>"#, WALL_HEIGHT - 0.1, render.shadows).unwrap();
    }
    // Each area's floor colour as a thin visual layer over the collision plane.
    for (i, area) in building.areas.iter().enumerate() {
        let [x0, y0, x1, y1] = area.rect;
        let look = match decor {
            Some(decor) => format!(r#"material="{}""#, decor.floor_material[i]),
            None => rgba_attribute(area.floor_rgb),
        };
        writeln!(
            s,
            r#"    <geom name="{PREFIX}floor_{}" type="box" pos="{:.3} {:.3} 0.0005" size="{:.3} {:.3} 0.0005" {look} contype="0" conaffinity="0" group="{BUILDING_GROUP}"/>"#,
            area.name,
            (x0 + x1) / 2.0,
            (y0 + y1) / 2.0,
            (x1 - x0) / 2.0,
            (y1 - y0) / 2.0,
        )
        .unwrap();
    }
}
