//! The building as an MJCF world fragment, which a robot's scene takes in place of the terrain
//! (`Robot::compile(&world_mjcf(..))`).

use std::fmt::Write;

use crate::layout::{AreaKind, Building, Rect, Shape, WALL_HEIGHT};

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
    /// camera's headlight. Each costs software rendering about 3.5 ms of a 15 ms fisheye frame.
    pub ceiling_lights: bool,
}

impl Default for RenderSettings {
    /// All off: MuJoCo's default shadows make software rendering about 20 times slower, and
    /// the lights nearly double a frame (docs/world.md).
    fn default() -> Self {
        Self { shadows: false, antialias: 0, ceiling_lights: false }
    }
}

fn rgba(c: [f32; 3]) -> String {
    format!("{:.3} {:.3} {:.3} 1", c[0], c[1], c[2])
}

pub fn world_mjcf(building: &Building, render: RenderSettings) -> String {
    let (w, d) = (building.config.width, building.config.depth);
    let shadow = if render.shadows { 2048 } else { 0 };
    let mut s = String::new();
    writeln!(
        s,
        r#"  <visual>
    <global fovy="{VIEW_FOVY}" offwidth="640" offheight="480"/>
    <!-- The near plane is this fraction of the model's extent (the building's ~30 m): 1.5 cm,
         so the floor under a low camera is not clipped away. -->
    <quality shadowsize="{shadow}" offsamples="{}"/>
    <map znear="0.0005"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <worldbody>
    <geom name="{PREFIX}floor" type="plane" pos="{} {} 0" size="{} {} 0.05" rgba="0.5 0.5 0.5 1" group="{BUILDING_GROUP}"/>
    <geom name="{PREFIX}ceiling" type="box" pos="{} {} {}" size="{} {} 0.05" rgba="0.92 0.92 0.9 1" contype="0" conaffinity="0" group="{BUILDING_GROUP}"/>"#,
        render.antialias,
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
    for area in &building.areas {
        let [x0, y0, x1, y1] = area.rect;
        writeln!(
            s,
            r#"    <geom name="{PREFIX}floor_{}" type="box" pos="{:.3} {:.3} 0.0005" size="{:.3} {:.3} 0.0005" rgba="{}" contype="0" conaffinity="0" group="{BUILDING_GROUP}"/>"#,
            area.name,
            (x0 + x1) / 2.0,
            (y0 + y1) / 2.0,
            (x1 - x0) / 2.0,
            (y1 - y0) / 2.0,
            rgba(area.floor_rgb)
        )
        .unwrap();
    }
    for solid in &building.solids {
        let [x, y, z] = solid.pos;
        let (kind, size) = match solid.shape {
            Shape::Box([hx, hy, hz]) => ("box", format!("{hx:.3} {hy:.3} {hz:.3}")),
            Shape::Cylinder(r, hz) => ("cylinder", format!("{r:.3} {hz:.3}")),
        };
        // A quaternion rather than Euler angles: the robot's file decides whether angles are in
        // degrees or radians. Walls take the colour of the area they bound where they have one.
        let colour = if solid.is_wall {
            building.area_at(x, y).map(|a| a.wall_rgb).filter(|_| !solid.name.starts_with("outer")).unwrap_or(solid.rgb)
        } else {
            solid.rgb
        };
        writeln!(
            s,
            r#"    <geom name="{PREFIX}{}" type="{kind}" pos="{x:.3} {y:.3} {z:.3}" quat="{:.6} 0 0 {:.6}" size="{size}" rgba="{}" group="{BUILDING_GROUP}"/>"#,
            solid.name,
            (solid.yaw / 2.0).cos(),
            (solid.yaw / 2.0).sin(),
            rgba(colour)
        )
        .unwrap();
    }
    s += "  </worldbody>\n";
    s
}
