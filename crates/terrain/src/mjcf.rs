//! The MJCF world that holds a tile: a heightfield geom named [`TERRAIN`] whose elevations are
//! written into the compiled model (see `quadnav_physics::Sim::set_hfield`), so that a robot
//! moves to another tile without recompiling, and a flat frame around it at height 0 for robots
//! that walk off the tile.
//!
//! The heightfield spans a fixed [-[`HEIGHT_RANGE`], +[`HEIGHT_RANGE`]] m for every tile:
//! MuJoCo sizes its collision bounds at compile time, and a vertical extent changed later is
//! not seen by collisions (measured: a ball came to rest at the compiled extent, 1 m, over a
//! 2.33 m stair top).

use crate::tile::{SAMPLES, TILE_SIZE, Tile};

/// Name of the heightfield asset and of the geom that carries it.
pub const TERRAIN: &str = "terrain";

/// Heights a tile may take, ± metres (the evaluation stairs reach 2.6 m).
pub const HEIGHT_RANGE: f64 = 3.0;

/// MJCF sections (asset, worldbody) for a tile world, to append to a robot's document.
pub fn world() -> String {
    let half = TILE_SIZE / 2.0;
    let frame = 50.0;
    let (base, extent) = (-HEIGHT_RANGE, 2.0 * HEIGHT_RANGE);
    let mut s = format!(
        r#"
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <hfield name="{TERRAIN}" nrow="{SAMPLES}" ncol="{SAMPLES}" size="{half} {half} {extent} 0.1"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.95 0.97 1" width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.56 0.62 0.56" rgb2="0.46 0.52 0.46" width="64" height="64"/>
    <material name="ground" texture="grid" texrepeat="8 8" texuniform="true"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="{TERRAIN}" type="hfield" hfield="{TERRAIN}" pos="0 0 {base}" material="ground"/>
"#
    );
    // Four slabs around the tile with their tops at z = 0 (a millimetre lower, so that the
    // renderer does not flicker between them and the tile's border).
    let (c, w) = (half + frame / 2.0, frame / 2.0);
    for (i, (x, y, sx, sy)) in
        [(c, 0.0, w, half + frame), (-c, 0.0, w, half + frame), (0.0, c, half, w), (0.0, -c, half, w)]
            .into_iter()
            .enumerate()
    {
        s += &format!(
            "    <geom name=\"frame_{i}\" type=\"box\" pos=\"{x} {y} -0.501\" size=\"{sx} {sy} 0.5\" material=\"ground\"/>\n"
        );
    }
    s += "  </worldbody>";
    s
}

/// A tile's heights as the heightfield's normalized elevations.
pub fn elevations(tile: &Tile) -> Vec<f32> {
    tile.heights
        .iter()
        .map(|h| ((h.clamp(-HEIGHT_RANGE, HEIGHT_RANGE) + HEIGHT_RANGE) / (2.0 * HEIGHT_RANGE)) as f32)
        .collect()
}
