//! One locomotion environment: a robot with its own MuJoCo model on one terrain tile.

use std::f64::consts::PI;
use std::sync::Arc;

use quadnav_physics::math::{heading, norm, projected_gravity, rotate, tilt};
use quadnav_physics::{MjtGeom, MjtObjBase, Model};
use quadnav_robots::external::generated_in;
use quadnav_robots::{Morphology, Origin, RANGES, Robot, RobotError, RobotSim};
use quadnav_terrain::mjcf::{TERRAIN, elevations};
use quadnav_terrain::{Curriculum, TerrainKind, TerrainSpec, Tile, Walk};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::config::EnvConfig;
use crate::obs::{
    FRAME, FrameInput, HEIGHT_SCAN_ACROSS, HEIGHT_SCAN_AHEAD, HEIGHT_SCAN_SCALE, NoiseKind, critic_size, write_frame,
};
use crate::rewards::{self, NUM_TERMS, RewardState};

/// Tilt beyond which the robot has fallen (paper Table 2).
pub const FALL_TILT: f64 = 60.0 * PI / 180.0;

/// Policy steps in one window of an episode's path (1 s at 50 Hz): long enough that a trot's
/// sway cancels out, short enough that a walk with turns is measured along its way.
const PATH_WINDOW_STEPS: usize = 50;

/// Where the bodies come from.
pub enum RobotSource {
    /// Bodies from paper Table 1a: a new one from the pool every episode (`resample`), or one
    /// per environment for the whole run.
    Sampled { pool: BodyPool, resample: bool },
    /// The same robot everywhere.
    Fixed(Arc<Robot>),
}

/// A fixed set of sampled bodies, each described and compiled with the world the first time an
/// environment draws it. Compiling a body costs about 0.6 ms, more than 20 policy steps of its
/// physics; drawing from the pool instead made the environment 1.1 ms per reset cheaper (the
/// bench went from 0.80 to 0.89 of the physics ceiling). Slot `i` always holds the same body
/// whichever environment or thread builds it, so results stay independent of thread counts.
/// A described body and its scene compiled with the world.
type PoolBody = (Arc<Robot>, Model);

pub struct BodyPool {
    seed: u64,
    slots: Vec<std::sync::OnceLock<Result<PoolBody, String>>>,
}

impl BodyPool {
    pub fn new(seed: u64, size: usize) -> Self {
        Self { seed, slots: (0..size.max(1)).map(|_| std::sync::OnceLock::new()).collect() }
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The body in slot `i` and its compiled scene.
    pub fn get(&self, i: usize, world: &str) -> Result<(Arc<Robot>, Model), EnvError> {
        let slot = self.slots[i % self.slots.len()].get_or_init(|| {
            let seed = self.seed.wrapping_mul(0x2545_F491_4F6C_DD1D)
                ^ (i as u64).wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let origin = Origin::Sampled { seed };
            generated_in(&format!("sampled_{seed}"), origin, Morphology::sample(seed), world)
                .map(|(robot, model)| (Arc::new(robot), model))
                .map_err(|e| e.to_string())
        });
        slot.clone().map_err(EnvError::Invalid)
    }
}

/// Where the terrain comes from.
pub enum TerrainSource {
    Curriculum(Curriculum),
    /// Every episode gets a fresh tile of this kind and difficulty.
    Fixed(TerrainSpec),
    /// A world of its own on flat ground at z = 0 (a building): the robot starts at `start`
    /// facing `yaw`, and only the trunk touching a ground plane counts as a fall (touching a wall
    /// is a collision, for whoever counts them).
    World {
        start: [f64; 2],
        yaw: f64,
    },
}

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// Tilted past 60° or the trunk touched the ground.
    Fell,
    TimedOut,
    /// The simulation became unstable and was restarted.
    Diverged,
    /// The policy's actions were not finite numbers; the episode ends at once (in an
    /// evaluation a failure, counted apart).
    BadAction,
}

