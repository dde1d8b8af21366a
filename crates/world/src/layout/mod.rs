//! Procedural hospital-like floors from a seed, in several layout families (`Family`): walls
//! with doorways, rooms, furniture from primitives, goals, and colours that differ between areas
//! so that views from different places can be told apart.

mod families;
mod furniture;
mod goals;
mod plan;
mod walls;

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use walls::{DOOR_WIDTH, WALL_HEIGHT, WALL_THICKNESS};

/// A kind of floor plan. `Corridor` is the first plan, where the navigation table is measured;
/// the shipped planner was trained in four families with `Wings` held out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    #[default]
    Corridor,
    Branching,
    Ring,
    Hall,
    Wings,
}

impl Family {
    pub const ALL: [Family; 5] = [Family::Corridor, Family::Branching, Family::Ring, Family::Hall, Family::Wings];

    pub fn name(self) -> &'static str {
        match self {
            Family::Corridor => "corridor",
            Family::Branching => "branching",
            Family::Ring => "ring",
            Family::Hall => "hall",
            Family::Wings => "wings",
        }
    }

    /// One line for `quadnav world families`.
    pub fn description(self) -> &'static str {
        match self {
            Family::Corridor => "a lobby at the west end, one straight corridor east, a row of rooms on each side",
            Family::Branching => {
                "a lobby, a main corridor with branches off it (T junctions) and a turn at its end (L)"
            }
            Family::Ring => "a ring corridor around a core of rooms, rooms outside it, a lobby on the south side",
            Family::Hall => {
                "an open-plan hall (a ward, a waiting area) with islands, partitions and bays, rooms round it"
            }
            Family::Wings => "three wings joined at a central lobby, their corridors of different widths",
        }
    }
}

