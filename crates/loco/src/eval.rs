//! Evaluating a policy: episodes in parallel on a named robot and terrain, success rate (the
//! terrain traversed without falling), no-fall rate and velocity tracking error per axis (paper
//! Table 3's metrics).

use std::path::Path;
use std::time::Instant;

use quadnav_env::{Ending, EnvConfig, EpisodeInfo, VecEnv};
use quadnav_rl::Policy;
use quadnav_training_tools::Checkpoint;
use serde::Serialize;

use crate::LocoError;
use crate::task::layout;

#[derive(Clone, Debug, Serialize)]
pub struct Vte {
    pub vx: f64,
    pub vy: f64,
    pub wz: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalResult {
    pub robot: String,
    pub terrain: String,
    pub episodes: usize,
    /// Episodes that traversed the terrain: no fall, and a path of at least half what the
    /// commands asked for, capped at [`TRAVERSE_CAP_M`] (see [`traversed`]).
    pub success_rate: f64,
    /// Episodes without a fall (the paper's "success" read literally: standing still passes).
    pub no_fall_rate: f64,
    /// Episodes that traversed the terrain with the trunk never touching the ground: the
    /// success of legged_gym's stricter fall, where any touch ends the episode.
    pub untouched_success_rate: f64,
    /// Episodes in which the trunk touched the ground at least once.
    pub trunk_contact_rate: f64,
    /// Mean time the trunk touched the ground in an episode that traversed, s: brushes at a
    /// step's edge are a fraction of a second, a trunk dragged up the stairs far longer.
    pub trunk_contact_s_traversed: f64,
    /// Mean |command - actual| over all evaluated time, m/s and rad/s.
    pub vte: Vte,
    /// Episodes restarted because MuJoCo diverged (not counted in either direction).
    pub diverged: usize,
    /// Episodes the policy ended with non-finite actions: counted, as failures.
    pub bad_actions: usize,
    pub seconds: f64,
}

impl EvalResult {
    /// One line for a terminal.
    pub fn summary(&self) -> String {
        format!(
            "{} on {}: success (traversed) {:.1} %, no fall {:.1} %, with the trunk never touching {:.1} % over {} episodes, VTE vx {:.3} vy {:.3} m/s, wz {:.3} rad/s ({:.1} s)",
            self.robot,
            self.terrain,
            100.0 * self.success_rate,
            100.0 * self.no_fall_rate,
            100.0 * self.untouched_success_rate,
            self.episodes,
            self.vte.vx,
            self.vte.vy,
            self.vte.wz,
            self.seconds
        )
    }
}

/// How long the trunk may rest on the ground before an evaluated robot has fallen, s: the
/// paper's fall is a tilt past 60°, and a robot lying on its belly for a second has fallen too.
pub const EVAL_TRUNK_REST_S: f64 = 1.0;

/// The environment a policy was trained with, turned into an evaluation setting: the named
/// robot (`random`: bodies drawn from the paper's ranges with `seed`, which training never
/// uses), the named terrain, no pushes, no payload, nominal gains and friction, the body's own
/// joint damping, friction loss and feet, the paper's fall ([`EVAL_TRUNK_REST_S`]); observation
/// and action noise as in training.
pub fn eval_config(policy_env: &EnvConfig, robot: &str, terrain: &str, seed: u64, envs: usize) -> EnvConfig {
    let mut c = policy_env.clone();
    c.num_envs = envs;
    c.seed = seed;
    c.robots = if robot == "random" { "sampled".into() } else { robot.into() };
    c.terrain = terrain.into();
    c.randomize_start = false;
    c.domain.push_interval = [1e9, 1e9];
    c.domain.payload = [0.0, 0.0];
    c.domain.gain_factor = [1.0, 1.0];
    c.domain.friction = [1.0, 1.0];
    c.domain.joint_damping = [0.0, 0.0];
    c.domain.joint_friction = [0.0, 0.0];
    c.domain.foot_softness = [0.0, 0.0];
    c.trunk_rest_seconds = EVAL_TRUNK_REST_S;
    // The paper's commands, whatever the policy trained on.
    c.commands.turn_probability = 0.0;
    c
}

/// The environment config a checkpoint was trained with.
pub fn policy_env_config(policy: &Path) -> Result<EnvConfig, LocoError> {
    let checkpoint = Checkpoint::load(policy)?;
    Ok(EnvConfig::from_toml(checkpoint.meta("env_config")?, "the policy's env_config")?)
}

/// The evaluation terrains by their names in paper Table 3, harder than training where the paper
/// made them harder: `stairs` (0.26 m steps, up), `boxes` (0.30 m), `rough` and `slopes` at the top
/// training difficulty, and `flat`.
pub const TERRAINS: [(&str, &str); 5] = [
    ("flat", "flat"),
    ("rough", "rough:1.0"),
    ("slopes", "slope_up:1.0"),
    ("stairs", "stairs_eval"),
    ("boxes", "boxes_eval"),
];

/// A terrain name as the evaluation takes it: a Table 3 name, `all`, or any terrain name.
pub fn terrain_names(name: &str) -> Vec<(String, String)> {
    if name == "all" {
        return TERRAINS.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect();
    }
    let spec =
        TERRAINS.iter().find(|(a, _)| *a == name).map(|(_, b)| b.to_string()).unwrap_or_else(|| name.to_string());
    vec![(name.to_string(), spec)]
}

/// Paper Table 3: (robot, terrain, success rate, VTE vx, vy, wz).
pub const PAPER: [(&str, &str, f64, f64, f64, f64); 6] = [
    ("go2", "stairs", 0.76, 0.52, 0.52, 0.70),
    ("a1", "stairs", 0.86, 0.54, 0.52, 0.45),
    ("go2", "boxes", 0.82, 0.51, 0.50, 0.75),
    ("a1", "boxes", 0.71, 0.51, 0.51, 0.66),
    ("go2", "rough", 1.00, 0.52, 0.51, 0.32),
    ("a1", "rough", 1.00, 0.51, 0.53, 0.26),
];

/// Our results beside the paper's, as a markdown table.
pub fn markdown(results: &[EvalResult]) -> String {
    let mut md = String::from(
        "| robot | terrain | episodes | SR (traversed) | no fall | SR, trunk never touching | VTE vx | VTE vy | VTE ωz | paper SR | paper VTE vx / vy / ωz |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let robot = r.robot.to_ascii_lowercase();
        let paper = PAPER.iter().find(|p| robot.contains(p.0) && p.1 == r.terrain);
        let (sr, vte) = match paper {
            Some(p) => (format!("{:.0} %", 100.0 * p.2), format!("{:.2} / {:.2} / {:.2}", p.3, p.4, p.5)),
            None => ("–".into(), "–".into()),
        };
        md += &format!(
            "| {} | {} | {} | {:.1} % | {:.1} % | {:.1} % | {:.3} | {:.3} | {:.3} | {sr} | {vte} |\n",
            r.robot,
            r.terrain,
            r.episodes,
            100.0 * r.success_rate,
            100.0 * r.no_fall_rate,
            100.0 * r.untouched_success_rate,
            r.vte.vx,
            r.vte.vy,
            r.vte.wz
        );
    }
    md
}

/// Evaluates `robot` on each terrain that `terrain` names (see [`terrain_names`]).
pub fn evaluate_all(
    policy: &Path,
    robot: &str,
    terrain: &str,
    episodes: usize,
    seed: u64,
) -> Result<Vec<EvalResult>, LocoError> {
    terrain_names(terrain)
        .into_iter()
        .map(|(name, spec)| {
            let mut result = evaluate(policy, robot, &spec, episodes, seed)?;
            result.terrain = name;
            Ok(result)
        })
        .collect()
}

/// Success against step height: [`evaluate`] on stairs going up with steps of each height (m),
/// for each robot in turn.
pub fn step_sweep(
    policy: &Path,
    robots: &[String],
    heights: &[f64],
    episodes: usize,
    seed: u64,
) -> Result<Vec<EvalResult>, LocoError> {
    robots
        .iter()
        .flat_map(|robot| heights.iter().map(move |h| (robot, h)))
        .map(|(robot, height)| evaluate(policy, robot, &format!("stairs_up:{height}m"), episodes, seed))
        .collect()
}

/// The most an episode must walk to count as traversed, m: on the evaluation stairs about six
/// steps up, so a robot that climbs a flight succeeds.
pub const TRAVERSE_CAP_M: f64 = 2.0;

/// Whether an episode traversed its terrain: it did not fall and its base's path over the ground
/// is at least half the path its commands asked for (∫ |v_cmd,xy| dt, the curriculum's demotion
/// rule), capped at [`TRAVERSE_CAP_M`]. A robot that stands in front of the stairs fails.
pub fn traversed(e: &EpisodeInfo) -> bool {
    e.ending == Ending::TimedOut && e.path_m >= (0.5 * e.commanded_m).min(TRAVERSE_CAP_M)
}

/// The counts and means of the episodes an evaluation kept (divergences are left out before).
pub fn summarize(robot: &str, terrain: &str, done: &[EpisodeInfo], diverged: usize, seconds: f64) -> EvalResult {
    let n = done.len().max(1) as f64;
    let rate = |keep: &dyn Fn(&EpisodeInfo) -> bool| done.iter().filter(|e| keep(e)).count() as f64 / n;
    // Per-step means: an episode contributes as many steps as it lasted.
    let steps: f64 = done.iter().map(|e| e.steps as f64).sum::<f64>().max(1.0);
    let mean = |k: usize| done.iter().map(|e| e.tracking_error[k] * e.steps as f64).sum::<f64>() / steps;
    EvalResult {
        robot: robot.to_string(),
        terrain: terrain.to_string(),
        episodes: done.len(),
        success_rate: rate(&traversed),
        no_fall_rate: rate(&|e| e.ending == Ending::TimedOut),
        untouched_success_rate: rate(&|e| traversed(e) && e.trunk_contact_s == 0.0),
        trunk_contact_rate: rate(&|e| e.trunk_contact_s > 0.0),
        trunk_contact_s_traversed: {
            let contact: Vec<f64> = done.iter().filter(|e| traversed(e)).map(|e| e.trunk_contact_s).collect();
            contact.iter().sum::<f64>() / contact.len().max(1) as f64
        },
        vte: Vte { vx: mean(0), vy: mean(1), wz: mean(2) },
        diverged,
        bad_actions: done.iter().filter(|e| e.ending == Ending::BadAction).count(),
        seconds,
    }
}

/// The most episodes one evaluation runs (a day on 2 cores).
pub const MAX_EPISODES: usize = 100_000;

/// How many episodes each environment still contributes. Each runs a fixed share: taking the
/// first episodes to finish instead over-counts falls, which end sooner than successes (on the
/// stairs that cost the Go2 preset 10 points of success rate).
struct Quota {
    left: Vec<usize>,
}

impl Quota {
    fn new(episodes: usize, envs: usize) -> Self {
        Self { left: (0..envs).map(|e| episodes / envs + usize::from(e < episodes % envs)).collect() }
    }

