//! Actor and critic MLPs and the Gaussian policy head, on candle.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Device, Layout, Result, Shape, Tensor, Var};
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

/// ELU (α = 1) as one pass forward and one backward. candle's own ELU backward builds two masks,
/// converts them, exponentiates and multiplies: seven passes over each hidden activation, which
/// cost about as much as the layer's matrix product. Its derivative, 1 for x > 0 and e^x = y + 1
/// otherwise, needs only the output.
struct FusedElu;

fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &'static str) -> Result<&'a [f32]> {
    let (start, end) =
        layout.contiguous_offsets().ok_or_else(|| candle_core::Error::Msg(format!("{op}: non-contiguous input")))?;
    match storage {
        CpuStorage::F32(v) => Ok(&v[start..end]),
        _ => Err(candle_core::Error::Msg(format!("{op}: f32 only"))),
    }
}

impl CustomOp1 for FusedElu {
    fn name(&self) -> &'static str {
        "fused-elu"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(storage, layout, self.name())?;
        let y = x.iter().map(|&v| if v > 0.0 { v } else { v.max(-30.0).exp() - 1.0 }).collect();
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op2_no_bwd(&res.contiguous()?, &FusedEluGrad)?))
    }
}

/// grad × ELU'(x), written in terms of the output y.
struct FusedEluGrad;

impl CustomOp2 for FusedEluGrad {
    fn name(&self) -> &'static str {
        "fused-elu-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (g, y) = (contiguous_f32(s1, l1, self.name())?, contiguous_f32(s2, l2, self.name())?);
        let out = g.iter().zip(y).map(|(&g, &y)| if y > 0.0 { g } else { g * (y + 1.0) }).collect();
        Ok((CpuStorage::F32(out), l1.shape().clone()))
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
                x = x.apply_op1(FusedElu)?;
            }
        }
        Ok(x)
    }
}

/// softplus⁻¹(σ): the raw parameter whose softplus is σ.
fn inverse_softplus(std: f64) -> f64 {
    std.exp_m1().ln()
}

/// The raw parameter for σ = `std`.
fn std_param_for(std: f64) -> f32 {
    inverse_softplus(std - MIN_STD) as f32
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
        new_var(&vars, "std_param", vec![std_param_for(config.init_std); actions], &[actions])?;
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

    /// Sets σ to `std` in every action dimension (a fine-tune restarting exploration).
    pub fn set_std(&self, std: f64) -> Result<()> {
        self.std_param.set(&Tensor::from_vec(vec![std_param_for(std); self.actions], self.actions, &Device::Cpu)?)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fused_elu_matches_candles_forward_and_backward() {
        let data: Vec<f32> = (0..64).map(|i| (i as f32 - 31.5) * 0.13).collect();
        let x = Var::from_tensor(&Tensor::from_vec(data, (8, 8), &Device::Cpu).unwrap()).unwrap();
        let w = Tensor::from_vec((0..64).map(|i| (i as f32 * 0.7).sin()).collect::<Vec<f32>>(), (8, 8), &Device::Cpu)
            .unwrap();
        let fused = x.as_tensor().apply_op1(FusedElu).unwrap();
        let reference = x.as_tensor().elu(1.0).unwrap();
        let diff =
            |a: &Tensor, b: &Tensor| (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff(&fused, &reference) < 1e-6);
        let g1 = (fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (reference * &w).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(diff(g1.get(x.as_tensor()).unwrap(), g2.get(x.as_tensor()).unwrap()) < 1e-5);
    }
}
