//! A top-down map of the building: areas in their floor colours, walls and furniture dark, the
//! goals as numbered discs, and trajectories drawn over it.

use image::{Rgb, RgbImage};

use crate::layout::Building;
use crate::occupancy::OccupancyGrid;

/// Pixels per metre.
pub const SCALE: f64 = 20.0;

/// Distinct colours for goals and trajectories.
const PALETTE: [[u8; 3]; 6] =
    [[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [240, 50, 230]];

fn put(image: &mut RgbImage, (px, py): (i64, i64), colour: [u8; 3]) {
    if px >= 0 && py >= 0 && (px as u32) < image.width() && (py as u32) < image.height() {
        image.put_pixel(px as u32, py as u32, Rgb(colour));
    }
}

fn disc(image: &mut RgbImage, centre: (i64, i64), radius: i64, colour: [u8; 3]) {
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            if dx * dx + dy * dy <= radius * radius {
                put(image, (centre.0 + dx, centre.1 + dy), colour);
            }
        }
    }
}

/// The goal's index drawn as that many white dots inside its disc (no font needed).
fn goal_marker(image: &mut RgbImage, centre: (i64, i64), index: usize, colour: [u8; 3]) {
    disc(image, centre, 9, [0, 0, 0]);
    disc(image, centre, 8, colour);
    for k in 0..=index {
        let angle = k as f64 / (index + 1) as f64 * std::f64::consts::TAU;
        let r = if index == 0 { 0.0 } else { 4.5 };
        disc(image, (centre.0 + (r * angle.cos()) as i64, centre.1 - (r * angle.sin()) as i64), 1, [255, 255, 255]);
    }
}

pub struct Map {
    pub image: RgbImage,
    /// The point (m) at the image's lower left corner.
    origin: [f64; 2],
}

impl Map {
    pub fn new(building: &Building, grid: &OccupancyGrid) -> Self {
        let [ox, oy, x1, y1] = building.extent();
        let (w, h) = (((x1 - ox) * SCALE) as u32, ((y1 - oy) * SCALE) as u32);
        let mut image = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
        for (px, py, pixel) in image.enumerate_pixels_mut() {
            let (x, y) = (ox + (px as f64 + 0.5) / SCALE, oy + (h as f64 - py as f64 - 0.5) / SCALE);
            let colour = if !grid.is_free(x, y) {
                [40, 40, 48]
            } else if let Some(area) = building.area_at(x, y) {
                area.floor_rgb.map(|c| (80.0 + 160.0 * c) as u8)
            } else {
                [255, 255, 255]
            };
            *pixel = Rgb(colour);
        }
        let mut map = Self { image, origin: [ox, oy] };
        for (i, goal) in building.goals.iter().enumerate() {
            let centre = map.to_pixel(goal.pos[0], goal.pos[1]);
            goal_marker(&mut map.image, centre, i, PALETTE[i % PALETTE.len()]);
        }
        map
    }

    /// A trajectory (m) as a polyline, with a disc at its start.
    pub fn draw_path(&mut self, points: &[[f64; 2]], colour_index: usize) {
        let colour = PALETTE[colour_index % PALETTE.len()];
        for pair in points.windows(2) {
            let (a, b) = (self.to_pixel(pair[0][0], pair[0][1]), self.to_pixel(pair[1][0], pair[1][1]));
            let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).max(1);
            for s in 0..=steps {
                let t = s as f64 / steps as f64;
                let p = (a.0 + ((b.0 - a.0) as f64 * t).round() as i64, a.1 + ((b.1 - a.1) as f64 * t).round() as i64);
                disc(&mut self.image, p, 1, colour);
            }
        }
        if let Some(first) = points.first() {
            let p = self.to_pixel(first[0], first[1]);
            disc(&mut self.image, p, 4, colour);
        }
    }

    /// A point (m) as a black-ringed disc: where something happened along a trajectory.
    pub fn draw_marker(&mut self, point: [f64; 2], colour_index: usize) {
        let p = self.to_pixel(point[0], point[1]);
        disc(&mut self.image, p, 5, [0, 0, 0]);
        disc(&mut self.image, p, 3, PALETTE[colour_index % PALETTE.len()]);
    }

    fn to_pixel(&self, x: f64, y: f64) -> (i64, i64) {
        let (x, y) = (x - self.origin[0], y - self.origin[1]);
        ((x * SCALE) as i64, self.image.height() as i64 - 1 - (y * SCALE) as i64)
    }
}
