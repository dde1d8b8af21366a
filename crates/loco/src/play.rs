//! Watching a policy: a chase-camera video (GIF or MP4) of one robot following a fixed command,
//! and a plot of commanded against actual velocity beside it.

use std::path::{Path, PathBuf};

use quadnav_env::VecEnv;
use quadnav_physics::render::Renderer;
use quadnav_rl::Policy;

use crate::LocoError;
use crate::eval::{eval_config, policy_env_config};
use crate::task::layout;
use crate::video::{VideoFormat, VideoOptions, VideoWriter};

/// The policy's rate, the fastest a video of it can usefully run.
const POLICY_HZ: usize = 50;

/// `play`'s video unless told otherwise: a GIF of 320 × 240 at 25 frames per second.
pub const DEFAULT_VIDEO: VideoOptions =
    VideoOptions { format: VideoFormat::Gif, width: 320, height: 240, frames_per_second: 25 };

/// Policy steps between frames for a video of `frames_per_second`, at least one: the video
/// then plays at `POLICY_HZ / steps` frames per second, in real time.
pub fn steps_per_frame(frames_per_second: usize) -> usize {
    (POLICY_HZ as f64 / frames_per_second.max(1) as f64).round().max(1.0) as usize
}

pub struct PlayReport {
    pub video: PathBuf,
    pub plot: PathBuf,
    pub fell: bool,
    /// Mean |command - actual| over the run, vx, vy, wz.
    pub tracking_error: [f64; 3],
}

/// What to watch: a policy on a robot and terrain under a fixed command.
pub struct PlaySetup<'a> {
    pub policy: &'a Path,
    /// go2, a1, seed:N or a robot file
    pub robot: &'a str,
    pub terrain: &'a str,
    pub command: [f64; 3],
    pub seconds: f64,
    pub seed: u64,
}

/// One environment of the evaluation setting without noise, holding the command, and the policy.
fn play_env(setup: &PlaySetup) -> Result<(VecEnv, Policy), LocoError> {
    let mut config = eval_config(&policy_env_config(setup.policy)?, setup.robot, setup.terrain, setup.seed, 1);
    config.commands.resample_seconds = 1e9;
    config.episode_seconds = setup.seconds + 1.0;
    config.observation.level = 0.0;
    config.domain.action_noise = 0.0;
    let mut env = VecEnv::new(config)?;
    let policy = Policy::load(setup.policy, Some(&layout(&env)))?;
    env.envs_mut()[0].set_command(setup.command);
    Ok((env, policy))
}

/// Renders `setup` into a video at `out`, with the velocity plot (.png) and its trace (.csv)
/// beside it.
pub fn play(setup: &PlaySetup, video: &VideoOptions, out: &Path) -> Result<PlayReport, LocoError> {
    let (mut env, policy) = play_env(setup)?;
    let (command, seconds) = (setup.command, setup.seconds);
    let every = steps_per_frame(video.frames_per_second);
    let mut writer = VideoWriter::create(out, &VideoOptions { frames_per_second: POLICY_HZ / every, ..*video })?;
    let mut renderer = Renderer::new(env.envs()[0].robot_sim().sim(), video.width, video.height)
        .map_err(quadnav_robots::RobotError::from)
        .map_err(quadnav_env::EnvError::from)?;
    let steps = (seconds / 0.02).round() as usize;
    let mut trace: Vec<[f64; 7]> = Vec::with_capacity(steps);
    let mut fell = false;
    for step in 0..steps {
        let actions = policy.act(&env.actor_obs);
        env.step(&actions)?;
        if let Some(info) = env.finished.first() {
            fell = info.ending == quadnav_env::Ending::Fell;
            break;
        }
        let e = &mut env.envs_mut()[0];
        let (v, w) = (e.robot_sim().base_lin_vel(), e.robot_sim().base_ang_vel());
        trace.push([step as f64 * 0.02, command[0], v[0], command[1], v[1], command[2], w[2]]);
        if step % every == 0 {
            let (body, distance) = (e.robot_sim().base_body(), 1.0 + 4.0 * e.robot().standing_height);
            let rgb = renderer
                .chase(e.robot_sim_mut().sim_mut(), body, distance, 135.0, -20.0)
                .map_err(quadnav_robots::RobotError::from)
                .map_err(quadnav_env::EnvError::from)?;
            writer.frame(&rgb)?;
        }
    }
    writer.finish()?;
    let plot = out.with_extension("png");
    velocity_plot(&trace, &plot)?;
    let n = trace.len().max(1) as f64;
    let err = |c: usize, a: usize| trace.iter().map(|t| (t[c] - t[a]).abs()).sum::<f64>() / n;
    Ok(PlayReport { video: out.to_path_buf(), plot, fell, tracking_error: [err(1, 2), err(3, 4), err(5, 6)] })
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

/// How a run in the viewer ended.
pub struct WatchReport {
    pub seconds: f64,
    pub fell: bool,
}

/// Runs `setup` in MuJoCo's interactive viewer, in real time, until it ends or the window closes.
#[cfg(feature = "viewer")]
pub fn watch(setup: &PlaySetup) -> Result<WatchReport, LocoError> {
    use quadnav_physics::viewer::Viewer;
    let viewer_error = |e: quadnav_physics::PhysicsError| LocoError::Invalid(e.to_string());
    let (mut env, policy) = play_env(setup)?;
    let mut viewer = Viewer::open(env.envs()[0].robot_sim().sim()).map_err(viewer_error)?;
    let start = std::time::Instant::now();
    let steps = (setup.seconds / 0.02).round() as usize;
    for step in 0..steps {
        let actions = policy.act(&env.actor_obs);
        env.step(&actions)?;
        if let Some(info) = env.finished.first() {
            return Ok(WatchReport { seconds: step as f64 * 0.02, fell: info.ending == quadnav_env::Ending::Fell });
        }
        let open = viewer.show(env.envs_mut()[0].robot_sim_mut().sim_mut()).map_err(viewer_error)?;
        if !open {
            return Ok(WatchReport { seconds: step as f64 * 0.02, fell: false });
        }
        let due = std::time::Duration::from_secs_f64((step + 1) as f64 * 0.02);
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    Ok(WatchReport { seconds: setup.seconds, fell: false })
}

/// Without the `viewer` feature there is no viewer to open: says how to get one.
#[cfg(not(feature = "viewer"))]
pub fn watch(_setup: &PlaySetup) -> Result<WatchReport, LocoError> {
    Err(LocoError::Invalid(
        "this quadnav was built without the viewer: build it with `cargo build --release -p quadnav-cli --features viewer`"
            .into(),
    ))
}
