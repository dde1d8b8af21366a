//! Actor and critic MLPs and the Gaussian policy head, on candle.

use candle_core::{Device, Result, Tensor, Var};
use candle_nn::{Linear, Module, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    pub actor_hidden: Vec<usize>,
    pub critic_hidden: Vec<usize>,
    /// Initial standard deviation of the Gaussian actions.
    pub init_std: f64,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self { actor_hidden: vec![512, 256, 128], critic_hidden: vec![512, 256, 128], init_std: 1.0 }
    }
}

/// A stack of linear layers with ELU between them (none after the last).
pub struct Mlp {
    layers: Vec<Linear>,
}

/// A variable initialized from our own seeded generator (candle's CPU initializers draw from
/// an unseeded thread generator, so two runs with one seed would differ), registered in `vars`.
fn new_var(vars: &VarMap, name: &str, values: Vec<f32>, shape: &[usize]) -> Result<Tensor> {
    let var = Var::from_tensor(&Tensor::from_vec(values, shape, &Device::Cpu)?)?;
    let tensor = var.as_tensor().clone();
    vars.data().lock().expect("the var map is not poisoned").insert(name.to_string(), var);
    Ok(tensor)
}

impl Mlp {
    /// Layers initialized like PyTorch's `nn.Linear`: weights and biases uniform in ±1/√fan_in.
    pub fn new(
        vars: &VarMap,
        prefix: &str,
        input: usize,
        hidden: &[usize],
        output: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let mut sizes = vec![input];
        sizes.extend_from_slice(hidden);
        sizes.push(output);
        let mut layers = Vec::new();
        for (i, w) in sizes.windows(2).enumerate() {
            let (fan_in, fan_out) = (w[0], w[1]);
            let bound = 1.0 / (fan_in as f32).sqrt();
            let mut draw = |n: usize| (0..n).map(|_| rng.random_range(-bound..bound)).collect::<Vec<f32>>();
            let weight = new_var(vars, &format!("{prefix}.{i}.weight"), draw(fan_in * fan_out), &[fan_out, fan_in])?;
            let bias = new_var(vars, &format!("{prefix}.{i}.bias"), draw(fan_out), &[fan_out])?;
            layers.push(Linear::new(weight, Some(bias)));
        }
        Ok(Self { layers })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x)?;
            if i + 1 < self.layers.len() {
                x = x.elu(1.0)?;
            }
        }
        Ok(x)
    }
}

/// softplus⁻¹(σ): the raw parameter whose softplus is σ.
fn inverse_softplus(std: f64) -> f64 {
    std.exp_m1().ln()
}

/// Floor on σ: softplus is positive but can underflow.
pub const MIN_STD: f64 = 1e-3;

/// Actor, critic and the state-independent action noise. σ = softplus(p) + MIN_STD, so it is
/// positive by construction and no gradient step can make it NaN or negative.
pub struct ActorCritic {
    pub vars: VarMap,
    pub actor: Mlp,
    pub critic: Mlp,
    std_param: Var,
    pub actor_input: usize,
    pub critic_input: usize,
    pub actions: usize,
}

impl ActorCritic {
    pub fn new(
        config: &NetworkConfig,
        actor_input: usize,
        critic_input: usize,
        actions: usize,
        seed: u64,
    ) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let vars = VarMap::new();
        let actor = Mlp::new(&vars, "actor", actor_input, &config.actor_hidden, actions, &mut rng)?;
        let critic = Mlp::new(&vars, "critic", critic_input, &config.critic_hidden, 1, &mut rng)?;
        let init = inverse_softplus(config.init_std - MIN_STD) as f32;
        new_var(&vars, "std_param", vec![init; actions], &[actions])?;
        let std_param = vars.data().lock().expect("the var map is not poisoned")["std_param"].clone();
        Ok(Self { vars, actor, critic, std_param, actor_input, critic_input, actions })
    }

    /// σ per action dimension.
    pub fn std(&self) -> Result<Tensor> {
        let p = self.std_param.as_tensor();
        // softplus(p) = log(1 + e^p), written stably as max(p, 0) + log(1 + e^-|p|).
        let stable = (p.relu()? + (p.abs()?.neg()?.exp()? + 1.0)?.log()?)?;
        stable + MIN_STD
    }

    pub fn action_mean(&self, actor_obs: &Tensor) -> Result<Tensor> {
        self.actor.forward(actor_obs)
    }

    pub fn value(&self, critic_obs: &Tensor) -> Result<Tensor> {
        self.critic.forward(critic_obs)?.squeeze(1)
    }

    /// All trainable variables with their names, sorted by name (a fixed order for the optimizer
    /// and checkpoints).
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let data = self.vars.data().lock().expect("the var map is not poisoned");
        let mut vars: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }
}

/// log N(a; μ, σ) summed over action dimensions, per row.
pub fn log_prob(actions: &Tensor, mean: &Tensor, std: &Tensor) -> Result<Tensor> {
    let k = actions.dim(1)? as f64;
    let z = actions.broadcast_sub(mean)?.broadcast_div(std)?;
    let log_std_sum = std.log()?.sum_all()?;
    let quad = (z.sqr()?.sum(1)? * -0.5)?;
    (quad.broadcast_sub(&log_std_sum)? - 0.5 * k * (2.0 * std::f64::consts::PI).ln())?.contiguous()
}

/// Entropy of the diagonal Gaussian (the same for every row, since σ is state-independent).
pub fn entropy(std: &Tensor) -> Result<Tensor> {
    let k = std.dim(0)? as f64;
    std.log()?.sum_all()? + 0.5 * k * (1.0 + (2.0 * std::f64::consts::PI).ln())
}
