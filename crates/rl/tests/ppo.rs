//! PPO against hand computations, a tiny task it must learn, checkpoints and exact resume.

use quadnav_rl::networks::{ActorCritic, NetworkConfig};
use quadnav_rl::ppo::Minibatch;
use quadnav_rl::{Environment, Policy, PpoConfig, Runner, TrainConfig};
use quadnav_training_tools::Checkpoint;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A three-row minibatch on a network with one hidden layer, and the PPO that scores it.
struct Case {
    ppo: quadnav_rl::Ppo,
    obs: Vec<f32>,
    actions: Vec<f32>,
    old_log_probs: Vec<f32>,
    old_values: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    old_means: Vec<f32>,
    old_std: Vec<f32>,
}

impl Case {
    fn new() -> Self {
        let net = NetworkConfig { actor_hidden: vec![4], critic_hidden: vec![4], init_std: 0.7 };
        Self {
            ppo: quadnav_rl::Ppo::new(PpoConfig::default(), ActorCritic::new(&net, 2, 2, 1, 3)),
            obs: vec![0.5, -1.0, 0.2, 0.3, -0.7, 0.9],
            // The second row's ratio lands outside the clip band, so both branches are checked.
            actions: vec![0.3, -1.4, 1.1],
            old_log_probs: vec![-1.0, -0.5, -2.0],
            old_values: vec![0.1, 0.5, -0.2],
            advantages: vec![1.0, -0.5, 2.0],
            returns: vec![0.4, 0.2, 1.5],
            old_means: vec![0.0, 0.1, 0.2],
            old_std: vec![0.8],
        }
    }

    /// The three rows tiled `times` over, each copy's observations and actions shifted a little,
    /// so that the minibatch spans several blocks of rows.
    fn tiled(times: usize) -> Self {
        let mut case = Self::new();
        let tile = |v: &[f32], shift: f32| -> Vec<f32> {
            (0..times).flat_map(|t| v.iter().map(move |x| x + shift * t as f32 / times as f32)).collect()
        };
        case.obs = tile(&case.obs, 0.5);
        case.actions = tile(&case.actions, -0.3);
        for v in [
            &mut case.old_log_probs,
            &mut case.old_values,
            &mut case.advantages,
            &mut case.returns,
            &mut case.old_means,
        ] {
            *v = tile(v, 0.0);
        }
        case
    }

    fn loss(&mut self, grads: &mut ActorCritic) -> quadnav_rl::ppo::Loss {
        let mb = Minibatch {
            actor_obs: &self.obs,
            critic_obs: &self.obs,
            actions: &self.actions,
            old_log_probs: &self.old_log_probs,
            old_values: &self.old_values,
            advantages: &self.advantages,
            returns: &self.returns,
            old_means: &self.old_means,
            old_std: &self.old_std,
        };
        self.ppo.loss_and_gradient(&mb, grads)
    }
}

#[test]
fn the_ppo_loss_matches_a_hand_computation() {
    let mut case = Case::new();
    let mut grads = case.ppo.policy.zeros_like();
    let loss = case.loss(&mut grads);
    // The same by hand, from the network's own outputs.
    let mean = case.ppo.policy.action_mean(&case.obs, 3);
    let values = case.ppo.policy.value(&case.obs, 3);
    let std = f64::from(case.ppo.policy.std()[0]);
    assert!((std - 0.7).abs() < 1e-6, "σ starts at init_std: {std}");
    let (mut surr, mut vloss, mut kl_hand) = (0.0, 0.0, 0.0);
    for i in 0..3 {
        let (a, m) = (f64::from(case.actions[i]), f64::from(mean[i]));
        let logp = -0.5 * ((a - m) / std).powi(2) - std.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        let ratio = (logp - f64::from(case.old_log_probs[i])).exp();
        let adv = f64::from(case.advantages[i]);
        surr += (-adv * ratio).max(-adv * ratio.clamp(0.8, 1.2)) / 3.0;
        let (v, v_old, r) = (f64::from(values[i]), f64::from(case.old_values[i]), f64::from(case.returns[i]));
        let v_clipped = v_old + (v - v_old).clamp(-0.2, 0.2);
        vloss += (v - r).powi(2).max((v_clipped - r).powi(2)) / 3.0;
        let (s_old, m_old) = (0.8f64, f64::from(case.old_means[i]));
        kl_hand += ((std / s_old).ln() + (s_old * s_old + (m_old - m).powi(2)) / (2.0 * std * std) - 0.5) / 3.0;
    }
    let ent = 0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln() + std.ln();
    let expected = surr + 1.0 * vloss - 0.01 * ent;
    assert!((loss.surrogate - surr).abs() < 1e-5, "{} vs {surr}", loss.surrogate);
    assert!((loss.value - vloss).abs() < 1e-5, "{} vs {vloss}", loss.value);
    assert!((loss.entropy - ent).abs() < 1e-5);
    assert!((loss.kl - kl_hand).abs() < 1e-5, "{} vs {kl_hand}", loss.kl);
    assert!((loss.total - expected).abs() < 1e-5);
}