/// What an environment reports when one of its episodes ends.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EpisodeInfo {
    pub env: usize,
    pub ending: Ending,
    pub steps: usize,
    pub return_: f64,
    /// Weighted sums of each reward term over the episode, in [`rewards::TERM_NAMES`] order.
    pub terms: [f64; NUM_TERMS],
    /// Mean |command - actual| of vx, vy (base frame, m/s) and wz (rad/s).
    pub tracking_error: [f64; 3],
    /// Straight-line distance from the start to the end, m.
    pub walked_m: f64,
    /// The base's path over the ground, m: the sum of its displacements over windows of one
    /// second, so that a trunk swaying or a robot shuffling in place adds (almost) nothing.
    pub path_m: f64,
    /// ∫ |v_cmd,xy| dt, m.
    pub commanded_m: f64,
    /// How long the trunk touched the ground, s (with `trunk_rest_seconds` = 0 the first touch
    /// ends the episode).
    pub trunk_contact_s: f64,
    pub level: usize,
    pub next_level: usize,
    pub terrain: &'static str,
    pub robot: String,
}

/// One environment's saved state (see [`LocoEnv::snapshot`]).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct EnvState {
    rng: ([u8; 32], u64, u128),
    body_slot: Option<usize>,
    level: usize,
    column: usize,
    /// Only for fixed terrain: curriculum tiles are regenerated from the level and column.
    tile: Option<Tile>,
    physics: Vec<f64>,
    episode: Episode,
}

/// What changes during an episode, besides the simulation itself.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
struct Episode {
    step: usize,
    /// Where `step` started: late for a first episode shortened by `randomize_start`.
    start_step: usize,
    command: [f64; 3],
    phase: f64,
    actions: [[f64; 12]; 3],
    prev_joint_vel: [f64; 12],
    /// Actor frames, newest first.
    history: Vec<Vec<f32>>,
    friction: f64,
    payload: f64,
    gain_factors: (f64, f64),
    /// Added joint damping (× Kd) and friction loss (× torque limit).
    #[serde(default)]
    joint_losses: (f64, f64),
    /// Foot softness in [0, 1]; `None` keeps the body's own feet.
    #[serde(default)]
    foot_softness: Option<f64>,
    next_push: usize,
    next_command: usize,
    start_xy: [f64; 2],
    /// Where the current one-second window of `path_m` started, and the path before it.
    #[serde(default)]
    window_xy: [f64; 2],
    #[serde(default)]
    path_m: f64,
    /// The farthest the base got from `start_xy`.
    #[serde(default)]
    farthest_m: f64,
    /// Policy steps the trunk has been touching the ground without a break, and in all.
    #[serde(default)]
    trunk_contact_run: usize,
    #[serde(default)]
    trunk_contact_steps: usize,
    commanded_m: f64,
    air_time: [f64; 4],
    terms: [f64; NUM_TERMS],
    return_: f64,
    tracking_error: [f64; 3],
    last: RewardState,
}

/// The shared, read-only part of a batch.
pub struct Shared {
    pub config: EnvConfig,
    pub robots: RobotSource,
    pub terrain: TerrainSource,
    pub world_mjcf: String,
}

/// Geom ids a step needs, resolved once per compiled model.
struct Geoms {
    /// The terrain heightfield (none in a world of its own).
    hfield: Option<usize>,
    /// Terrain and frame (world body) geoms.
    world: Vec<bool>,
    /// World geoms the trunk falls onto: all of them on terrain, the ground planes in a world.
    ground: Vec<bool>,
    /// Geoms of the base body: touching the ground ends the episode.
    base: Vec<bool>,
    feet: [usize; 4],
}

pub struct LocoEnv {
    pub index: usize,
    rng: ChaCha8Rng,
    robot: Arc<Robot>,
    /// The body pool slot the robot came from, for sampled bodies.
    body_slot: Option<usize>,
    sim: RobotSim,
    geoms: Geoms,
    tile: Tile,
    level: usize,
    column: usize,
    base_mass: f64,
    max_steps: usize,
    command_scale: f64,
    gait_frequency: f64,
    ep: Episode,
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(transparent)]
    Robot(#[from] RobotError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("{0}")]
    Invalid(String),
}

fn bind(robot: &Robot, model: &Model, terrain: &TerrainSource) -> Result<(RobotSim, Geoms), EnvError> {
    let sim = RobotSim::new(robot, model)?;
    let raw = model.raw();
    let ngeom = raw.ffi().ngeom as usize;
    let body = raw.geom_bodyid();
    let hfield = match terrain {
        TerrainSource::World { .. } => None,
        _ => Some(
            model
                .id(MjtObjBase::mjOBJ_HFIELD, TERRAIN)
                .ok_or_else(|| EnvError::Invalid("the terrain world has no heightfield".into()))?,
        ),
    };
    let world: Vec<bool> = (0..ngeom).map(|g| body[g] == 0).collect();
    let plane = MjtGeom::mjGEOM_PLANE as i32;
    let ground = match terrain {
        TerrainSource::World { .. } => (0..ngeom).map(|g| world[g] && raw.geom_type()[g] as i32 == plane).collect(),
        _ => world.clone(),
    };
    let geoms = Geoms {
        hfield,
        ground,
        world,
        base: (0..ngeom).map(|g| body[g] as usize == sim.base_body()).collect(),
        feet: *sim.foot_geoms(),
    };
    Ok((sim, geoms))
}

