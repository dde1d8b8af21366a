//! Watching a policy: a chase-camera GIF of one robot following a fixed command, and a plot of
//! commanded against actual velocity beside it.

use std::path::{Path, PathBuf};

use quadnav_env::VecEnv;
use quadnav_physics::render::Renderer;
use quadnav_rl::Policy;

use crate::LocoError;
use crate::eval::{eval_config, policy_env_config};
use crate::task::layout;

/// Frames are rendered every this many policy steps (50 Hz / 2 = 25 frames per second).
const FRAME_EVERY: usize = 2;
const WIDTH: u32 = 320;
const HEIGHT: u32 = 240;

pub struct PlayReport {
    pub gif: PathBuf,
    pub plot: PathBuf,
    pub fell: bool,
    /// Mean |command - actual| over the run, vx, vy, wz.
    pub tracking_error: [f64; 3],
}

pub fn play(
    policy_path: &Path,
    robot: &str,
    terrain: &str,
    command: [f64; 3],
    seconds: f64,
    seed: u64,
    out: &Path,
) -> Result<PlayReport, LocoError> {
    let mut config = eval_config(&policy_env_config(policy_path)?, robot, terrain, seed, 1);
    config.commands.resample_seconds = 1e9;
    config.episode_seconds = seconds + 1.0;
    config.observation.level = 0.0;
    config.domain.action_noise = 0.0;
    let mut env = VecEnv::new(config)?;
    let policy = Policy::load(policy_path, Some(&layout(&env)))?;
    env.envs_mut()[0].set_command(command);
    let mut gif = GifWriter::create(out, WIDTH, HEIGHT, 50 / FRAME_EVERY)?;
    let mut renderer = Renderer::new(env.envs()[0].robot_sim().sim(), WIDTH, HEIGHT)
        .map_err(quadnav_robots::RobotError::from)
        .map_err(quadnav_env::EnvError::from)?;
    let steps = (seconds / 0.02).round() as usize;
    let mut trace: Vec<[f64; 7]> = Vec::with_capacity(steps);
    let mut fell = false;
    for step in 0..steps {
        let actions = policy.act(&env.actor_obs)?;
        env.step(&actions)?;
        if let Some(info) = env.finished.first() {
            fell = info.ending == quadnav_env::Ending::Fell;
            break;
        }
        let e = &mut env.envs_mut()[0];
        let (v, w) = (e.robot_sim().base_lin_vel(), e.robot_sim().base_ang_vel());
        trace.push([step as f64 * 0.02, command[0], v[0], command[1], v[1], command[2], w[2]]);
        if step % FRAME_EVERY == 0 {
            let (body, distance) = (e.robot_sim().base_body(), 1.0 + 4.0 * e.robot().standing_height);
            let rgb = renderer
                .chase(e.robot_sim_mut().sim_mut(), body, distance, 135.0, -20.0)
                .map_err(quadnav_robots::RobotError::from)
                .map_err(quadnav_env::EnvError::from)?;
            gif.frame(&rgb)?;
        }
    }
    drop(gif);
    let plot = out.with_extension("png");
    velocity_plot(&trace, &plot)?;
    let n = trace.len().max(1) as f64;
    let err = |c: usize, a: usize| trace.iter().map(|t| (t[c] - t[a]).abs()).sum::<f64>() / n;
    Ok(PlayReport { gif: out.to_path_buf(), plot, fell, tracking_error: [err(1, 2), err(3, 4), err(5, 6)] })
}

/// An animated GIF written frame by frame (RGB, rows top to bottom), looping.
pub struct GifWriter {
    encoder: gif::Encoder<std::io::BufWriter<std::fs::File>>,
    path: PathBuf,
    width: u16,
    height: u16,
    delay: u16,
}

impl GifWriter {
    pub fn create(path: &Path, width: u32, height: u32, frames_per_second: usize) -> Result<Self, LocoError> {
        let err = |e: &dyn std::fmt::Display| LocoError::Io(path.display().to_string(), e.to_string());
        let file = std::fs::File::create(path).map_err(|e| err(&e))?;
        let mut encoder =
            gif::Encoder::new(std::io::BufWriter::new(file), width as u16, height as u16, &[]).map_err(|e| err(&e))?;
        encoder.set_repeat(gif::Repeat::Infinite).map_err(|e| err(&e))?;
        let delay = (100 / frames_per_second.max(1)) as u16;
        Ok(Self { encoder, path: path.to_path_buf(), width: width as u16, height: height as u16, delay })
    }

    pub fn frame(&mut self, rgb: &[u8]) -> Result<(), LocoError> {
        let mut frame = gif::Frame::from_rgb_speed(self.width, self.height, rgb, 10);
        frame.delay = self.delay;
        self.encoder.write_frame(&frame).map_err(|e| LocoError::Io(self.path.display().to_string(), e.to_string()))
    }
}

/// Commanded against actual velocity, one panel per axis; the trace is kept as CSV beside it.
fn velocity_plot(trace: &[[f64; 7]], out: &Path) -> Result<(), LocoError> {
    let csv = out.with_extension("csv");
    let mut text = String::from("t,vx_command,vx,vy_command,vy,wz_command,wz\n");
    for t in trace {
        text += &t.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(",");
        text.push('\n');
    }
    std::fs::write(&csv, text).map_err(|e| LocoError::Io(csv.display().to_string(), e.to_string()))?;
    crate::plot::plot_columns(
        &csv,
        "t",
        &[
            ("vx (m/s): actual blue, command red", &["vx", "vx_command"]),
            ("vy (m/s): actual blue, command red", &["vy", "vy_command"]),
            ("yaw rate (rad/s): actual blue, command red", &["wz", "wz_command"]),
        ],
        out,
    )
}
