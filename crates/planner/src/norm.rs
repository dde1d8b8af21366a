//! GroupNorm followed by an activation, fused into one CPU pass for inference. candle's
//! `GroupNorm` runs nine tensor operations (reshape, two reductions, subtract, square, divide,
//! square root, scale, shift), each allocating, and the activation adds two to five more; in
//! NoMaD every convolution is followed by one, so at 96 × 96 they cost more than the
//! convolutions. Training (where the parameters are variables) takes candle's path, which has
//! gradients.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use candle_nn::{GroupNorm, Module, VarBuilder};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    Identity,
    /// x · sigmoid(x) (EfficientNet's swish).
    Silu,
    /// x · tanh(softplus(x)) (Diffusion Policy's).
    Mish,
}

impl Activation {
    fn apply_tensor(self, x: &Tensor) -> Result<Tensor> {
        match self {
            Activation::Identity => Ok(x.clone()),
            Activation::Silu => x.silu(),
            Activation::Mish => x * (x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?.tanh()?,
        }
    }
}

#[inline(always)]
fn silu(x: f32) -> f32 {
    x / (1.0 + exp(-x))
}

/// x · tanh(softplus(x)) with one exponential: tanh(ln(1 + eˣ)) = n / (n + 2) with
/// n = eˣ (eˣ + 2); from x = 20 on the factor is 1 in f32, so capping there is exact.
#[inline(always)]
fn mish_scalar(x: f32) -> f32 {
    let e = exp(x.min(20.0));
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// eˣ to about 2e-7 relative, without branches or calls so that loops over it vectorize
/// (libm's expf is a call per element): x = n ln 2 + r with |r| ≤ ln 2 / 2, eʳ by its Taylor
/// polynomial of degree 7, 2ⁿ through the exponent bits.
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and subtracting 1.5 · 2²³ rounds to the nearest integer with plain arithmetic.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r / 5040.0))))));
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// Σ f(v) over a slice with eight independent f32 accumulators, so the loop vectorizes
/// (f32 is enough for the few thousand values of a group).
fn lane_sum(values: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    let mut lanes = [0f32; 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += f(v);
        }
    }
    lanes.iter().map(|&l| f64::from(l)).chain(rest.iter().map(|&v| f64::from(f(v)))).sum()
}

/// x · tanh(softplus(x)) on a tensor (for the places no norm precedes it).
pub fn mish(x: &Tensor) -> Result<Tensor> {
    Activation::Mish.apply_tensor(x)
}

pub struct GroupNormAct {
    generic: GroupNorm,
    weight: Tensor,
    bias: Tensor,
    groups: usize,
    eps: f64,
    activation: Activation,
}

impl GroupNormAct {
    pub fn new(groups: usize, channels: usize, eps: f64, activation: Activation, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get(channels, "weight")?;
        let bias = vb.get(channels, "bias")?;
        let generic = GroupNorm::new(weight.clone(), bias.clone(), channels, groups, eps)?;
        Ok(Self { generic, weight, bias, groups, eps, activation })
    }
}

impl Module for GroupNormAct {
    /// On B × C × … .
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if self.weight.is_variable() || self.bias.is_variable() || x.track_op() {
            return self.activation.apply_tensor(&self.generic.forward(x)?);
        }
        let op = FusedGroupNorm {
            groups: self.groups,
            eps: self.eps,
            activation: self.activation,
            weight: self.weight.to_vec1()?,
            bias: self.bias.to_vec1()?,
        };
        x.contiguous()?.apply_op1_no_bwd(&op)
    }
}

struct FusedGroupNorm {
    groups: usize,
    eps: f64,
    activation: Activation,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

/// Below this many values per call the work is split no further than by sample.
const PARALLEL_MIN: usize = 16 * 1024;

impl CustomOp1 for FusedGroupNorm {
    fn name(&self) -> &'static str {
        "group-norm-act"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let dims = layout.dims();
        let (channels, spatial) = (dims[1], dims[2..].iter().product::<usize>());
        let (start, end) =
            layout.contiguous_offsets().ok_or_else(|| candle_core::Error::Msg("group norm: non-contiguous".into()))?;
        let CpuStorage::F32(data) = storage else { candle_core::bail!("group norm: f32 only") };
        let x = &data[start..end];
        let per_group = channels / self.groups * spatial;
        let mut y = vec![0f32; x.len()];
        let normalize = |(index, out): (usize, &mut [f32])| {
            let input = &x[index * per_group..(index + 1) * per_group];
            let n = per_group as f64;
            let mean = lane_sum(input, |v| v) / n;
            let var = lane_sum(input, |v| (v - mean as f32) * (v - mean as f32)) / n;
            let inv_std = 1.0 / (var + self.eps).sqrt();
            let first_channel = (index % self.groups) * (channels / self.groups);
            for (c, (input, out)) in input.chunks(spatial).zip(out.chunks_mut(spatial)).enumerate() {
                let scale = (f64::from(self.weight[first_channel + c]) * inv_std) as f32;
                let shift = self.bias[first_channel + c] - mean as f32 * scale;
                // One loop per activation, so each is a plain loop the compiler vectorizes.
                let pairs = out.iter_mut().zip(input);
                match self.activation {
                    Activation::Identity => pairs.for_each(|(o, &v)| *o = v * scale + shift),
                    Activation::Silu => pairs.for_each(|(o, &v)| *o = silu(v * scale + shift)),
                    Activation::Mish => pairs.for_each(|(o, &v)| *o = mish_scalar(v * scale + shift)),
                }
            }
        };
        if x.len() >= PARALLEL_MIN {
            y.par_chunks_mut(per_group).enumerate().for_each(normalize);
        } else {
            y.chunks_mut(per_group).enumerate().for_each(normalize);
        }
        Ok((CpuStorage::F32(y), layout.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use std::collections::HashMap;

    #[test]
    fn the_polynomial_exponential_is_accurate_everywhere() {
        for i in -8700..=8800 {
            let x = i as f32 / 100.0;
            let (ours, libm) = (exp(x), x.exp());
            assert!((ours - libm).abs() <= 3e-7 * libm, "{x}: {ours} vs {libm}");
        }
    }

    #[test]
    fn the_fused_pass_matches_candle_for_every_activation() {
        let dev = Device::Cpu;
        let mut tensors = HashMap::new();
        tensors.insert("weight".to_string(), Tensor::randn(1f32, 0.5, 32, &dev).unwrap());
        tensors.insert("bias".to_string(), Tensor::randn(0f32, 0.5, 32, &dev).unwrap());
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
        for activation in [Activation::Identity, Activation::Silu, Activation::Mish] {
            let norm = GroupNormAct::new(8, 32, 1e-5, activation, vb.clone()).unwrap();
            for shape in [vec![2, 32, 5], vec![3, 32, 40, 40]] {
                let x = (Tensor::randn(0.3f32, 2.0, shape.as_slice(), &dev).unwrap() * 3.0).unwrap();
                let fused = norm.forward(&x).unwrap();
                let generic = activation.apply_tensor(&norm.generic.forward(&x).unwrap()).unwrap();
                let diff = (fused - generic).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(diff < 1e-4, "{activation:?} {shape:?}: {diff}");
            }
        }
    }
}