/// The policy step, s.
fn policy_dt(c: &EnvConfig) -> f64 {
    c.decimation as f64 * quadnav_physics::TIMESTEP
}

/// Policy steps in `seconds`, at least one.
fn policy_steps(seconds: f64, c: &EnvConfig) -> usize {
    (seconds / policy_dt(c)).round().max(1.0) as usize
}

/// The horizontal distance from `xy` to the point `p`.
fn planar_distance(p: [f64; 3], xy: [f64; 2]) -> f64 {
    (p[0] - xy[0]).hypot(p[1] - xy[1])
}

fn uniform(rng: &mut ChaCha8Rng, range: [f64; 2]) -> f64 {
    if range[1] > range[0] { rng.random_range(range[0]..range[1]) } else { range[0] }
}

impl LocoEnv {
    pub fn new(index: usize, shared: &Shared) -> Result<Self, EnvError> {
        let c = &shared.config;
        let mut rng = ChaCha8Rng::seed_from_u64(c.seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let (body_slot, (robot, model)) = match &shared.robots {
            RobotSource::Sampled { pool, resample } => {
                let slot = if *resample { rng.random_range(0..pool.len()) } else { index };
                (Some(slot), pool.get(slot, &shared.world_mjcf)?)
            }
            RobotSource::Fixed(robot) => (None, (robot.clone(), robot.compile(&shared.world_mjcf)?)),
        };
        let (sim, geoms) = bind(&robot, &model, &shared.terrain)?;
        let (level, column, tile) = match &shared.terrain {
            TerrainSource::Curriculum(cur) => {
                let column = index % cur.config.columns;
                let level = cur.initial_level(&mut rng);
                (level, column, cur.tile(level, column).clone())
            }
            TerrainSource::Fixed(spec) => (0, 0, Tile::generate(spec.kind, spec.difficulty, &mut rng)),
            TerrainSource::World { .. } => (0, 0, Tile::generate(TerrainKind::Flat, 0.0, &mut rng)),
        };
        let base_mass = sim.sim().model().body_mass()[sim.base_body()];
        let max_steps = (c.episode_seconds / policy_dt(c)).round() as usize;
        let mut env = Self {
            index,
            rng,
            robot,
            body_slot,
            sim,
            geoms,
            tile,
            level,
            column,
            base_mass,
            max_steps,
            command_scale: 1.0,
            gait_frequency: 0.0,
            ep: Episode {
                history: vec![vec![0.0; FRAME]; c.history + 1],
                gain_factors: (1.0, 1.0),
                ..Episode::default()
            },
        };
        env.write_tile();
        env.reset(shared)?;
        if c.randomize_start {
            env.ep.step = env.rng.random_range(0..env.max_steps);
            env.ep.start_step = env.ep.step;
        }
        Ok(env)
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn level(&self) -> usize {
        self.level
    }

    pub fn robot_sim(&self) -> &RobotSim {
        &self.sim
    }

    pub fn robot_sim_mut(&mut self) -> &mut RobotSim {
        &mut self.sim
    }

    pub fn command(&self) -> [f64; 3] {
        self.ep.command
    }

    /// The gait clock's phase in [0, 1), as the next observation shows it.
    pub fn phase(&self) -> f64 {
        self.ep.phase
    }

    /// This body's command scale (√(leg / reference leg)): its speed range is the config's
    /// times this.
    pub fn command_scale(&self) -> f64 {
        self.command_scale
    }

    /// Replaces the command (the navigation stack drives the robot this way); it then holds
    /// until the next resample, which callers can push back with a long `resample_seconds`.
    pub fn set_command(&mut self, command: [f64; 3]) {
        self.ep.command = command;
    }

    /// Switches to the pool's body in `slot` (compiled with the world the first time).
    fn use_body(&mut self, shared: &Shared, slot: usize) -> Result<(), EnvError> {
        let RobotSource::Sampled { pool, .. } = &shared.robots else {
            return Err(EnvError::Invalid("a body slot without a body pool".into()));
        };
        let (robot, model) = pool.get(slot, &shared.world_mjcf)?;
        self.robot = robot;
        let (sim, geoms) = bind(&self.robot, &model, &shared.terrain)?;
        self.sim = sim;
        self.geoms = geoms;
        self.body_slot = Some(slot);
        self.base_mass = self.sim.sim().model().body_mass()[self.sim.base_body()];
        self.write_tile();
        Ok(())
    }

    /// Writes this episode's friction, payload, gain factors and joint losses into the model and the PD.
    fn apply_domain(&mut self) {
        for g in 0..self.geoms.world.len() {
            self.sim.sim_mut().set_geom_friction(g, self.ep.friction);
        }
        let base = self.sim.base_body();
        let mass = (self.base_mass + self.ep.payload).max(0.1 * self.base_mass);
        self.sim.sim_mut().set_body_mass(base, mass);
        for i in 0..12 {
            self.sim.kp[i] = self.robot.kp[i] * self.ep.gain_factors.0;
            self.sim.kd[i] = self.robot.kd[i] * self.ep.gain_factors.1;
        }
        self.sim.set_joint_losses(&self.robot, self.ep.joint_losses.0, self.ep.joint_losses.1);
        if let Some(s) = self.ep.foot_softness {
            // From MuJoCo's default impedance to the rubber foot's; the foot's weight in the mix
            // makes its own impedance, not the ground's, count (a file's foot priority does the
            // same for its own feet).
            let solimp = [0.9 - 0.885 * s, 0.95 + 0.05 * s, 0.001 + 0.03 * s, 0.5, 2.0];
            for &foot in &self.geoms.feet {
                self.sim.sim_mut().set_geom_impedance(foot, solimp, 1e3);
            }
        }
    }

    /// Everything the next steps depend on, for exact resume.
    pub fn snapshot(&self, shared: &Shared) -> EnvState {
        EnvState {
            rng: (self.rng.get_seed(), self.rng.get_stream(), self.rng.get_word_pos()),
            body_slot: self.body_slot,
            level: self.level,
            column: self.column,
            tile: matches!(shared.terrain, TerrainSource::Fixed(_)).then(|| self.tile.clone()),
            physics: self.sim.sim().integration_state(),
            episode: self.ep.clone(),
        }
    }

    /// Puts this environment back into a [`LocoEnv::snapshot`]'s state.
    pub fn restore(&mut self, shared: &Shared, s: &EnvState) -> Result<(), EnvError> {
        if s.episode.history.len() != self.ep.history.len() || s.episode.history.iter().any(|f| f.len() != FRAME) {
            return Err(EnvError::Invalid("the saved observation history has another length".into()));
        }
        let mut rng = ChaCha8Rng::from_seed(s.rng.0);
        rng.set_stream(s.rng.1);
        rng.set_word_pos(s.rng.2);
        self.rng = rng;
        if let Some(slot) = s.body_slot {
            self.use_body(shared, slot)?;
        }
        self.level = s.level;
        self.column = s.column;
        self.tile = match (&shared.terrain, &s.tile) {
            (TerrainSource::Curriculum(cur), _) => cur.tile(s.level, s.column).clone(),
            (TerrainSource::Fixed(_), Some(tile)) => tile.clone(),
            (TerrainSource::Fixed(_), None) => return Err(EnvError::Invalid("the saved state has no tile".into())),
            (TerrainSource::World { .. }, _) => self.tile.clone(),
        };
        self.write_tile();
        self.ep = s.episode.clone();
        self.apply_domain();
        self.sim.sim_mut().set_integration_state(&s.physics).map_err(RobotError::from)?;
        self.set_gait_scales(&shared.config);
        Ok(())
    }

    /// Command ranges and gait frequency for this body's legs (Froude scaling).
    fn set_gait_scales(&mut self, c: &EnvConfig) {
        let leg = self.robot.thigh_length + self.robot.calf_length;
        self.command_scale = (leg / c.commands.reference_leg_m).sqrt();
        self.gait_frequency = c.rewards.gait_frequency / self.command_scale;
    }

    fn write_tile(&mut self) {
        if let Some(hfield) = self.geoms.hfield {
            let data = elevations(&self.tile);
            self.sim.sim_mut().set_hfield(hfield, &data);
        }
    }

    /// Starts a new episode: a new body if bodies are resampled, the tile of the current level,
    /// randomized friction, payload and gains, the robot standing at the tile's centre.
    pub fn reset(&mut self, shared: &Shared) -> Result<(), EnvError> {
        let c = &shared.config;
        if let RobotSource::Sampled { pool, resample: true } = &shared.robots {
            let slot = self.rng.random_range(0..pool.len());
            self.use_body(shared, slot)?;
        }
        match &shared.terrain {
            TerrainSource::Curriculum(cur) => {
                let tile = cur.tile(self.level, self.column);
                if *tile != self.tile {
                    self.tile = tile.clone();
                    self.write_tile();
                }
            }
            TerrainSource::Fixed(spec) => {
                self.tile = Tile::generate(spec.kind, spec.difficulty, &mut self.rng);
                self.write_tile();
            }
            TerrainSource::World { .. } => {}
        }
        let d = &c.domain;
        self.ep.friction = uniform(&mut self.rng, d.friction);
        self.ep.payload = uniform(&mut self.rng, d.payload);
        self.ep.gain_factors = (uniform(&mut self.rng, d.gain_factor), uniform(&mut self.rng, d.gain_factor));
        self.ep.joint_losses = (uniform(&mut self.rng, d.joint_damping), uniform(&mut self.rng, d.joint_friction));
        // Drawn only where enabled, so that runs without it draw what they always drew.
        self.ep.foot_softness = (d.foot_softness[1] > 0.0).then(|| uniform(&mut self.rng, d.foot_softness));
        self.apply_domain();

        let (xy, yaw) = match shared.terrain {
            TerrainSource::World { start, yaw } => (start, yaw),
            _ => ([self.rng.random_range(-0.3..0.3), self.rng.random_range(-0.3..0.3)], self.rng.random_range(-PI..PI)),
        };
        let ground = self.tile.height_at(xy[0], xy[1]);
        self.sim.reset_standing(xy, yaw, ground + 0.02);
        self.ep.start_xy = xy;
        self.ep.window_xy = xy;
        self.ep.path_m = 0.0;
        self.ep.farthest_m = 0.0;
        self.ep.trunk_contact_run = 0;
        self.ep.trunk_contact_steps = 0;

        self.set_gait_scales(c);
        self.ep.phase = self.rng.random_range(0.0..1.0);
        self.resample_command(c);
        self.ep.step = 0;
        self.ep.start_step = 0;
        self.ep.next_command = policy_steps(c.commands.resample_seconds, c);
        self.ep.next_push = policy_steps(uniform(&mut self.rng, d.push_interval), c);
        self.ep.actions = [[0.0; 12]; 3];
        self.ep.prev_joint_vel = [0.0; 12];
        self.ep.commanded_m = 0.0;
        self.ep.air_time = [0.0; 4];
        self.ep.terms = [0.0; NUM_TERMS];
        self.ep.return_ = 0.0;
        self.ep.tracking_error = [0.0; 3];
        self.ep.last = self.reward_state(c);
        let frame = self.frame(c, true);
        for h in &mut self.ep.history {
            h.copy_from_slice(&frame);
        }
        Ok(())
    }

    fn resample_command(&mut self, c: &EnvConfig) {
        let cc = &c.commands;
        let s = self.command_scale;
        if self.rng.random_bool(cc.zero_probability.clamp(0.0, 1.0)) {
            self.ep.command = [0.0; 3];
            return;
        }
        // A speed of at least `vx_min_fraction` of the range, either way: standing still must
        // not pay as well as moving.
        let moving = |rng: &mut ChaCha8Rng| {
            let share = rng.random_range(cc.vx_min_fraction.min(1.0)..=1.0);
            if rng.random_bool(0.5) { share } else { -share }
        };
        // Drawn only where turning is asked for, so that runs without it draw as they always did.
        if cc.turn_probability > 0.0 && self.rng.random_bool(cc.turn_probability.min(1.0)) {
            self.ep.command = [0.0, 0.0, moving(&mut self.rng) * cc.wz_max * s];
            return;
        }
        self.ep.command = [
            moving(&mut self.rng) * cc.vx_max * s,
            self.rng.random_range(-1.0..=1.0) * cc.vy_max * s,
            self.rng.random_range(-1.0..=1.0) * cc.wz_max * s,
        ];
    }

    /// One policy step. Writes the new observations and returns the reward and, when the
    /// episode ended, how (the environment has then already started the next one).
    pub fn step(
        &mut self,
        shared: &Shared,
        action: &[f32],
        actor_obs: &mut [f32],
        critic_obs: &mut [f32],
    ) -> Result<(f64, Option<EpisodeInfo>), EnvError> {
        let c = &shared.config;
        if action[..12].iter().any(|v| !v.is_finite()) {
            let info = self.finish(shared, Ending::BadAction);
            self.reset(shared)?;
            self.write_observations(c, actor_obs, critic_obs);
            return Ok((0.0, Some(info)));
        }
        let noise = Normal::new(0.0, c.domain.action_noise.max(0.0)).expect("a valid standard deviation");
        let mut a = [0.0; 12];
        for i in 0..12 {
            a[i] = f64::from(action[i]).clamp(-c.action_clip, c.action_clip) + noise.sample(&mut self.rng);
        }
        self.ep.actions = [a, self.ep.actions[0], self.ep.actions[1]];
        let default = self.robot.default_pose;
        let targets: [f64; 12] = std::array::from_fn(|i| default[i] + c.action_scale * a[i]);

        let mut diverged = false;
        for _ in 0..c.decimation {
            if self.sim.step(&targets).is_err() {
                diverged = true;
                break;
            }
        }
        let dt = policy_dt(c);
        let (reward, ending) = if diverged {
            (0.0, Some(Ending::Diverged))
        } else {
            self.ep.phase = (self.ep.phase + self.gait_frequency * dt).rem_euclid(1.0);
            let state = self.reward_state(c);
            let tilted = tilt(self.sim.base_quat()) > FALL_TILT;
            let touching = self.base_touches_ground();
            self.ep.trunk_contact_run = if touching { self.ep.trunk_contact_run + 1 } else { 0 };
            self.ep.trunk_contact_steps += usize::from(touching);
            let resting = touching && self.ep.trunk_contact_run as f64 * dt >= c.trunk_rest_seconds;
            let fell = tilted || resting;
            let mut state = state;
            state.fell = fell;
            // A trunk that brushes the ground and goes on is priced like any other body part's contact.
            state.collision |= touching && !fell;
            let terms = rewards::terms(&state, &c.rewards);
            let weights = rewards::weights(&c.rewards);
            let mut reward = 0.0;
            for k in 0..NUM_TERMS {
                let r = terms[k] * weights[k] * dt;
                self.ep.terms[k] += r;
                if k != rewards::FALL {
                    reward += r;
                }
            }
            // Clipping keeps living worth at least as much as dying; the fall penalty comes
            // after it, as in legged_gym, or it would be clipped away too.
            if c.rewards.only_positive {
                reward = reward.max(0.0);
            }
            reward += terms[rewards::FALL] * weights[rewards::FALL] * dt;
            for k in 0..3 {
                let actual = if k < 2 { state.lin_vel[k] } else { state.ang_vel[2] };
                self.ep.tracking_error[k] += (self.ep.command[k] - actual).abs();
            }
            self.ep.commanded_m += self.ep.command[0].hypot(self.ep.command[1]) * dt;
            self.ep.last = state;
            self.ep.step += 1;
            let p = self.sim.base_pos();
            self.ep.farthest_m = self.ep.farthest_m.max(planar_distance(p, self.ep.start_xy));
            if (self.ep.step - self.ep.start_step).is_multiple_of(PATH_WINDOW_STEPS) {
                self.ep.path_m += planar_distance(p, self.ep.window_xy);
                self.ep.window_xy = [p[0], p[1]];
            }
            if self.ep.step == self.ep.next_push {
                let v = c.domain.push_velocity;
                let dv = [self.rng.random_range(-v..=v), self.rng.random_range(-v..=v), 0.0];
                self.sim.push(dv);
                self.ep.next_push += policy_steps(uniform(&mut self.rng, c.domain.push_interval), c);
            }
            if self.ep.step >= self.ep.next_command {
                self.resample_command(c);
                self.ep.next_command += policy_steps(c.commands.resample_seconds, c);
            }
            let ending = if fell {
                Some(Ending::Fell)
            } else if self.ep.step >= self.max_steps {
                Some(Ending::TimedOut)
            } else {
                None
            };
            (reward, ending)
        };
        self.ep.return_ += reward;

        let info = match ending {
            Some(ending) => {
                let info = self.finish(shared, ending);
                self.reset(shared)?;
                Some(info)
            }
            None => {
                let frame = self.frame(c, true);
                self.ep.history.rotate_right(1);
                self.ep.history[0].copy_from_slice(&frame);
                None
            }
        };
        self.write_observations(c, actor_obs, critic_obs);
        Ok((reward, info))
    }

    /// Writes the current observations (the actor's with its history, the critic's).
    pub fn observe(&mut self, shared: &Shared, actor_obs: &mut [f32], critic_obs: &mut [f32]) {
        self.write_observations(&shared.config, actor_obs, critic_obs);
    }

    fn finish(&mut self, shared: &Shared, ending: Ending) -> EpisodeInfo {
        let p = self.sim.base_pos();
        let walked = planar_distance(p, self.ep.start_xy);
        let path_m = self.ep.path_m + planar_distance(p, self.ep.window_xy);
        let steps = (self.ep.step - self.ep.start_step).max(1);
        let next_level = match &shared.terrain {
            TerrainSource::Curriculum(cur) if !matches!(ending, Ending::Diverged | Ending::BadAction) => {
                let walk = Walk {
                    end: walked,
                    farthest: self.ep.farthest_m.max(walked),
                    path: path_m,
                    commanded: self.ep.commanded_m,
                };
                cur.next_level(self.level, walk, &mut self.rng)
            }
            _ => self.level,
        };
        let info = EpisodeInfo {
            env: self.index,
            ending,
            steps,
            return_: self.ep.return_,
            terms: self.ep.terms,
            tracking_error: self.ep.tracking_error.map(|e| e / steps as f64),
            walked_m: walked,
            path_m,
            commanded_m: self.ep.commanded_m,
            trunk_contact_s: self.ep.trunk_contact_steps as f64 * policy_dt(&shared.config),
            level: self.level,
            next_level,
            terrain: self.tile.kind.name(),
            robot: self.robot.name.clone(),
        };
        self.level = next_level;
        info
    }

    fn base_touches_ground(&self) -> bool {
        let g = &self.geoms;
        self.sim.sim().contacts().any(|(a, b)| (g.ground[a] && g.base[b]) || (g.ground[b] && g.base[a]))
    }

    /// Reads everything the rewards need from the simulation after a step.
    fn reward_state(&mut self, c: &EnvConfig) -> RewardState {
        let dt = policy_dt(c);
        let g = &self.geoms;
        let sim = self.sim.sim();
        let mut foot_force = [0.0; 4];
        let mut foot_force_xyz = [[0.0; 3]; 4];
        let mut collision = false;
        for (a, b, f) in sim.contact_forces() {
            let (world, robot) = if g.world[a] { (a, b) } else { (b, a) };
            if !g.world[world] || g.world[robot] {
                continue;
            }
            match g.feet.iter().position(|&foot| foot == robot) {
                Some(i) => {
                    foot_force[i] += norm(f);
                    for k in 0..3 {
                        foot_force_xyz[i][k] += f[k];
                    }
                }
                None => collision |= !g.base[robot],
            }
        }
        let foot_contact = foot_force.map(|f| f > 1e-3);
        let foot_stumble = foot_force_xyz.map(|f| f[0].hypot(f[1]) > 2.0 * f[2].abs());
        let foot_clearance: [f64; 4] = std::array::from_fn(|i| {
            let p = sim.geom_pos(g.feet[i]);
            p[2] - self.robot.feet[i].radius - self.tile.height_at(p[0], p[1])
        });
        let foot_speed_xy = g.feet.map(|foot| {
            let v = sim.geom_lin_vel(foot);
            v[0].hypot(v[1])
        });
        let mut air_time_at_touchdown = [0.0; 4];
        for i in 0..4 {
            if foot_contact[i] {
                air_time_at_touchdown[i] = if self.ep.air_time[i] > 0.0 { self.ep.air_time[i] + dt } else { 0.0 };
                self.ep.air_time[i] = 0.0;
            } else {
                self.ep.air_time[i] += dt;
            }
        }
        let joint_vel = self.sim.joint_vel();
        let joint_acc: [f64; 12] = std::array::from_fn(|i| (joint_vel[i] - self.ep.prev_joint_vel[i]) / dt);
        self.ep.prev_joint_vel = joint_vel;
        let standing = self.ep.command.iter().all(|v| v.abs() < 1e-9);
        RewardState {
            command: self.ep.command,
            lin_vel: self.sim.base_lin_vel(),
            ang_vel: self.sim.base_ang_vel(),
            projected_gravity: projected_gravity(self.sim.base_quat()),
            joint_pos: self.sim.joint_pos(),
            default_pose: self.robot.default_pose,
            joint_acc,
            torques: *self.sim.torques(),
            actions: self.ep.actions,
            foot_force,
            foot_speed_xy,
            foot_contact,
            desired_contact: if standing { [1.0; 4] } else { rewards::trot_contact(self.ep.phase) },
            air_time_at_touchdown,
            foot_clearance,
            swing_height: c.rewards.swing_height_fraction * (self.robot.thigh_length + self.robot.calf_length),
            foot_stumble,
            collision,
            fell: false,
        }
    }

    fn frame(&mut self, c: &EnvConfig, noisy: bool) -> [f32; FRAME] {
        let o = &c.observation;
        let level = if noisy { o.level } else { 0.0 };
        let rng = &mut self.rng;
        let mut noise = |kind: NoiseKind| {
            let scale = level
                * match kind {
                    NoiseKind::LinVel => o.lin_vel,
                    NoiseKind::AngVel => o.ang_vel,
                    NoiseKind::Gravity => o.gravity,
                    NoiseKind::JointPos => o.joint_pos,
                    NoiseKind::JointVel => o.joint_vel,
                };
            if scale > 0.0 { rng.random_range(-1.0..=1.0) * scale } else { 0.0 }
        };
        let s = &self.ep.last;
        let input = FrameInput {
            lin_vel: s.lin_vel,
            ang_vel: s.ang_vel,
            gravity: s.projected_gravity,
            joint_offset: std::array::from_fn(|i| s.joint_pos[i] - s.default_pose[i]),
            joint_vel: self.ep.prev_joint_vel,
            command: self.ep.command,
            last_action: &self.ep.actions[0],
            phase: self.ep.phase,
        };
        let mut out = [0f32; FRAME];
        write_frame(&mut out, &input, &mut noise);
        out
    }

    fn write_observations(&mut self, c: &EnvConfig, actor: &mut [f32], critic: &mut [f32]) {
        for (h, frame) in self.ep.history.iter().enumerate() {
            actor[h * FRAME..(h + 1) * FRAME].copy_from_slice(frame);
        }
        let clean = self.frame(c, false);
        critic[..FRAME].copy_from_slice(&clean);
        let mut p = FRAME;
        let mut put = |v: f64| {
            critic[p] = v as f32;
            p += 1;
        };
        let morphology = self.robot.morphology.map(|m| m.to_array()).unwrap_or([f64::NAN; 12]);
        for (v, r) in morphology.iter().zip(RANGES) {
            put(if v.is_finite() { 2.0 * (v - r.min) / (r.max - r.min) - 1.0 } else { 0.0 });
        }
        put(self.ep.friction);
        put(self.ep.payload);
        put(self.ep.gain_factors.0);
        put(self.ep.gain_factors.1);
        for contact in self.ep.last.foot_contact {
            put(f64::from(u8::from(contact)));
        }
        let sim = self.sim.sim();
        let q = self.sim.base_quat();
        for (i, &foot) in self.geoms.feet.iter().enumerate() {
            let f = sim.geom_pos(foot);
            let bottom = f[2] - self.robot.feet[i].radius;
            for dx in [-0.1, 0.0, 0.1] {
                for dy in [-0.1, 0.0, 0.1] {
                    // Offsets in the base's heading frame, so "ahead of the foot" means ahead.
                    let o = rotate(q, [dx, dy, 0.0]);
                    put(bottom - self.tile.height_at(f[0] + o[0], f[1] + o[1]));
                }
            }
        }
        let b = self.sim.base_pos();
        let under = self.tile.height_at(b[0], b[1]);
        put(b[2] - under);
        if c.critic_height_scan {
            let yaw = heading(q);
            let (cos, sin) = (yaw.cos(), yaw.sin());
            for ahead in HEIGHT_SCAN_AHEAD {
                for left in HEIGHT_SCAN_ACROSS {
                    let (x, y) = (b[0] + ahead * cos - left * sin, b[1] + ahead * sin + left * cos);
                    put(HEIGHT_SCAN_SCALE * (self.tile.height_at(x, y) - under));
                }
            }
        }
        debug_assert_eq!(p, critic_size(c.critic_height_scan));
    }
}
