//! The robot's senses in the building: a 170° equidistant fisheye camera assembled from five
//! pinhole views of MuJoCo's offscreen renderer, a LiDAR-style 16 × 10 depth scan from ray casts,
//! and collision accounting.

use std::collections::HashMap;

use image::RgbImage;
use quadnav_physics::render::Renderer;
use quadnav_physics::{PhysicsError, Sim};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::decor::{CAMERA_NOISE, DECOR_GROUP};
use crate::mjcf::{BUILDING_GROUP, VIEW_FOVY};

/// Where the camera is and which way it looks. The camera is level (stabilized in pitch and
/// roll): it turns with the trunk's heading only.
#[derive(Clone, Copy, Debug)]
pub struct CameraPose {
    pub eye: [f64; 3],
    /// Heading (rad, about z, 0 = +x).
    pub yaw: f64,
}

/// The five cube faces a fisheye image samples from: (azimuth offset, elevation), degrees.
const FACES: [(f64, f64); 5] = [(0.0, 0.0), (90.0, 0.0), (-90.0, 0.0), (0.0, 90.0), (0.0, -90.0)];

/// An equidistant fisheye (r = f θ): `fov` degrees across the image circle inscribed in a
/// `size` × `size` image; pixels outside the circle are black.
pub struct Fisheye {
    pub size: usize,
    pub fov: f64,
    face_size: usize,
    /// Per output pixel: the face and the pixel index in it, or `None` outside the circle.
    lookup: Vec<Option<(usize, usize)>>,
    renderer: Renderer,
    /// Whether the renderer culls the building's geoms per view yet (set up at the first frame,
    /// which has the simulation mutably).
    culling: bool,
    /// The world's camera noise (`decor::CAMERA_NOISE`), with its own random stream.
    noise: Option<(CameraNoise, ChaCha8Rng)>,
}

/// Sensor noise of a camera, as fractions of full scale: the standard deviation of each pixel's
/// own noise and the half range of a gain drawn per frame (exposure).
#[derive(Clone, Copy, Debug)]
pub struct CameraNoise {
    pub pixel: f64,
    pub gain: f64,
}

