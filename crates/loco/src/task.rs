//! The locomotion environment as the RL runner sees it.

use quadnav_env::rewards::TERM_NAMES;
use quadnav_env::{Ending, EnvConfig, VecEnv};
use quadnav_rl::Environment;

pub struct LocoTask {
    pub env: VecEnv,
    metrics: Vec<(String, f64, f64)>,
}

impl LocoTask {
    pub fn new(config: EnvConfig) -> Result<Self, quadnav_env::EnvError> {
        let env = VecEnv::new(config)?;
        Ok(Self { env, metrics: Vec::new() })
    }
}

/// What a policy checkpoint must agree with: the observation layout and the control rate.
pub fn layout(env: &VecEnv) -> serde_json::Value {
    let mut layout = serde_json::to_value(&env.layout).expect("the layout serializes");
    layout["decimation"] = env.config().decimation.into();
    layout
}

impl Environment for LocoTask {
    fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    fn actor_size(&self) -> usize {
        self.env.layout.actor_size
    }

    fn critic_size(&self) -> usize {
        self.env.layout.critic_size
    }

    fn action_size(&self) -> usize {
        self.env.layout.action_size
    }

    fn actor_obs(&self) -> &[f32] {
        &self.env.actor_obs
    }

    fn critic_obs(&self) -> &[f32] {
        &self.env.critic_obs
    }

    fn step(&mut self, actions: &[f32]) -> Result<(), String> {
        self.env.step(actions).map_err(|e| e.to_string())?;
        for info in &self.env.finished {
            let steps = info.steps as f64;
            let mut push = |name: &str, value: f64, weight: f64| self.metrics.push((name.to_string(), value, weight));
            push("episode_return", info.return_, 1.0);
            push("episode_seconds", steps * 0.02, 1.0);
            push("fell", f64::from(u8::from(info.ending == Ending::Fell)), 1.0);
            push("terrain_level", info.next_level as f64, 1.0);
            // Tracking errors weighted by episode length: a mean over time, not over episodes.
            push("vte_vx", info.tracking_error[0], steps);
            push("vte_vy", info.tracking_error[1], steps);
            push("vte_wz", info.tracking_error[2], steps);
            for (name, value) in TERM_NAMES.iter().zip(info.terms) {
                push(&format!("reward_{name}"), value / steps.max(1.0) / 0.02, steps);
            }
        }
        Ok(())
    }

    fn rewards(&self) -> &[f32] {
        &self.env.rewards
    }

    fn terminated(&self) -> &[bool] {
        &self.env.terminated
    }

    fn truncated(&self) -> &[bool] {
        &self.env.truncated
    }

    fn take_episode_metrics(&mut self) -> Vec<(String, f64, f64)> {
        std::mem::take(&mut self.metrics)
    }

    fn layout(&self) -> serde_json::Value {
        layout(&self.env)
    }

    fn snapshot(&self) -> Result<Vec<u8>, String> {
        Ok(self.env.snapshot())
    }

    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        self.env.restore(snapshot).map_err(|e| e.to_string())
    }
}
