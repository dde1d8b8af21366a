//! Actor and critic MLPs and the Gaussian policy head, with their backward passes written out,
//! over row-major `f32` buffers and faer's matrix products.
//!
//! A PPO minibatch is a handful of products of a 1,536-row batch with 100–512-wide layers. Under
//! candle's autograd the graph's allocations and elementwise passes cost as much again as the
//! products, and each product split across the cores waits on them at every layer; the update
//! ran at a quarter of the machine's matrix-product peak. Here a batch is cut into fixed blocks
//! of rows, each block's passes run on one core (one fork and join per batch), and the products
//! are nearly all the work (`quadnav bench ppo` prints the achieved rate beside the peak).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use quadnav_training_tools::fast_math::exp;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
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

/// `y = x Wᵀ + b`, PyTorch's `nn.Linear` layout: `weight` is `output × input`, row-major. The
/// same type holds a layer's gradients.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub input: usize,
    pub output: usize,
}

impl Linear {
    fn zeros(input: usize, output: usize) -> Self {
        Self { weight: vec![0.0; input * output], bias: vec![0.0; output], input, output }
    }
}

/// Rows per block, the unit of parallel work. A block of 256 rows keeps a single core's products
/// at its peak (`quadnav bench ppo`); the size is fixed, not the core count's, so that sums over
/// blocks, and with them a run and its resume, are the same on every machine.
pub const ROWS_PER_BLOCK: usize = 256;

/// Rows per block in inference: a rollout step's 256 rows are then split across the cores.
const INFERENCE_ROWS_PER_BLOCK: usize = 64;