/// Face-camera basis for azimuth `a` and elevation `e` (MuJoCo's free camera, degrees):
/// forward, right, up.
fn face_basis(a: f64, e: f64) -> [[f64; 3]; 3] {
    let (a, e) = (a.to_radians(), e.to_radians());
    let forward = [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()];
    let up = [-e.sin() * a.cos(), -e.sin() * a.sin(), e.cos()];
    let right = quadnav_physics::math::cross(forward, up);
    [forward, right, up]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The direction (camera frame: x forward, y left, z up) that fisheye pixel (column, row) sees,
/// or `None` outside the image circle.
pub fn fisheye_ray(size: usize, fov: f64, column: f64, row: f64) -> Option<[f64; 3]> {
    let half = size as f64 / 2.0;
    let (dx, dy) = (column - half, half - row);
    let r = dx.hypot(dy);
    let theta = r / half * (fov / 2.0).to_radians();
    if r > half {
        return None;
    }
    let phi = dy.atan2(dx);
    // x forward, y left (image left = −dx), z up.
    Some([theta.cos(), -theta.sin() * phi.cos(), theta.sin() * phi.sin()])
}

impl Fisheye {
    /// `size` × `size` images of `fov`°, from faces of `face_size` pixels rendered from `sim`'s
    /// model (which must come from `world_mjcf`, for its 90° free-camera field of view).
    pub fn new(sim: &Sim, size: usize, fov: f64, face_size: usize) -> Result<Self, PhysicsError> {
        let renderer = Renderer::new(sim, face_size as u32, face_size as u32)?;
        let tan = (VIEW_FOVY / 2.0).to_radians().tan();
        let mut lookup = Vec::with_capacity(size * size);
        // Faces in the camera frame with heading 0: x forward, y left, z up.
        let faces: Vec<[[f64; 3]; 3]> = FACES.iter().map(|&(a, e)| face_basis(a, e)).collect();
        for row in 0..size {
            for column in 0..size {
                let entry = fisheye_ray(size, fov, column as f64 + 0.5, row as f64 + 0.5).map(|d| {
                    let (face, basis) = faces
                        .iter()
                        .enumerate()
                        .max_by(|a, b| dot(a.1[0], d).total_cmp(&dot(b.1[0], d)))
                        .expect("five faces");
                    let z = dot(basis[0], d);
                    let (u, v) = (dot(basis[1], d) / z / tan, dot(basis[2], d) / z / tan);
                    let px = (((u + 1.0) / 2.0 * face_size as f64) as usize).min(face_size - 1);
                    let py = (((1.0 - v) / 2.0 * face_size as f64) as usize).min(face_size - 1);
                    (face, py * face_size + px)
                });
                lookup.push(entry);
            }
        }
        let noise = match sim.custom_numeric(CAMERA_NOISE) {
            Some(&[pixel, gain]) => Some((CameraNoise { pixel, gain }, ChaCha8Rng::seed_from_u64(0))),
            _ => None,
        };
        Ok(Self { size, fov, face_size, lookup, renderer, culling: false, noise })
    }

    /// The paper's camera: 96 × 96, 170°, from 48-pixel faces.
    pub fn paper(sim: &Sim) -> Result<Self, PhysicsError> {
        Self::new(sim, 96, 170.0, 48)
    }

    pub fn render(&mut self, sim: &mut Sim, pose: CameraPose) -> Result<RgbImage, PhysicsError> {
        if !self.culling {
            self.renderer.cull_static_groups(sim, &[BUILDING_GROUP, DECOR_GROUP])?;
            self.culling = true;
        }
        let heading = pose.yaw.to_degrees();
        // The image circle reaches at most 90° from the heading, so what lies behind the camera
        // is left out of every face.
        let facing = Some([pose.yaw.cos(), pose.yaw.sin(), 0.0]).filter(|_| self.fov <= 180.0);
        let mut faces = Vec::with_capacity(FACES.len());
        for (azimuth, elevation) in FACES {
            faces.push(self.renderer.view(sim, pose.eye, heading + azimuth, elevation, facing)?);
        }
        let mut image = RgbImage::new(self.size as u32, self.size as u32);
        for (pixel, entry) in image.pixels_mut().zip(&self.lookup) {
            if let Some((face, index)) = entry {
                let p = &faces[*face][index * 3..index * 3 + 3];
                *pixel = image::Rgb([p[0], p[1], p[2]]);
            }
        }
        debug_assert_eq!(self.face_size * self.face_size * 3, faces[0].len());
        if let Some((noise, rng)) = &mut self.noise {
            add_noise(&mut image, &self.lookup, *noise, rng);
        }
        Ok(image)
    }
}

/// Multiplies the image circle (the pixels with a `lookup` entry) by a gain drawn for the frame
/// and adds each pixel's own noise.
fn add_noise(image: &mut RgbImage, lookup: &[Option<(usize, usize)>], noise: CameraNoise, rng: &mut ChaCha8Rng) {
    let gain = 1.0 + rng.random_range(-noise.gain..=noise.gain);
    let normal = Normal::new(0.0, noise.pixel * 255.0).expect("a finite standard deviation");
    for (pixel, _) in image.pixels_mut().zip(lookup).filter(|(_, entry)| entry.is_some()) {
        for v in pixel.0.iter_mut() {
            *v = (f64::from(*v) * gain + normal.sample(rng)).round().clamp(0.0, 255.0) as u8;
        }
    }
}

/// The depth scan: `COLUMNS` × `ROWS` ranges (m) over `HORIZONTAL_FOV` × `VERTICAL_FOV` degrees
/// around the camera's heading (rows from the top), to the building's geoms only, capped at
/// `MAX_RANGE`.
pub const COLUMNS: usize = 16;
pub const ROWS: usize = 10;
pub const HORIZONTAL_FOV: f64 = 160.0;
pub const VERTICAL_FOV: f64 = 40.0;
pub const MAX_RANGE: f64 = 10.0;

/// Unit ray directions of the scan in the camera frame (x forward, y left, z up), row-major.
fn scan_directions(yaw: f64) -> Vec<[f64; 3]> {
    let mut out = Vec::with_capacity(COLUMNS * ROWS);
    for row in 0..ROWS {
        let elevation = (VERTICAL_FOV / 2.0 - VERTICAL_FOV * (row as f64 + 0.5) / ROWS as f64).to_radians();
        for column in 0..COLUMNS {
            let azimuth =
                (HORIZONTAL_FOV / 2.0 - HORIZONTAL_FOV * (column as f64 + 0.5) / COLUMNS as f64).to_radians() + yaw;
            out.push([elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin()]);
        }
    }
    out
}

/// Ranges (m) row-major from the top-left, `MAX_RANGE` where nothing is hit.
pub fn depth_scan(sim: &mut Sim, pose: CameraPose) -> Vec<f32> {
    let mut groups = [false; 6];
    groups[BUILDING_GROUP] = true;
    sim.ray_distances(pose.eye, &scan_directions(pose.yaw), groups, MAX_RANGE)
        .into_iter()
        .map(|d| d.unwrap_or(MAX_RANGE) as f32)
        .collect()
}

/// Obstacles are scan hits at least this high (m): the rays below the horizon that reach the
/// floor are not.
const FLOOR_MARGIN: f64 = 0.05;

/// Where `scan` (taken at `pose`) hit walls or furniture, in the camera's level frame (m, x
/// forward, y left): what a planner can keep its waypoints clear of without a map.
pub fn scan_obstacles(scan: &[f32], pose: CameraPose) -> Vec<[f64; 2]> {
    scan_directions(0.0)
        .iter()
        .zip(scan)
        .filter(|&(d, &r)| f64::from(r) < MAX_RANGE && pose.eye[2] + f64::from(r) * d[2] >= FLOOR_MARGIN)
        .map(|(d, &r)| [f64::from(r) * d[0], f64::from(r) * d[1]])
        .collect()
}

/// Where the depth scan from `pose` hit walls or furniture, in the world frame (m).
pub fn obstacles_seen(sim: &mut Sim, pose: CameraPose) -> Vec<[f64; 2]> {
    let (sin, cos) = pose.yaw.sin_cos();
    scan_obstacles(&depth_scan(sim, pose), pose)
        .into_iter()
        .map(|[x, y]| [pose.eye[0] + cos * x - sin * y, pose.eye[1] + sin * x + cos * y])
        .collect()
}

/// Counts collisions: the robot's trunk or legs (any of its geoms but the feet) touching a wall
/// or furniture (any world geom but the floor). A contact that lasts is one collision, and so is
/// one that chatters (a leg bouncing on a wall touches and leaves it every few steps): contact
/// with an obstacle is a new collision only after `SEPARATION_STEPS` calls of `update` without it.
pub struct CollisionCounter {
    robot_geoms: Vec<bool>,
    obstacle_geoms: Vec<bool>,
    /// Per obstacle geom: the step it was last touched.
    last_touch: HashMap<usize, u64>,
    step: u64,
    pub count: usize,
    /// The obstacle geom of each collision, in order.
    pub hits: Vec<usize>,
}

/// 0.25 s when `update` follows every physics step (200 Hz), 1 s in the navigation loop, which
/// calls it after every 50 Hz control step.
pub const SEPARATION_STEPS: u64 = 50;

impl CollisionCounter {
    /// `feet`: the robot's foot geoms; `floor`: the floor geoms (not obstacles).
    pub fn new(sim: &Sim, feet: &[usize], floor: &[usize]) -> Self {
        let bodies = sim.model().geom_bodyid();
        let n = bodies.len();
        Self {
            robot_geoms: (0..n).map(|g| bodies[g] != 0 && !feet.contains(&g)).collect(),
            obstacle_geoms: (0..n).map(|g| bodies[g] == 0 && !floor.contains(&g)).collect(),
            last_touch: HashMap::new(),
            step: 0,
            count: 0,
            hits: Vec::new(),
        }
    }

    /// Call after every step; returns the collisions that began in it.
    pub fn update(&mut self, sim: &Sim) -> usize {
        self.step += 1;
        let mut began = 0;
        for (a, b) in sim.contacts() {
            let obstacle = if self.robot_geoms[a] && self.obstacle_geoms[b] {
                b
            } else if self.robot_geoms[b] && self.obstacle_geoms[a] {
                a
            } else {
                continue;
            };
            let previous = self.last_touch.insert(obstacle, self.step);
            if previous.is_none_or(|last| self.step - last > SEPARATION_STEPS) {
                began += 1;
                self.hits.push(obstacle);
            }
        }
        self.count += began;
        began
    }
}