#[test]
fn the_ppo_gradient_matches_finite_differences_of_the_loss() {
    // 900 rows: four blocks, the last one short.
    let mut case = Case::tiled(300);
    let mut grads = case.ppo.policy.zeros_like();
    case.loss(&mut grads);
    let analytic: Vec<(String, Vec<f32>)> =
        grads.named_params().into_iter().map(|(name, _, g)| (name, g.to_vec())).collect();
    let mut scratch = case.ppo.policy.zeros_like();
    let h = 1e-3f32;
    let mut checked = 0;
    for (k, (name, g)) in analytic.iter().enumerate() {
        for (idx, &analytic) in g.iter().enumerate() {
            let mut at = |delta: f32| {
                case.ppo.policy.named_params_mut()[k].1[idx] += delta;
                let total = case.loss(&mut scratch).total;
                case.ppo.policy.named_params_mut()[k].1[idx] -= delta;
                total
            };
            let numeric = (at(h) - at(-h)) / (2.0 * f64::from(h));
            let analytic = f64::from(analytic);
            assert!(
                (numeric - analytic).abs() < 2e-3 * (1.0 + numeric.abs()),
                "{name}[{idx}]: {numeric} vs {analytic}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 2 * (4 * 2 + 4 + 4 + 1) + 1);
}

/// A point mass on a line that must be brought to the origin: x' = x + v dt, v' = v + a dt.
#[derive(Clone, Serialize, Deserialize)]
struct PointMass {
    x: Vec<f32>,
    v: Vec<f32>,
    steps: Vec<usize>,
    rng_word: u128,
    seed: u64,
    #[serde(skip)]
    obs: Vec<f32>,
    #[serde(skip)]
    rewards: Vec<f32>,
    #[serde(skip)]
    terminated: Vec<bool>,
    #[serde(skip)]
    truncated: Vec<bool>,
    #[serde(skip)]
    returns: Vec<f64>,
    #[serde(skip)]
    ended: Vec<f64>,
}

const HORIZON: usize = 40;

impl PointMass {
    fn new(n: usize, seed: u64) -> Self {
        let mut env = Self {
            x: vec![0.0; n],
            v: vec![0.0; n],
            steps: vec![0; n],
            rng_word: 0,
            seed,
            obs: vec![0.0; n * 2],
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            returns: vec![0.0; n],
            ended: Vec::new(),
        };
        let mut rng = env.rng();
        for i in 0..n {
            env.x[i] = rng.random_range(-1.0..1.0);
            env.steps[i] = rng.random_range(0..HORIZON);
        }
        env.rng_word = rng.get_word_pos();
        env.observe();
        env
    }

    fn rng(&self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_word_pos(self.rng_word);
        rng
    }

    fn observe(&mut self) {
        self.obs = self.x.iter().zip(&self.v).flat_map(|(x, v)| [*x, *v]).collect();
    }
}

impl Environment for PointMass {
    fn num_envs(&self) -> usize {
        self.x.len()
    }
    fn actor_size(&self) -> usize {
        2
    }
    fn critic_size(&self) -> usize {
        2
    }
    fn action_size(&self) -> usize {
        1
    }
    fn actor_obs(&self) -> &[f32] {
        &self.obs
    }
    fn critic_obs(&self) -> &[f32] {
        &self.obs
    }
    fn step(&mut self, actions: &[f32]) -> Result<(), String> {
        let mut rng = self.rng();
        for (i, action) in actions.iter().enumerate() {
            let a = action.clamp(-1.0, 1.0);
            self.v[i] += 0.1 * a;
            self.x[i] += 0.1 * self.v[i];
            self.rewards[i] = -self.x[i] * self.x[i] - 0.1 * self.v[i] * self.v[i];
            self.returns[i] += f64::from(self.rewards[i]);
            self.steps[i] += 1;
            self.truncated[i] = self.steps[i] >= HORIZON;
            if self.truncated[i] {
                self.ended.push(self.returns[i]);
                self.returns[i] = 0.0;
                self.x[i] = rng.random_range(-1.0..1.0);
                self.v[i] = 0.0;
                self.steps[i] = 0;
            }
        }
        self.rng_word = rng.get_word_pos();
        self.observe();
        Ok(())
    }
    fn rewards(&self) -> &[f32] {
        &self.rewards
    }
    fn terminated(&self) -> &[bool] {
        &self.terminated
    }
    fn truncated(&self) -> &[bool] {
        &self.truncated
    }
    fn take_episode_metrics(&mut self) -> Vec<(String, f64, f64)> {
        let ended = std::mem::take(&mut self.ended);
        ended.iter().map(|r| ("return".to_string(), *r, 1.0)).collect()
    }
    fn layout(&self) -> serde_json::Value {
        serde_json::json!({"actor_size": 2, "critic_size": 2, "action_size": 1, "task": "point_mass"})
    }
    fn snapshot(&self) -> Result<Vec<u8>, String> {
        serde_json::to_vec(self).map_err(|e| e.to_string())
    }
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        let restored: PointMass = serde_json::from_slice(snapshot).map_err(|e| e.to_string())?;
        *self = Self { obs: Vec::new(), ..restored };
        let n = self.x.len();
        (self.rewards, self.terminated, self.truncated, self.returns) =
            (vec![0.0; n], vec![false; n], vec![false; n], vec![0.0; n]);
        self.observe();
        Ok(())
    }
}

fn small_config(seed: u64) -> TrainConfig {
    TrainConfig {
        seed,
        network: NetworkConfig { actor_hidden: vec![32, 32], critic_hidden: vec![32, 32], init_std: 1.0 },
        ppo: PpoConfig { steps_per_env: 40, ..PpoConfig::default() },
        ..TrainConfig::default()
    }
}

#[test]
fn ppo_learns_to_bring_a_point_mass_home() {
    let mut runner = Runner::new(PointMass::new(64, 1), small_config(1)).unwrap();
    let mut returns = Vec::new();
    for _ in 0..40 {
        let log = runner.iterate().unwrap();
        returns.push(log.episodes.iter().find(|(k, _)| k == "return").map(|(_, v)| *v).unwrap_or(f64::NAN));
    }
    let first = returns[..3].iter().sum::<f64>() / 3.0;
    let last = returns[returns.len() - 3..].iter().sum::<f64>() / 3.0;
    // Doing nothing from |x| ≤ 1 averages about -13 over 40 steps; braking to the origin, about -3.
    assert!(last > -5.0 && last > first + 3.0, "returns went from {first:.2} to {last:.2}: {returns:?}");
}

fn params(runner: &Runner<PointMass>) -> Vec<f32> {
    params_except(runner, "")
}

/// Every parameter but the variable named `skip`, flattened.
fn params_except(runner: &Runner<PointMass>, skip: &str) -> Vec<f32> {
    runner
        .ppo
        .policy
        .named_params()
        .into_iter()
        .filter(|(name, _, _)| name != skip)
        .flat_map(|(_, _, v)| v.to_vec())
        .collect()
}

#[test]
fn resuming_continues_exactly() {
    let mut straight = Runner::new(PointMass::new(16, 7), small_config(7)).unwrap();
    for _ in 0..4 {
        straight.iterate().unwrap();
    }
    let mut first = Runner::new(PointMass::new(16, 7), small_config(7)).unwrap();
    first.iterate().unwrap();
    first.iterate().unwrap();
    let dir = std::env::temp_dir().join(format!("quadnav-resume-{}", std::process::id()));
    let path = dir.join("ckpt.safetensors");
    first.checkpoint().unwrap().save_atomic(&path).unwrap();
    drop(first);
    let checkpoint = Checkpoint::load(&path).unwrap();
    let mut resumed = Runner::resume(PointMass::new(16, 99), &checkpoint).unwrap();
    assert_eq!(resumed.iteration, 2);
    resumed.iterate().unwrap();
    resumed.iterate().unwrap();
    assert_eq!(params(&straight), params(&resumed), "4 iterations straight = 2 + resume + 2");
    assert_eq!(straight.ppo.learning_rate, resumed.ppo.learning_rate);
}

#[test]
fn a_fine_tune_starts_from_the_policy_with_its_noise_reset() {
    let mut source = Runner::new(PointMass::new(16, 5), small_config(5)).unwrap();
    source.iterate().unwrap();
    let dir = std::env::temp_dir().join(format!("quadnav-init-from-{}", std::process::id()));
    let path = dir.join("ckpt.safetensors");
    source.checkpoint().unwrap().save_atomic(&path).unwrap();
    let mut config = small_config(6);
    config.network.init_std = 0.4;
    let tuned = Runner::init_from(PointMass::new(16, 6), config, &Checkpoint::load(&path).unwrap()).unwrap();
    assert_eq!(tuned.iteration, 0);
    assert_eq!(tuned.actor_norm, source.actor_norm);
    let std = tuned.ppo.policy.std();
    assert!(std.iter().all(|s| (s - 0.4).abs() < 1e-5), "{std:?}");
    assert_eq!(params_except(&source, "std_param"), params_except(&tuned, "std_param"));
    std::fs::remove_dir_all(&dir).ok();
}

/// The point mass with a critic that also sees x² (appended after x and v).
struct WiderCritic {
    inner: PointMass,
    critic: Vec<f32>,
}

impl WiderCritic {
    fn new(inner: PointMass) -> Self {
        let mut env = Self { inner, critic: Vec::new() };
        env.observe();
        env
    }

    fn observe(&mut self) {
        self.critic = self.inner.x.iter().zip(&self.inner.v).flat_map(|(x, v)| [*x, *v, x * x]).collect();
    }
}

impl Environment for WiderCritic {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn actor_size(&self) -> usize {
        2
    }
    fn critic_size(&self) -> usize {
        3
    }
    fn action_size(&self) -> usize {
        1
    }
    fn actor_obs(&self) -> &[f32] {
        self.inner.actor_obs()
    }
    fn critic_obs(&self) -> &[f32] {
        &self.critic
    }
    fn step(&mut self, actions: &[f32]) -> Result<(), String> {
        self.inner.step(actions)?;
        self.observe();
        Ok(())
    }
    fn rewards(&self) -> &[f32] {
        self.inner.rewards()
    }
    fn terminated(&self) -> &[bool] {
        self.inner.terminated()
    }
    fn truncated(&self) -> &[bool] {
        self.inner.truncated()
    }
    fn take_episode_metrics(&mut self) -> Vec<(String, f64, f64)> {
        self.inner.take_episode_metrics()
    }
    fn layout(&self) -> serde_json::Value {
        serde_json::json!({"actor_size": 2, "critic_size": 3, "action_size": 1, "task": "point_mass"})
    }
    fn snapshot(&self) -> Result<Vec<u8>, String> {
        self.inner.snapshot()
    }
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        self.inner.restore(snapshot)?;
        self.observe();
        Ok(())
    }
}

#[test]
fn a_fine_tune_widening_the_critic_starts_from_the_same_values() {
    let mut source = Runner::new(PointMass::new(16, 7), small_config(7)).unwrap();
    for _ in 0..3 {
        source.iterate().unwrap();
    }
    let checkpoint = source.checkpoint().unwrap();
    let mut tuned = Runner::init_from(WiderCritic::new(PointMass::new(16, 8)), small_config(8), &checkpoint).unwrap();
    assert_eq!(tuned.ppo.policy.critic_input(), 3);
    assert_eq!(tuned.actor_norm, source.actor_norm);
    let rows: Vec<[f32; 3]> = vec![[0.3, -0.1, 0.09], [-0.9, 0.4, 0.81], [0.0, 0.0, 0.0], [0.5, 0.2, 5.0]];
    let (mut narrow, mut wide): (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    for r in &rows {
        narrow.extend(&r[..2]);
        wide.extend(r);
    }
    source.critic_norm.apply(&mut narrow);
    tuned.critic_norm.apply(&mut wide);
    let (before, after) = (source.ppo.policy.value(&narrow, rows.len()), tuned.ppo.policy.value(&wide, rows.len()));
    let differs = before.iter().zip(&after).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(differs < 1e-6, "the widened critic's values differ by {differs}: {before:?} against {after:?}");
    // The new input is learned from there: after an update its first-layer weights are not all zero.
    tuned.iterate().unwrap();
    let first = &tuned.ppo.policy.critic.layers[0];
    assert!((0..first.output).any(|o| first.weight[o * 3 + 2] != 0.0));
    // A layout that differs otherwise is still refused.
    let other = Runner::init_from(PointMass::new(16, 8), small_config(8), &tuned.checkpoint().unwrap());
    assert!(other.is_err());
}

#[test]
fn a_checkpoint_round_trips_into_a_policy_and_a_mismatched_layout_is_refused() {
    let mut runner = Runner::new(PointMass::new(8, 3), small_config(3)).unwrap();
    runner.iterate().unwrap();
    let dir = std::env::temp_dir().join(format!("quadnav-policy-{}", std::process::id()));
    let path = dir.join("policy.safetensors");
    runner.checkpoint().unwrap().save_atomic(&path).unwrap();
    let layout = runner.env.layout();
    let policy = Policy::load(&path, Some(&layout)).unwrap();
    let obs = [0.3f32, -0.1, -0.8, 0.2];
    let mut normalized = obs.to_vec();
    runner.actor_norm.apply(&mut normalized);
    let expected = runner.ppo.policy.action_mean(&normalized, 2);
    assert_eq!(policy.act(&obs), expected, "the loaded policy acts like the trained one");
    let mut other = layout.clone();
    other["actor_size"] = serde_json::json!(3);
    let err = Policy::load(&path, Some(&other)).err().unwrap().to_string();
    assert!(err.contains("another observation layout") && err.contains("actor_size"), "{err}");
    std::fs::write(&path, b"garbage").unwrap();
    assert!(Policy::load(&path, None).err().unwrap().to_string().contains("is not a quadnav checkpoint"));
}
