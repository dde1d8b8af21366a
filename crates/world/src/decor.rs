//! Richer views of a generated building (`Views::Rich`): textures the project draws (floors of
//! tiles, carpet, wood or linoleum; walls with a band and a skirting board), door frames,
//! room-number signs beside doorways, posters, lighting drawn per building, and camera noise.
//!
//! Everything here is visual: geoms in [`DECOR_GROUP`] that collide with nothing and that the
//! depth scan does not see, and materials on the building's own floor layers and walls. The plan,
//! its grid and its goals are those of the plain building, seed for seed. The draws come from a
//! random stream of their own, so the plan's stream is untouched.

use std::fmt::Write;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicUsize, Ordering};

use image::{Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::layout::{AreaKind, Building, DOOR_WIDTH, WALL_HEIGHT, WALL_THICKNESS, overlaps};
use crate::mjcf::rgba;

/// How a building looks: flat colours, or the richer views of this module (what the shipped
/// planner was trained on and the commands' default). `Plain` stays the library's default: it
/// is the cheaper to draw, and most tests need no textures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Views {
    #[default]
    Plain,
    Rich,
}

impl Views {
    pub fn name(self) -> &'static str {
        match self {
            Views::Plain => "plain",
            Views::Rich => "rich",
        }
    }
}

impl std::fmt::Display for Views {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Views {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [Views::Plain, Views::Rich]
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| format!("unknown views '{s}' (one of: plain, rich)"))
    }
}

/// MuJoCo's geom group of the decorations: visible, but not group 2, which the depth scan sees
/// (a sign or a door frame is no obstacle).
pub const DECOR_GROUP: usize = 1;

/// The model's custom numeric the fisheye reads its noise from: the standard deviation of the
/// per-pixel noise and the half range of the per-frame gain, both as fractions of full scale.
pub const CAMERA_NOISE: &str = "quadnav_camera_noise";

/// What `world_mjcf` adds for rich views.
pub struct Decor {
    /// `<texture>` and `<material>` elements.
    pub assets: String,
    /// Geoms and lights.
    pub worldbody: String,
    /// `<custom>` elements (the camera noise).
    pub custom: String,
    /// The headlight's ambient and diffuse colour.
    pub headlight: ([f32; 3], [f32; 3]),
    /// Each area's floor material and each wall colour's material, by index into
    /// `building.areas` and by the wall's colour.
    pub floor_material: Vec<String>,
    wall_materials: Vec<([f32; 3], String)>,
}

impl Decor {
    /// The material of a wall of colour `rgb`.
    pub fn wall_material(&self, rgb: [f32; 3]) -> Option<&str> {
        self.wall_materials.iter().find(|(c, _)| *c == rgb).map(|(_, m)| m.as_str())
    }
}

/// A seed for the decorations' own random stream.
const DECOR_STREAM: u64 = 0x0dec_0a7e;

const TEXTURE_SIZE: u32 = 64;

#[derive(Clone, Copy)]
enum FloorKind {
    Tiles,
    Carpet,
    Wood,
    Linoleum,
}