    /// Whether an episode that environment `env` finished counts.
    fn take(&mut self, env: usize) -> bool {
        let counts = self.left[env] > 0;
        self.left[env] -= usize::from(counts);
        counts
    }
}

pub fn evaluate(
    policy_path: &Path,
    robot: &str,
    terrain: &str,
    episodes: usize,
    seed: u64,
) -> Result<EvalResult, LocoError> {
    if !(1..=MAX_EPISODES).contains(&episodes) {
        return Err(LocoError::Invalid(format!("--episodes must be between 1 and {MAX_EPISODES}, got {episodes}")));
    }
    let started = Instant::now();
    let base = policy_env_config(policy_path)?;
    let envs = episodes.clamp(1, 64);
    let mut env = VecEnv::new(eval_config(&base, robot, terrain, seed, envs))?;
    let policy = Policy::load(policy_path, Some(&layout(&env)))?;
    let mut quota = Quota::new(episodes, envs);
    let mut done = Vec::new();
    let mut diverged = 0;
    // Drawn on a terminal only (indicatif hides it elsewhere), so pipes and tests see nothing.
    let bar = indicatif::ProgressBar::new(episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} episodes | {elapsed} elapsed, {eta} left")
            .expect("a valid template"),
    );
    bar.set_message(format!("{robot} on {terrain}"));
    while done.len() < episodes {
        let actions = policy.act(&env.actor_obs);
        env.step(&actions)?;
        for info in &env.finished {
            if info.ending == Ending::Diverged {
                diverged += 1;
            } else if quota.take(info.env) {
                done.push(info.clone());
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    Ok(summarize(robot, terrain, &done, diverged, started.elapsed().as_secs_f64()))
}

#[cfg(test)]
mod tests {
    use super::{Quota, summarize, traversed};
    use quadnav_env::{Ending, EpisodeInfo};

    fn episode(ending: Ending, steps: usize, path_m: f64, commanded_m: f64, vx_error: f64) -> EpisodeInfo {
        EpisodeInfo {
            env: 0,
            ending,
            steps,
            return_: 0.0,
            terms: Default::default(),
            tracking_error: [vx_error, 0.0, 0.0],
            walked_m: path_m,
            path_m,
            commanded_m,
            trunk_contact_s: 0.0,
            level: 0,
            next_level: 0,
            terrain: "flat",
            robot: "test".into(),
        }
    }

    #[test]
    fn a_traverse_needs_half_the_commanded_path_up_to_two_metres() {
        // 10 m asked for: 2 m (the cap) is enough, 1.9 m is not.
        assert!(traversed(&episode(Ending::TimedOut, 1000, 2.0, 10.0, 0.0)));
        assert!(!traversed(&episode(Ending::TimedOut, 1000, 1.9, 10.0, 0.0)));
        // 3 m asked for: half of it, 1.5 m.
        assert!(traversed(&episode(Ending::TimedOut, 1000, 1.5, 3.0, 0.0)));
        assert!(!traversed(&episode(Ending::TimedOut, 1000, 1.4, 3.0, 0.0)));
        // Told to stand: standing is the traverse.
        assert!(traversed(&episode(Ending::TimedOut, 1000, 0.0, 0.0, 0.0)));
        // A fall or non-finite actions never are, however far.
        assert!(!traversed(&episode(Ending::Fell, 300, 5.0, 3.0, 0.0)));
        assert!(!traversed(&episode(Ending::BadAction, 1, 5.0, 0.0, 0.0)));
    }

    #[test]
    fn the_evaluation_counts_by_hand() {
        let brushed = EpisodeInfo { trunk_contact_s: 0.3, ..episode(Ending::TimedOut, 1000, 4.0, 10.0, 0.1) };
        let done = [
            episode(Ending::TimedOut, 1000, 3.0, 10.0, 0.1), // traversed
            brushed.clone(),                                 // traversed, the trunk brushed a step
            episode(Ending::TimedOut, 1000, 0.2, 10.0, 0.5), // stood: no fall, no traverse
            episode(Ending::Fell, 250, 1.0, 2.5, 0.9),       // fell
            episode(Ending::BadAction, 1, 0.0, 0.0, 0.0),    // non-finite actions
        ];
        let r = summarize("go2", "stairs", &done, 3, 1.0);
        assert_eq!(r.episodes, 5);
        assert_eq!(r.success_rate, 0.4);
        assert_eq!(r.no_fall_rate, 0.6);
        assert_eq!(r.untouched_success_rate, 0.2);
        assert_eq!(r.trunk_contact_rate, 0.2);
        assert!((r.trunk_contact_s_traversed - 0.15).abs() < 1e-12, "{}", r.trunk_contact_s_traversed);
        assert_eq!(r.bad_actions, 1);
        assert_eq!(r.diverged, 3);
        // Step-weighted: (0.1·1000 + 0.1·1000 + 0.5·1000 + 0.9·250 + 0) / 3251.
        assert!((r.vte.vx - 925.0 / 3251.0).abs() < 1e-12, "{}", r.vte.vx);
    }

    #[test]
    fn an_environment_that_finishes_early_contributes_only_its_share() {
        let mut quota = Quota::new(10, 4);
        // Environment 3 ends episode after episode (a body that falls at once).
        let fast: usize = (0..10).map(|_| usize::from(quota.take(3))).sum();
        assert_eq!(fast, 2);
        let others: usize = (0..3).map(|e| (0..10).filter(|_| quota.take(e)).count()).sum();
        assert_eq!(fast + others, 10);
    }
}