impl fmt::Display for Family {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Family {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Family::ALL.into_iter().find(|f| f.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Family::ALL.iter().map(|f| f.name()).collect();
            format!("unknown building family '{s}' (one of: {})", names.join(", "))
        })
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct BuildingConfig {
    pub family: Family,
    /// Outer size along x and y (m).
    pub width: f64,
    pub depth: f64,
    /// How it looks; the plan is the same either way.
    pub views: crate::decor::Views,
}

impl BuildingConfig {
    /// A 48 × 32 m building of `family`, in plain views.
    pub fn new(family: Family) -> Self {
        Self { family, width: 48.0, depth: 32.0, views: Default::default() }
    }
}

impl Default for BuildingConfig {
    fn default() -> Self {
        Self::new(Family::Corridor)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum AreaKind {
    Lobby,
    Corridor,
    Room,
    Hall,
}

/// An axis-aligned rectangle [x0, y0, x1, y1] (m).
pub type Rect = [f64; 4];

#[derive(Clone, Debug, Serialize)]
pub struct Area {
    pub name: String,
    pub kind: AreaKind,
    pub rect: Rect,
    pub floor_rgb: [f32; 3],
    pub wall_rgb: [f32; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum Shape {
    /// Half sizes (x, y, z).
    Box([f64; 3]),
    /// Radius and half height.
    Cylinder(f64, f64),
    /// The shapes a user's scene may hold besides: radius; radius and half height of the
    /// cylinder part; semi-axes; a triangle mesh in the solid's own frame.
    Sphere(f64),
    Capsule(f64, f64),
    Ellipsoid([f64; 3]),
    Mesh(Box<Mesh>),
    /// A floor plane's half sizes (zero: without bounds).
    Plane([f64; 2]),
}

/// A triangle mesh: vertices (m) and faces (vertex indices).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Mesh {
    pub vertices: Vec<[f32; 3]>,
    pub faces: Vec<[i32; 3]>,
}

impl Shape {
    /// The bounding box in the shape's own frame, as its lowest and highest corners.
    pub(crate) fn local_bounds(&self) -> [[f64; 3]; 2] {
        let half = match self {
            Shape::Box(h) | Shape::Ellipsoid(h) => *h,
            Shape::Cylinder(r, hz) => [*r, *r, *hz],
            Shape::Sphere(r) => [*r; 3],
            Shape::Plane([hx, hy]) => [*hx, *hy, 0.0],
            Shape::Capsule(r, hz) => [*r, *r, hz + r],
            Shape::Mesh(mesh) => {
                let mut bounds = [[f64::INFINITY; 3], [f64::NEG_INFINITY; 3]];
                for v in &mesh.vertices {
                    for k in 0..3 {
                        bounds[0][k] = bounds[0][k].min(f64::from(v[k]));
                        bounds[1][k] = bounds[1][k].max(f64::from(v[k]));
                    }
                }
                return bounds;
            }
        };
        [half.map(|h| -h), half]
    }
}

/// A static piece of the building: a wall segment or a part of a piece of furniture.
#[derive(Clone, Debug, Serialize)]
pub struct Solid {
    pub name: String,
    pub shape: Shape,
    /// Centre (m) and rotation about z (rad).
    pub pos: [f64; 3],
    pub yaw: f64,
    /// The full orientation (w, x, y, z) of a solid that is not merely turned about z (a user's
    /// scene may hold one); where set it stands in for `yaw`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation: Option<[f64; 4]>,
    pub rgb: [f32; 3],
    pub is_wall: bool,
}

impl Solid {
    /// The footprint's bounding rectangle.
    pub fn footprint(&self) -> Rect {
        let [x0, y0, _, x1, y1, _] = self.bounds();
        [x0, y0, x1, y1]
    }

    /// The axis-aligned bounding box [x0, y0, z0, x1, y1, z1] (m).
    pub fn bounds(&self) -> [f64; 6] {
        let (centre, half) = match (&self.shape, self.orientation) {
            // Upright round shapes: turning about their own axis changes nothing.
            (Shape::Cylinder(r, hz), None) => (self.pos, [*r, *r, *hz]),
            (Shape::Sphere(r), _) => (self.pos, [*r; 3]),
            (shape, _) => {
                let [lo, hi] = shape.local_bounds();
                let (middle, half): ([f64; 3], [f64; 3]) =
                    (std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0), std::array::from_fn(|k| (hi[k] - lo[k]) / 2.0));
                let r = self.rotation();
                (
                    std::array::from_fn(|i| self.pos[i] + (0..3).map(|j| r[i][j] * middle[j]).sum::<f64>()),
                    std::array::from_fn(|i| (0..3).map(|j| r[i][j].abs() * half[j]).sum::<f64>()),
                )
            }
        };
        [
            centre[0] - half[0],
            centre[1] - half[1],
            centre[2] - half[2],
            centre[0] + half[0],
            centre[1] + half[1],
            centre[2] + half[2],
        ]
    }

    /// The rotation matrix from the solid's frame to the world's.
    fn rotation(&self) -> [[f64; 3]; 3] {
        match self.orientation {
            None => {
                let (c, s) = (self.yaw.cos(), self.yaw.sin());
                [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
            }
            Some(q) => {
                let axis = |v: [f64; 3]| quadnav_physics::math::rotate(q, v);
                let (ex, ey, ez) = (axis([1.0, 0.0, 0.0]), axis([0.0, 1.0, 0.0]), axis([0.0, 0.0, 1.0]));
                std::array::from_fn(|i| [ex[i], ey[i], ez[i]])
            }
        }
    }

    /// The orientation as MuJoCo's quaternion (w, x, y, z).
    pub fn quat(&self) -> [f64; 4] {
        self.orientation.unwrap_or([(self.yaw / 2.0).cos(), 0.0, 0.0, (self.yaw / 2.0).sin()])
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    pub name: String,
    /// Where the robot stands (m) and which way it faces (rad) when the goal image is taken.
    pub pos: [f64; 2],
    pub yaw: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Building {
    pub seed: u64,
    pub config: BuildingConfig,
    /// The lobby (where the reception is) first.
    pub areas: Vec<Area>,
    pub solids: Vec<Solid>,
    pub goals: Vec<Goal>,
    /// Doorways and the openings between open areas, as thin rectangles across the wall line:
    /// furniture keeps clear of them.
    pub openings: Vec<Rect>,
    /// Where the building was read from a user's own scene (`Building::from_scene`) rather than
    /// generated; `seed` and `config.family` then mean nothing.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<crate::user_scene::UserScene>,
}

/// The paper's six goal locations, named for a hospital.
pub const GOAL_NAMES: [&str; 6] = ["reception", "pharmacy", "ward", "radiology", "cafeteria", "laboratory"];

/// A random colour around a lightness drawn from `lightness`.
fn colour(rng: &mut ChaCha8Rng, lightness: [f32; 2]) -> [f32; 3] {
    let base: f32 = rng.random_range(lightness[0]..lightness[1]);
    let mut c = [0f32; 3];
    for v in c.iter_mut() {
        *v = (base + rng.random_range(-0.25f32..0.25)).clamp(0.05, 0.95);
    }
    c
}

pub(crate) fn overlaps(a: Rect, b: Rect, margin: f64) -> bool {
    a[0] < b[2] + margin && b[0] < a[2] + margin && a[1] < b[3] + margin && b[1] < a[3] + margin
}

impl Building {
    pub fn generate(seed: u64, config: BuildingConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        match config.family {
            Family::Corridor => families::corridor::generate(seed, config, &mut rng),
            Family::Branching => plan::realize(seed, config, families::branching::plan, &mut rng),
            Family::Ring => plan::realize(seed, config, families::ring::plan, &mut rng),
            Family::Hall => plan::realize(seed, config, families::hall::plan, &mut rng),
            Family::Wings => plan::realize(seed, config, families::wings::plan, &mut rng),
        }
    }

    /// The layout family it was generated in; `None` for a user's scene.
    pub fn family(&self) -> Option<Family> {
        self.scene.is_none().then_some(self.config.family)
    }

    /// The seed it was generated from; `None` for a user's scene.
    pub fn generated_seed(&self) -> Option<u64> {
        self.scene.is_none().then_some(self.seed)
    }

    /// The rectangle [x0, y0, x1, y1] (m) the building lies in: from the origin to its outer
    /// size for a generated one, round the floor and everything on it for a user's scene.
    pub fn extent(&self) -> Rect {
        match &self.scene {
            Some(scene) => scene.extent,
            None => [0.0, 0.0, self.config.width, self.config.depth],
        }
    }

    /// Whether a point lies on a floor the robot can stand on: everywhere inside a generated
    /// building; on one of a user's scene's floor geoms.
    pub fn on_floor(&self, x: f64, y: f64) -> bool {
        match &self.scene {
            Some(scene) => scene.on_floor(x, y),
            None => true,
        }
    }

    /// What error messages call it: "building 1000", or the scene's file.
    pub fn label(&self) -> String {
        match &self.scene {
            Some(scene) => scene.path.clone(),
            None => format!("building {}", self.seed),
        }
    }

    pub fn rooms(&self) -> usize {
        self.areas.iter().filter(|a| a.kind == AreaKind::Room).count()
    }

    /// The area containing a point, if any.
    pub fn area_at(&self, x: f64, y: f64) -> Option<&Area> {
        self.areas.iter().find(|a| x >= a.rect[0] && x <= a.rect[2] && y >= a.rect[1] && y <= a.rect[3])
    }
}