fn view(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn view_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// ELU (α = 1), both sides computed and one selected, so a loop of it vectorizes.
fn elu(x: f32) -> f32 {
    let negative = exp(x.min(0.0)) - 1.0;
    if x > 0.0 { x } else { negative }
}

/// ELU's derivative written with its output y: 1 where y > 0, otherwise e^x = y + 1.
fn elu_grad_from_output(y: f32) -> f32 {
    if y > 0.0 { 1.0 } else { y + 1.0 }
}

/// A stack of linear layers with ELU between them (none after the last).
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

/// Every layer's output for one batch (after ELU for the hidden ones), kept for the backward
/// pass; reused across minibatches so the update allocates nothing after its first one.
#[derive(Default)]
pub struct Activations {
    outputs: Vec<Vec<f32>>,
    /// Two scratch buffers for the backward pass's running gradient.
    grad: [Vec<f32>; 2],
}

impl Mlp {
    /// Layers initialized like PyTorch's `nn.Linear`: weights and biases uniform in ±1/√fan_in,
    /// drawn from our seeded generator so that one seed gives one network.
    pub fn new(input: usize, hidden: &[usize], output: usize, rng: &mut ChaCha8Rng) -> Self {
        let mut sizes = vec![input];
        sizes.extend_from_slice(hidden);
        sizes.push(output);
        let layers = sizes
            .windows(2)
            .map(|w| {
                let (fan_in, fan_out) = (w[0], w[1]);
                let bound = 1.0 / (fan_in as f32).sqrt();
                let mut draw = |n: usize| (0..n).map(|_| rng.random_range(-bound..bound)).collect::<Vec<f32>>();
                let weight = draw(fan_in * fan_out);
                Linear { weight, bias: draw(fan_out), input: fan_in, output: fan_out }
            })
            .collect();
        Self { layers }
    }

    pub fn input(&self) -> usize {
        self.layers[0].input
    }

    pub fn output(&self) -> usize {
        self.layers[self.layers.len() - 1].output
    }

    /// The same layer sizes, all zero: the shape of this network's gradient.
    pub fn zeros_like(&self) -> Self {
        Self { layers: self.layers.iter().map(|l| Linear::zeros(l.input, l.output)).collect() }
    }

    /// The outputs for `rows` rows of `x`, blocks of rows in parallel.
    pub fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        assert_eq!(x.len(), rows * self.input(), "input rows × width");
        let blocks: Vec<Vec<f32>> = x
            .par_chunks(INFERENCE_ROWS_PER_BLOCK * self.input())
            .map(|block| {
                let mut acts = Activations::default();
                self.forward_into(block, block.len() / self.input(), &mut acts);
                acts.outputs.pop().expect("an MLP has a layer")
            })
            .collect();
        blocks.concat()
    }

    /// The forward pass of one block on this core, keeping every layer's output in `acts`;
    /// returns the last.
    pub fn forward_into<'a>(&self, x: &[f32], rows: usize, acts: &'a mut Activations) -> &'a [f32] {
        assert_eq!(x.len(), rows * self.input(), "input rows × width");
        acts.outputs.resize_with(self.layers.len(), Vec::new);
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            let (done, rest) = acts.outputs.split_at_mut(i);
            let input: &[f32] = if i == 0 { x } else { &done[i - 1] };
            let out = &mut rest[0];
            out.resize(rows * layer.output, 0.0);
            // The bias first, then the product added to it: one pass fewer than adding it after.
            out.chunks_mut(layer.output).for_each(|row| row.copy_from_slice(&layer.bias));
            matmul(
                view_mut(out, rows, layer.output),
                Accum::Add,
                view(input, rows, layer.input),
                view(&layer.weight, layer.output, layer.input).transpose(),
                1.0,
                Par::Seq,
            );
            if i < last {
                out.iter_mut().for_each(|v| *v = elu(*v));
            }
        }
        &acts.outputs[last]
    }

    /// The backward pass of the block `x` whose forward pass filled `acts`, on this core: writes into `grads`
    /// (shaped by [`Mlp::zeros_like`]) the gradient of a loss whose gradient with respect to the
    /// network's output is `grad_out`.
    pub fn backward(&self, x: &[f32], acts: &mut Activations, grad_out: &[f32], grads: &mut Mlp) {
        let rows = x.len() / self.input();
        let [mut g, mut next] = std::mem::take(&mut acts.grad);
        g.clear();
        g.extend_from_slice(grad_out);
        for i in (0..self.layers.len()).rev() {
            let layer = &self.layers[i];
            let input: &[f32] = if i == 0 { x } else { &acts.outputs[i - 1] };
            let grad = &mut grads.layers[i];
            matmul(
                view_mut(&mut grad.weight, layer.output, layer.input),
                Accum::Replace,
                view(&g, rows, layer.output).transpose(),
                view(input, rows, layer.input),
                1.0,
                Par::Seq,
            );
            grad.bias.iter_mut().for_each(|b| *b = 0.0);
            for row in g.chunks(layer.output) {
                grad.bias.iter_mut().zip(row).for_each(|(b, v)| *b += v);
            }
            if i == 0 {
                break;
            }
            next.resize(rows * layer.input, 0.0);
            matmul(
                view_mut(&mut next, rows, layer.input),
                Accum::Replace,
                view(&g, rows, layer.output),
                view(&layer.weight, layer.output, layer.input),
                1.0,
                Par::Seq,
            );
            next.iter_mut().zip(input).for_each(|(d, &y)| *d *= elu_grad_from_output(y));
            std::mem::swap(&mut g, &mut next);
        }
        acts.grad = [g, next];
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

/// softplus(p) = log(1 + e^p), written stably as max(p, 0) + log(1 + e^-|p|).
fn softplus(p: f64) -> f64 {
    p.max(0.0) + (-p.abs()).exp().ln_1p()
}

/// Actor, critic and the state-independent action noise. σ = softplus(p) + MIN_STD, so it is
/// positive by construction and no gradient step can make it NaN or negative. The same type
/// holds the gradient of a loss with respect to all of it.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorCritic {
    pub actor: Mlp,
    pub critic: Mlp,
    pub std_param: Vec<f32>,
}