pub fn decorate(building: &Building, wall_colours: &[[f32; 3]]) -> Result<Decor, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(building.seed ^ DECOR_STREAM);
    let mut assets = String::new();
    let mut worldbody = String::new();
    let prefix = crate::mjcf::PREFIX;

    // Floors: a texture per kind, a material per area tinted with its colour.
    let kinds = [FloorKind::Tiles, FloorKind::Carpet, FloorKind::Wood, FloorKind::Linoleum];
    for (k, kind) in kinds.iter().enumerate() {
        let file = cached_png(&floor_texture(*kind, &mut rng))?;
        writeln!(assets, r#"    <texture name="{prefix}floor_tex_{k}" type="2d" file="{file}"/>"#).unwrap();
    }
    let mut floor_material = Vec::new();
    for (i, area) in building.areas.iter().enumerate() {
        // Open areas mostly tiles or linoleum, rooms any kind.
        let k = match area.kind {
            AreaKind::Room => rng.random_range(0..4),
            _ => [0, 3][rng.random_range(0..2)],
        };
        // Tiled at a scale drawn per area.
        let repeat = 1.0 / rng.random_range(1.0..1.6);
        let name = format!("{prefix}floor_mat_{i}");
        writeln!(
            assets,
            r#"    <material name="{name}" texture="{prefix}floor_tex_{k}" texuniform="true" texrepeat="{repeat:.3} {repeat:.3}" rgba="{}"/>"#,
            rgba(area.floor_rgb)
        )
        .unwrap();
        floor_material.push(name);
    }

    // Walls: one band texture per building, a material per wall colour.
    let file = cached_png(&wall_texture(&mut rng))?;
    writeln!(assets, r#"    <texture name="{prefix}wall_tex" type="2d" file="{file}"/>"#).unwrap();
    let mut wall_materials = Vec::new();
    for (i, &rgb) in wall_colours.iter().enumerate() {
        let name = format!("{prefix}wall_mat_{i}");
        writeln!(assets, r#"    <material name="{name}" texture="{prefix}wall_tex" rgba="{}"/>"#, rgba(rgb)).unwrap();
        wall_materials.push((rgb, name));
    }

    // Door frames and a numbered sign beside each doorway, on the side away from its room.
    let frame_rgb = [rng.random_range(0.15..0.45), rng.random_range(0.12..0.35), rng.random_range(0.08..0.3)];
    let rooms: Vec<usize> = (0..building.areas.len()).filter(|&i| building.areas[i].kind == AreaKind::Room).collect();
    let floor_number = rng.random_range(1..5);
    let mut signs = 0;
    let walls: Vec<[f64; 4]> = building.solids.iter().filter(|s| s.is_wall).map(|s| s.footprint()).collect();
    for (d, door) in building.openings.iter().filter(|o| is_doorway(o)).enumerate() {
        let along_x = door[2] - door[0] > door[3] - door[1];
        let centre = [(door[0] + door[2]) / 2.0, (door[1] + door[3]) / 2.0];
        let (along, normal) = if along_x { ([1.0, 0.0], [0.0, 1.0]) } else { ([0.0, 1.0], [1.0, 0.0]) };
        let half_door = if along_x { door[2] - door[0] } else { door[3] - door[1] } / 2.0;
        let jamb = if along_x { [0.04, WALL_THICKNESS / 2.0 + 0.03] } else { [WALL_THICKNESS / 2.0 + 0.03, 0.04] };
        for side in [-1.0, 1.0] {
            let x = centre[0] + side * (half_door + 0.02) * along[0];
            let y = centre[1] + side * (half_door + 0.02) * along[1];
            decor_box(
                &mut worldbody,
                &format!("jamb_{d}_{side}"),
                [x, y, WALL_HEIGHT / 2.0],
                [jamb[0], jamb[1], WALL_HEIGHT / 2.0],
                frame_rgb,
                None,
            );
        }
        let side_of = |s: f64| building.area_at(centre[0] + s * 0.6 * normal[0], centre[1] + s * 0.6 * normal[1]);
        // The room's sign goes on the other side: a corridor's or a hall's, or, between two
        // rooms, the first one's.
        let is_room = |a: Option<&crate::layout::Area>| a.is_some_and(|a| a.kind == AreaKind::Room);
        let (a, b) = (side_of(-1.0), side_of(1.0));
        let (outside, room) = match (is_room(a), is_room(b)) {
            (true, false) => (1.0, a),
            (_, true) => (-1.0, b),
            (false, false) => continue,
        };
        let Some(index) = room.and_then(|room| rooms.iter().position(|&r| std::ptr::eq(&building.areas[r], room)))
        else {
            continue;
        };
        let number = format!("{floor_number}{:02}", index + 1);
        // Beside the doorway on whichever side along the wall has room for it (a wall meeting
        // this one can stand close to a doorway).
        let depth = WALL_THICKNESS / 2.0 + 0.012;
        let half = if along_x { [0.16, 0.01, 0.1] } else { [0.01, 0.16, 0.1] };
        let at = |side: f64| {
            let offset = side * (half_door + 0.35);
            [
                centre[0] + offset * along[0] + outside * depth * normal[0],
                centre[1] + offset * along[1] + outside * depth * normal[1],
                1.5,
            ]
        };
        let clear = |p: &[f64; 3]| {
            let sign = [p[0] - half[0], p[1] - half[1], p[0] + half[0], p[1] + half[1]];
            walls.iter().all(|w| !overlaps(sign, *w, 0.0))
        };
        let Some(pos) = [1.0, -1.0].map(at).into_iter().find(clear) else { continue };
        let file = cached_png(&sign_texture(&number, &mut rng))?;
        writeln!(assets, r#"    <texture name="{prefix}sign_tex_{signs}" type="2d" file="{file}"/>"#).unwrap();
        writeln!(assets, r#"    <material name="{prefix}sign_mat_{signs}" texture="{prefix}sign_tex_{signs}"/>"#)
            .unwrap();
        decor_box(
            &mut worldbody,
            &format!("sign_{signs}"),
            pos,
            half,
            [1.0; 3],
            Some(&format!("{prefix}sign_mat_{signs}")),
        );
        signs += 1;
    }

    // Posters on about a third of the inner walls long enough for one.
    let posters = 6;
    for p in 0..posters {
        let file = cached_png(&poster_texture(&mut rng))?;
        writeln!(assets, r#"    <texture name="{prefix}poster_tex_{p}" type="2d" file="{file}"/>"#).unwrap();
        writeln!(assets, r#"    <material name="{prefix}poster_mat_{p}" texture="{prefix}poster_tex_{p}"/>"#).unwrap();
    }
    let mut count = 0;
    for wall in building.solids.iter().filter(|s| s.is_wall && !s.name.starts_with("outer")) {
        let [x0, y0, x1, y1] = wall.footprint();
        let along_x = x1 - x0 > y1 - y0;
        let length = if along_x { x1 - x0 } else { y1 - y0 };
        // Its centre 1 m or more from the wall's ends, its edge 0.65 m: clear of door frames and
        // of the signs, which end within 0.51 m of a doorway.
        if length < 2.5 || !rng.random_bool(0.35) {
            continue;
        }
        let t = rng.random_range(1.0..length - 1.0);
        let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let depth = WALL_THICKNESS / 2.0 + 0.01;
        let (x, y) =
            if along_x { (x0 + t, (y0 + y1) / 2.0 + side * depth) } else { ((x0 + x1) / 2.0 + side * depth, y0 + t) };
        let front = if along_x { (x, y + side * 0.3) } else { (x + side * 0.3, y) };
        if building.area_at(front.0, front.1).is_none() {
            continue;
        }
        let (w, h) = (rng.random_range(0.2..0.35), rng.random_range(0.3..0.45));
        let half = if along_x { [w, 0.008, h] } else { [0.008, w, h] };
        let material = format!("{prefix}poster_mat_{}", rng.random_range(0..posters));
        decor_box(&mut worldbody, &format!("poster_{count}"), [x, y, 1.45], half, [1.0; 3], Some(&material));
        count += 1;
    }

    // Lighting fixed in the building, not in the camera: the headlight gives ambient light only
    // (its diffuse part follows each of the fisheye's five views and would show their borders),
    // and two directional lights, one from above at an angle in any azimuth and a weaker fill
    // from the other side, give the shading; strengths and tints drawn per building.
    let tint = |rng: &mut ChaCha8Rng, v: f32| -> [f32; 3] {
        let warm: f32 = rng.random_range(-0.08..0.08);
        [(v * (1.0 + warm)).clamp(0.0, 1.0), v, (v * (1.0 - warm)).clamp(0.0, 1.0)]
    };
    let ambient = rng.random_range(0.45..0.65);
    let headlight = (tint(&mut rng, ambient), [0.0; 3]);
    let (azimuth, tilt) = (rng.random_range(0.0..std::f64::consts::TAU), rng.random_range(0.35..1.05f64));
    let strengths = [rng.random_range(0.25..0.45), rng.random_range(0.08..0.18)];
    for (i, strength) in strengths.into_iter().enumerate() {
        let a = azimuth + std::f64::consts::PI * i as f64;
        let dir = [a.cos() * tilt.sin(), a.sin() * tilt.sin(), -tilt.cos()];
        let c = tint(&mut rng, strength);
        writeln!(
            worldbody,
            r#"    <light name="{prefix}daylight_{i}" directional="true" castshadow="false" pos="0 0 {WALL_HEIGHT}" dir="{:.3} {:.3} {:.3}" diffuse="{:.3} {:.3} {:.3}" specular="0 0 0"/>"#,
            dir[0], dir[1], dir[2], c[0], c[1], c[2]
        )
        .unwrap();
    }

    let noise = rng.random_range(0.01..0.025);
    let gain = rng.random_range(0.02..0.06);
    let custom = format!("    <numeric name=\"{CAMERA_NOISE}\" data=\"{noise:.4} {gain:.4}\"/>\n");
    Ok(Decor { assets, worldbody, custom, headlight, floor_material, wall_materials })
}

/// An opening that is a doorway (a wall's gap one door wide), not the open join of two areas.
fn is_doorway(opening: &[f64; 4]) -> bool {
    let length = (opening[2] - opening[0]).max(opening[3] - opening[1]);
    length <= DOOR_WIDTH + 0.3
}

fn decor_box(s: &mut String, name: &str, pos: [f64; 3], half: [f64; 3], rgb: [f32; 3], material: Option<&str>) {
    let look = match material {
        Some(m) => format!(r#"material="{m}""#),
        None => format!(r#"rgba="{}""#, rgba(rgb)),
    };
    writeln!(
        s,
        r#"    <geom name="{}decor_{name}" type="box" pos="{:.3} {:.3} {:.3}" size="{:.3} {:.3} {:.3}" {look} contype="0" conaffinity="0" group="{DECOR_GROUP}"/>"#,
        crate::mjcf::PREFIX, pos[0], pos[1], pos[2], half[0], half[1], half[2]
    )
    .unwrap();
}

/// Writes an image once into the texture cache (named by its content) and returns its path.
/// MuJoCo reads textures from files only; the cache keeps every process's copy the same file.
fn cached_png(image: &RgbImage) -> Result<String, String> {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for b in image.as_raw().iter().chain(&image.width().to_le_bytes()) {
        hash = (hash ^ u64::from(*b)).wrapping_mul(0x100_0000_01b3);
    }
    let dir = texture_dir();
    // The path goes into an MJCF attribute as it is.
    if dir.to_string_lossy().contains(['"', '<', '>', '&']) {
        return Err(format!("the texture folder {} has a character MJCF cannot quote (\" < > &)", dir.display()));
    }
    let path = dir.join(format!("{hash:016x}.png"));
    if !path.exists() {
        let fail = |e: &dyn std::fmt::Display| format!("cannot write a texture into {}: {e}", dir.display());
        std::fs::create_dir_all(&dir).map_err(|e| fail(&e))?;
        // Written under a name of this writer's own (process and call) and renamed, so a reader
        // never sees half a file, also while threads of one process write the same texture.
        static WRITES: AtomicUsize = AtomicUsize::new(0);
        let write = WRITES.fetch_add(1, Ordering::Relaxed);
        let partial = dir.join(format!("{hash:016x}.{}.{write}.partial", std::process::id()));
        image.save_with_format(&partial, image::ImageFormat::Png).map_err(|e| fail(&e))?;
        std::fs::rename(&partial, &path).map_err(|e| fail(&e))?;
    }
    Ok(path.display().to_string())
}

/// Where textures are cached: `QUADNAV_TEXTURES`, or a folder in the system's temporary one.
fn texture_dir() -> PathBuf {
    std::env::var_os("QUADNAV_TEXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("quadnav-textures"))
}

fn grey(v: f32) -> Rgb<u8> {
    let b = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    Rgb([b, b, b])
}

/// A floor texture in greys (the material's colour tints it); one image is one repeat.
fn floor_texture(kind: FloorKind, rng: &mut ChaCha8Rng) -> RgbImage {
    let n = TEXTURE_SIZE;
    let mut img = RgbImage::new(n, n);
    match kind {
        FloorKind::Tiles => {
            // 2 × 2 or 4 × 4 tiles, each its own shade, with dark grout.
            let tiles = [2, 4][rng.random_range(0..2)];
            let shades: Vec<f32> = (0..tiles * tiles).map(|_| rng.random_range(0.82..1.0)).collect();
            let cell = n / tiles;
            for (x, y, p) in img.enumerate_pixels_mut() {
                let grout = x % cell < 2 || y % cell < 2;
                let shade = shades[((y / cell) * tiles + x / cell) as usize];
                *p = grey(if grout { 0.45 } else { shade });
            }
        }
        FloorKind::Carpet => {
            let base: f32 = rng.random_range(0.7..0.85);
            for p in img.pixels_mut() {
                *p = grey(base + rng.random_range(-0.12..0.12));
            }
        }
        FloorKind::Wood => {
            // Four planks across, each of its own shade with a grain along it and a seam.
            let shades: Vec<f32> = (0..4).map(|_| rng.random_range(0.65..0.95)).collect();
            let phase: Vec<f32> = (0..4).map(|_| rng.random_range(0.0..6.3)).collect();
            let seam: Vec<u32> = (0..4).map(|_| rng.random_range(0..n)).collect();
            let width = n / 4;
            for (x, y, p) in img.enumerate_pixels_mut() {
                let plank = (x / width) as usize;
                let grain = 0.06 * ((y as f32 * 0.35 + phase[plank] + (x % width) as f32 * 0.8).sin());
                let edge = x % width == 0 || y == seam[plank];
                *p = grey(if edge { 0.35 } else { shades[plank] + grain });
            }
        }
        FloorKind::Linoleum => {
            // Mottled: a few soft blobs and dark and light flecks.
            let blobs: Vec<(f32, f32, f32)> = (0..6)
                .map(|_| {
                    (rng.random_range(0.0..n as f32), rng.random_range(0.0..n as f32), rng.random_range(-0.1..0.1))
                })
                .collect();
            for (x, y, p) in img.enumerate_pixels_mut() {
                let mut v = 0.85;
                for &(bx, by, a) in &blobs {
                    // Distances wrap round, so the image tiles without a seam.
                    let dx = (x as f32 - bx).abs().min(n as f32 - (x as f32 - bx).abs());
                    let dy = (y as f32 - by).abs().min(n as f32 - (y as f32 - by).abs());
                    v += a * (-(dx * dx + dy * dy) / 120.0).exp();
                }
                let fleck: f32 = rng.random_range(0.0..1.0);
                *p = grey(if fleck < 0.03 {
                    0.4
                } else if fleck > 0.97 {
                    1.0
                } else {
                    v
                });
            }
        }
    }
    img
}

/// A wall texture, its rows top to bottom over a wall's 2.5 m height: a
/// dark skirting board, a band at hand-rail height, the rest plain; heights drawn per building.
fn wall_texture(rng: &mut ChaCha8Rng) -> RgbImage {
    let n = TEXTURE_SIZE;
    let row_of = |height: f64| ((1.0 - height / WALL_HEIGHT) * n as f64) as u32;
    let (band_low, band_high) = {
        let low = rng.random_range(0.8..1.1);
        (row_of(low + rng.random_range(0.1..0.3)), row_of(low))
    };
    let skirting = row_of(rng.random_range(0.08..0.15));
    let band_shade = rng.random_range(0.55..0.75);
    let mut img = RgbImage::new(8, n);
    for (_, y, p) in img.enumerate_pixels_mut() {
        *p = grey(if y >= skirting {
            0.35
        } else if (band_low..band_high).contains(&y) {
            band_shade
        } else {
            1.0
        });
    }
    img
}

/// 3 × 5 bitmaps of the digits, a row of three bits each, top row first.
const DIGITS: [[u8; 5]; 10] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
];

/// A room sign: a coloured strip over dark digits on white.
fn sign_texture(number: &str, rng: &mut ChaCha8Rng) -> RgbImage {
    let (w, h) = (64u32, 40u32);
    let strip = Rgb([rng.random_range(20..200), rng.random_range(20..200), rng.random_range(20..200)]);
    let mut img = RgbImage::from_pixel(w, h, Rgb([240, 240, 235]));
    for y in 0..8 {
        for x in 0..w {
            img.put_pixel(x, y, strip);
        }
    }
    let scale = 4;
    let start = (w - number.len() as u32 * 4 * scale + scale) / 2;
    for (i, digit) in number.bytes().filter(u8::is_ascii_digit).enumerate() {
        let bits = DIGITS[(digit - b'0') as usize];
        for (row, bits) in bits.iter().enumerate() {
            for column in 0..3u32 {
                if bits >> (2 - column) & 1 == 1 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let x = start + (i as u32 * 4 + column) * scale + dx;
                            img.put_pixel(x, 13 + row as u32 * scale + dy, Rgb([25, 25, 30]));
                        }
                    }
                }
            }
        }
    }
    img
}

/// A poster: a background colour with a few coloured rectangles and discs on it.
fn poster_texture(rng: &mut ChaCha8Rng) -> RgbImage {
    let (w, h) = (32u32, 48u32);
    let colour =
        |rng: &mut ChaCha8Rng| Rgb([rng.random_range(0..=255), rng.random_range(0..=255), rng.random_range(0..=255)]);
    let mut img = RgbImage::from_pixel(w, h, colour(rng));
    let shapes = rng.random_range(3..6);
    for _ in 0..shapes {
        let c = colour(rng);
        let (cx, cy) = (rng.random_range(0..w) as i32, rng.random_range(0..h) as i32);
        let (rx, ry) = (rng.random_range(3..12), rng.random_range(3..16));
        let disc = rng.random_bool(0.5);
        for (x, y, p) in img.enumerate_pixels_mut() {
            let (dx, dy) = (x as i32 - cx, y as i32 - cy);
            let inside = if disc {
                dx * dx * ry * ry + dy * dy * rx * rx <= rx * rx * ry * ry
            } else {
                dx.abs() <= rx && dy.abs() <= ry
            };
            if inside {
                *p = c;
            }
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn textures_differ_between_kinds_and_signs_between_numbers() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let floors: Vec<RgbImage> = [FloorKind::Tiles, FloorKind::Carpet, FloorKind::Wood, FloorKind::Linoleum]
            .map(|k| floor_texture(k, &mut rng))
            .into();
        for i in 0..floors.len() {
            for j in i + 1..floors.len() {
                assert_ne!(floors[i], floors[j]);
            }
        }
        let a = sign_texture("101", &mut ChaCha8Rng::seed_from_u64(2));
        let b = sign_texture("102", &mut ChaCha8Rng::seed_from_u64(2));
        let differing = a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count();
        assert!(differing >= 16, "101 and 102 differ in {differing} pixels");
    }

    #[test]
    fn views_are_named_plain_and_rich() {
        assert_eq!("rich".parse::<Views>(), Ok(Views::Rich));
        assert!("photoreal".parse::<Views>().unwrap_err().contains("plain, rich"));
    }
}
