//! Rollout storage and generalized advantage estimation.

/// One iteration's transitions, `steps` × `envs`, row-major by step.
pub struct Rollout {
    pub steps: usize,
    pub envs: usize,
    pub actor_size: usize,
    pub critic_size: usize,
    pub action_size: usize,
    pub actor_obs: Vec<f32>,
    pub critic_obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    /// Rewards, with γ V(s) added on timeouts (rsl_rl's bootstrap of truncated episodes).
    pub rewards: Vec<f32>,
    /// The episode ended after this transition (fell, timed out or diverged).
    pub dones: Vec<bool>,
    pub means: Vec<f32>,
    /// σ of the policy while collecting (state-independent, so one row).
    pub std: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    len: usize,
}

impl Rollout {
    pub fn new(steps: usize, envs: usize, actor_size: usize, critic_size: usize, action_size: usize) -> Self {
        let n = steps * envs;
        Self {
            steps,
            envs,
            actor_size,
            critic_size,
            action_size,
            actor_obs: vec![0.0; n * actor_size],
            critic_obs: vec![0.0; n * critic_size],
            actions: vec![0.0; n * action_size],
            log_probs: vec![0.0; n],
            values: vec![0.0; n],
            rewards: vec![0.0; n],
            dones: vec![false; n],
            means: vec![0.0; n * action_size],
            std: vec![0.0; action_size],
            advantages: vec![0.0; n],
            returns: vec![0.0; n],
            len: 0,
        }
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }

    pub fn is_full(&self) -> bool {
        self.len == self.steps
    }

    /// Records step `len`'s observations and policy outputs; rewards and dones follow in
    /// [`Rollout::finish_step`].
    pub fn push_policy(
        &mut self,
        actor_obs: &[f32],
        critic_obs: &[f32],
        actions: &[f32],
        means: &[f32],
        log_probs: &[f32],
        values: &[f32],
    ) {
        let (t, n) = (self.len, self.envs);
        copy_row(&mut self.actor_obs, t, n * self.actor_size, actor_obs);
        copy_row(&mut self.critic_obs, t, n * self.critic_size, critic_obs);
        copy_row(&mut self.actions, t, n * self.action_size, actions);
        copy_row(&mut self.means, t, n * self.action_size, means);
        copy_row(&mut self.log_probs, t, n, log_probs);
        copy_row(&mut self.values, t, n, values);
    }

    pub fn finish_step(&mut self, rewards: &[f32], terminated: &[bool], truncated: &[bool], gamma: f64) {
        let (t, n) = (self.len, self.envs);
        for i in 0..n {
            let k = t * n + i;
            let bootstrap = if truncated[i] { gamma as f32 * self.values[k] } else { 0.0 };
            self.rewards[k] = rewards[i] + bootstrap;
            self.dones[k] = terminated[i] || truncated[i];
        }
        self.len += 1;
    }

    /// Fills advantages and returns by GAE(γ, λ), with `last_values` = V(s_T).
    pub fn compute_returns(&mut self, last_values: &[f32], gamma: f64, lambda: f64) {
        gae(
            &self.rewards,
            &self.values,
            &self.dones,
            last_values,
            gamma,
            lambda,
            self.envs,
            &mut self.advantages,
            &mut self.returns,
        );
    }
}

fn copy_row(dst: &mut [f32], t: usize, width: usize, src: &[f32]) {
    dst[t * width..(t + 1) * width].copy_from_slice(src);
}

/// Generalized advantage estimation over `rewards.len() / envs` steps:
/// δ_t = r_t + γ V_{t+1} (1 - d_t) - V_t, A_t = δ_t + γ λ (1 - d_t) A_{t+1}, R_t = A_t + V_t.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    gamma: f64,
    lambda: f64,
    envs: usize,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let steps = rewards.len() / envs;
    for (i, &last_value) in last_values.iter().enumerate().take(envs) {
        let mut next_advantage = 0.0f64;
        let mut next_value = f64::from(last_value);
        for t in (0..steps).rev() {
            let k = t * envs + i;
            let not_done = if dones[k] { 0.0 } else { 1.0 };
            let value = f64::from(values[k]);
            let delta = f64::from(rewards[k]) + gamma * next_value * not_done - value;
            next_advantage = delta + gamma * lambda * not_done * next_advantage;
            advantages[k] = next_advantage as f32;
            returns[k] = (next_advantage + value) as f32;
            next_value = value;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_a_hand_computed_case() {
        // One environment, three steps, the episode ends after the second.
        let rewards = [1.0, 2.0, 3.0];
        let values = [0.5, 1.0, 1.5];
        let dones = [false, true, false];
        let (g, l) = (0.9, 0.8);
        let mut adv = [0.0; 3];
        let mut ret = [0.0; 3];
        gae(&rewards, &values, &dones, &[2.0], g, l, 1, &mut adv, &mut ret);
        let d2 = 3.0 + 0.9 * 2.0 - 1.5; // 3.3
        let d1 = 2.0 - 1.0; // done: no bootstrap, 1.0
        let d0 = 1.0 + 0.9 * 1.0 - 0.5; // 1.4
        let a2 = d2;
        let a1 = d1;
        let a0 = d0 + 0.9 * 0.8 * a1;
        for (got, want) in adv.iter().zip([a0, a1, a2]) {
            assert!((f64::from(*got) - want).abs() < 1e-6, "{adv:?}");
        }
        assert!((f64::from(ret[0]) - (a0 + 0.5)).abs() < 1e-6);
    }

    #[test]
    fn timeouts_bootstrap_with_the_value() {
        let mut r = Rollout::new(1, 2, 1, 1, 1);
        r.push_policy(&[0.0; 2], &[0.0; 2], &[0.0; 2], &[0.0; 2], &[0.0; 2], &[4.0, 4.0]);
        r.finish_step(&[1.0, 1.0], &[true, false], &[false, true], 0.5);
        assert_eq!(r.rewards, [1.0, 3.0], "a fall ends the return, a timeout does not");
        assert_eq!(r.dones, [true, true]);
    }
}