impl ActorCritic {
    pub fn new(config: &NetworkConfig, actor_input: usize, critic_input: usize, actions: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let actor = Mlp::new(actor_input, &config.actor_hidden, actions, &mut rng);
        let critic = Mlp::new(critic_input, &config.critic_hidden, 1, &mut rng);
        Self { actor, critic, std_param: vec![std_param_for(config.init_std); actions] }
    }

    /// Everything zero: the shape of this network's gradient.
    pub fn zeros_like(&self) -> Self {
        Self { actor: self.actor.zeros_like(), critic: self.critic.zeros_like(), std_param: vec![0.0; self.actions()] }
    }

    pub fn actor_input(&self) -> usize {
        self.actor.input()
    }

    pub fn critic_input(&self) -> usize {
        self.critic.input()
    }

    pub fn actions(&self) -> usize {
        self.actor.output()
    }

    /// σ per action dimension.
    pub fn std(&self) -> Vec<f32> {
        self.std_param.iter().map(|&p| (softplus(f64::from(p)) + MIN_STD) as f32).collect()
    }

    /// dσ/dp per action dimension: the logistic function of p.
    pub fn std_slope(&self) -> Vec<f32> {
        self.std_param.iter().map(|&p| (1.0 / (1.0 + (-f64::from(p)).exp())) as f32).collect()
    }

    /// Sets σ to `std` in every action dimension (a fine-tune restarting exploration).
    pub fn set_std(&mut self, std: f64) {
        self.std_param.iter_mut().for_each(|p| *p = std_param_for(std));
    }

    /// Mean actions for `rows` rows of normalized actor observations.
    pub fn action_mean(&self, actor_obs: &[f32], rows: usize) -> Vec<f32> {
        self.actor.forward(actor_obs, rows)
    }

    /// Values for `rows` rows of normalized critic observations.
    pub fn value(&self, critic_obs: &[f32], rows: usize) -> Vec<f32> {
        self.critic.forward(critic_obs, rows)
    }

    /// Every parameter with its name and shape, sorted by name: the order of checkpoints and of
    /// the optimizer's moments.
    pub fn named_params(&self) -> Vec<(String, Vec<usize>, &[f32])> {
        let mut params = vec![("std_param".to_string(), vec![self.std_param.len()], self.std_param.as_slice())];
        for (prefix, mlp) in [("actor", &self.actor), ("critic", &self.critic)] {
            for (i, l) in mlp.layers.iter().enumerate() {
                params.push((format!("{prefix}.{i}.weight"), vec![l.output, l.input], &l.weight));
                params.push((format!("{prefix}.{i}.bias"), vec![l.output], &l.bias));
            }
        }
        params.sort_by(|a, b| a.0.cmp(&b.0));
        params
    }

    /// [`ActorCritic::named_params`], writable, in the same order.
    pub fn named_params_mut(&mut self) -> Vec<(String, &mut [f32])> {
        let mut params = vec![("std_param".to_string(), self.std_param.as_mut_slice())];
        for (prefix, mlp) in [("actor", &mut self.actor), ("critic", &mut self.critic)] {
            for (i, l) in mlp.layers.iter_mut().enumerate() {
                params.push((format!("{prefix}.{i}.weight"), &mut l.weight));
                params.push((format!("{prefix}.{i}.bias"), &mut l.bias));
            }
        }
        params.sort_by(|a, b| a.0.cmp(&b.0));
        params
    }
}

/// Entropy of the diagonal Gaussian (the same for every row, since σ is state-independent).
pub fn entropy(std: &[f32]) -> f64 {
    let k = std.len() as f64;
    std.iter().map(|s| f64::from(*s).ln()).sum::<f64>() + 0.5 * k * (1.0 + (2.0 * std::f64::consts::PI).ln())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Σ w ⊙ f(x) for a fixed w: a loss whose gradient with respect to the output is w.
    fn weighted_sum(out: &[f32], w: &[f32]) -> f64 {
        out.iter().zip(w).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum()
    }

    #[test]
    fn the_backward_pass_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mlp = Mlp::new(5, &[7, 6], 3, &mut rng);
        let rows = 9;
        let x: Vec<f32> = (0..rows * 5).map(|i| ((i as f32) * 0.71).sin() * 1.5).collect();
        let w: Vec<f32> = (0..rows * 3).map(|i| ((i as f32) * 0.37).cos()).collect();
        let mut acts = Activations::default();
        mlp.forward_into(&x, rows, &mut acts);
        let mut grads = mlp.zeros_like();
        mlp.backward(&x, &mut acts, &w, &mut grads);
        let h = 1e-2f32;
        let mut checked = 0;
        for layer in 0..mlp.layers.len() {
            for (which, len) in [(0, mlp.layers[layer].weight.len()), (1, mlp.layers[layer].bias.len())] {
                for idx in (0..len).step_by(3) {
                    let at = |delta: f32| {
                        let mut m = mlp.clone();
                        let p = if which == 0 { &mut m.layers[layer].weight } else { &mut m.layers[layer].bias };
                        p[idx] += delta;
                        weighted_sum(&m.forward(&x, rows), &w)
                    };
                    let numeric = (at(h) - at(-h)) / (2.0 * f64::from(h));
                    let g = &grads.layers[layer];
                    let analytic = f64::from(if which == 0 { g.weight[idx] } else { g.bias[idx] });
                    assert!(
                        (numeric - analytic).abs() < 2e-3 * (1.0 + numeric.abs()),
                        "layer {layer}: {numeric} vs {analytic}"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 30);
    }

    #[test]
    fn a_forward_pass_is_the_same_for_one_row_or_a_batch_of_blocks() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mlp = Mlp::new(4, &[300, 130], 2, &mut rng);
        let rows = 3 * INFERENCE_ROWS_PER_BLOCK + 20;
        let x: Vec<f32> = (0..rows * 4).map(|i| ((i as f32) * 0.13).sin()).collect();
        let batch = mlp.forward(&x, rows);
        for r in [0, 77, INFERENCE_ROWS_PER_BLOCK, rows - 1] {
            let one = mlp.forward(&x[r * 4..(r + 1) * 4], 1);
            for j in 0..2 {
                assert!((one[j] - batch[r * 2 + j]).abs() < 1e-5);
            }
        }
        // ELU between layers: a hand evaluation of the first row.
        let row = &x[0..4];
        let mut h: Vec<f32> = row.to_vec();
        for (i, l) in mlp.layers.iter().enumerate() {
            let mut y: Vec<f32> = (0..l.output)
                .map(|o| l.bias[o] + (0..l.input).map(|k| l.weight[o * l.input + k] * h[k]).sum::<f32>())
                .collect();
            if i + 1 < mlp.layers.len() {
                y.iter_mut().for_each(|v| *v = elu(*v));
            }
            h = y;
        }
        assert!((h[0] - batch[0]).abs() < 1e-4 && (h[1] - batch[1]).abs() < 1e-4);
    }

    #[test]
    fn elu_is_the_identity_above_zero_and_e_to_the_x_minus_one_below() {
        assert_eq!(elu(2.5), 2.5);
        assert!((elu(-1.0) - (-0.632_120_56)).abs() < 1e-7);
        assert!((elu(-100.0) + 1.0).abs() < 1e-7);
        assert!((elu_grad_from_output(elu(-0.5)) - (-0.5f32).exp()).abs() < 1e-6);
    }

    #[test]
    fn sigma_starts_at_init_std_and_its_slope_is_the_derivative() {
        let config = NetworkConfig { actor_hidden: vec![3], critic_hidden: vec![3], init_std: 0.4 };
        let mut net = ActorCritic::new(&config, 2, 2, 3, 0);
        assert!(net.std().iter().all(|s| (s - 0.4).abs() < 1e-6));
        let (s0, slope) = (net.std()[0], net.std_slope()[0]);
        net.std_param[0] += 1e-3;
        assert!(((net.std()[0] - s0) / 1e-3 - slope).abs() < 1e-3);
        net.set_std(0.9);
        assert!(net.std().iter().all(|s| (s - 0.9).abs() < 1e-6));
    }
}
