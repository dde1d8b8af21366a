//! GroupNorm followed by an activation, fused into one CPU pass forward and one backward.
//! candle's `GroupNorm` runs nine tensor operations (reshape, two reductions, subtract, square,
//! divide, square root, scale, shift), each allocating, and the activation adds two to five
//! more; in NoMaD every convolution is followed by one, so at 96 × 96 they cost more than the
//! convolutions, and in training their recorded graph cost more than everything else together.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use candle_nn::{Module, VarBuilder};
use quadnav_training_tools::fast_math::exp;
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
    weight: Tensor,
    bias: Tensor,
    groups: usize,
    eps: f64,
    activation: Activation,
}

impl GroupNormAct {
    pub fn new(groups: usize, channels: usize, eps: f64, activation: Activation, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(channels, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(channels, "bias", candle_nn::Init::Const(0.0))?;
        if groups == 0 || !channels.is_multiple_of(groups) {
            candle_core::bail!("group norm: {channels} channels do not split into {groups} groups");
        }
        Ok(Self { weight, bias, groups, eps, activation })
    }
}

impl Module for GroupNormAct {
    /// On B × C × … .
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let op = FusedGroupNorm { groups: self.groups, eps: self.eps, activation: self.activation };
        let x = x.contiguous()?;
        if self.weight.track_op() || self.bias.track_op() || x.track_op() {
            x.apply_op3(&self.weight, &self.bias, op)
        } else {
            x.apply_op3_no_bwd(&self.weight, &self.bias, &op)
        }
    }
}

/// GroupNorm and activation in one pass, with a hand-written backward pass (one pass per group
/// again) where candle's composed GroupNorm would record a dozen operations, each allocating,
/// for the backward pass to replay.
struct FusedGroupNorm {
    groups: usize,
    eps: f64,
    activation: Activation,
}

/// Below this many values per call the work is split no further than by sample.
const PARALLEL_MIN: usize = 16 * 1024;

fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout) -> Result<&'a [f32]> {
    let (start, end) =
        layout.contiguous_offsets().ok_or_else(|| candle_core::Error::Msg("group norm: non-contiguous".into()))?;
    let CpuStorage::F32(data) = storage else { candle_core::bail!("group norm: f32 only") };
    Ok(&data[start..end])
}

/// The derivative of the activation at z.
#[inline(always)]
fn activation_slope(activation: Activation, z: f32) -> f32 {
    match activation {
        Activation::Identity => 1.0,
        Activation::Silu => {
            let s = 1.0 / (1.0 + exp(-z));
            s * (1.0 + z * (1.0 - s))
        }
        Activation::Mish => {
            // tanh(softplus(z)) = n / (n + 2) with n = e^z (e^z + 2); d softplus / dz = σ(z).
            let e = exp(z.min(20.0));
            let n = e * (e + 2.0);
            let t = n / (n + 2.0);
            t + z * (1.0 - t * t) * (e / (1.0 + e))
        }
    }
}

impl FusedGroupNorm {
    /// Per group: its mean and 1 / standard deviation.
    fn statistics(&self, input: &[f32]) -> (f32, f32) {
        let n = input.len() as f64;
        let mean = lane_sum(input, |v| v) / n;
        let var = lane_sum(input, |v| (v - mean as f32) * (v - mean as f32)) / n;
        (mean as f32, (1.0 / (var + self.eps).sqrt()) as f32)
    }
}

impl CustomOp3 for FusedGroupNorm {
    fn name(&self) -> &'static str {
        "group-norm-act"
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        weight: &CpuStorage,
        weight_layout: &Layout,
        bias: &CpuStorage,
        bias_layout: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let dims = x_layout.dims();
        let (channels, spatial) = (dims[1], dims[2..].iter().product::<usize>());
        let x = contiguous_f32(x, x_layout)?;
        let (weight, bias) = (contiguous_f32(weight, weight_layout)?, contiguous_f32(bias, bias_layout)?);
        let per_group = channels / self.groups * spatial;
        let mut y = vec![0f32; x.len()];
        let normalize = |(index, out): (usize, &mut [f32])| {
            let input = &x[index * per_group..(index + 1) * per_group];
            let (mean, inv_std) = self.statistics(input);
            let first_channel = (index % self.groups) * (channels / self.groups);
            for (c, (input, out)) in input.chunks(spatial).zip(out.chunks_mut(spatial)).enumerate() {
                let scale = weight[first_channel + c] * inv_std;
                let shift = bias[first_channel + c] - mean * scale;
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
        Ok((CpuStorage::F32(y), x_layout.shape().clone()))
    }

    /// With x̂ the normalized input, z = w x̂ + b and g = ∂L/∂out · act′(z): ∂L/∂b = Σ g,
    /// ∂L/∂w = Σ g x̂, and ∂L/∂x = σ⁻¹ (h − mean(h) − x̂ mean(h x̂)) with h = g w, over each group.
    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dims = x.dims().to_vec();
        let (channels, spatial) = (dims[1], dims[2..].iter().product::<usize>());
        let xs = x.flatten_all()?.to_vec1::<f32>()?;
        let gs = grad.flatten_all()?.to_vec1::<f32>()?;
        let (w, b) = (weight.to_vec1::<f32>()?, bias.to_vec1::<f32>()?);
        let group_channels = channels / self.groups;
        let per_group = group_channels * spatial;
        let mut dx = vec![0f32; xs.len()];
        // Each group returns its channels' (∂L/∂w, ∂L/∂b) contributions.
        let backward = |(index, out): (usize, &mut [f32])| -> Vec<(f32, f32)> {
            let input = &xs[index * per_group..(index + 1) * per_group];
            let upstream = &gs[index * per_group..(index + 1) * per_group];
            let (mean, inv_std) = self.statistics(input);
            let first_channel = (index % self.groups) * group_channels;
            let mut partial = Vec::with_capacity(group_channels);
            let (mut sum_h, mut sum_hx) = (0f64, 0f64);
            for c in 0..group_channels {
                let (wc, bc) = (w[first_channel + c], b[first_channel + c]);
                let range = c * spatial..(c + 1) * spatial;
                let (mut dw, mut db) = (0f32, 0f32);
                for ((o, &v), &u) in out[range.clone()].iter_mut().zip(&input[range.clone()]).zip(&upstream[range]) {
                    let xhat = (v - mean) * inv_std;
                    let g = u * activation_slope(self.activation, wc * xhat + bc);
                    dw += g * xhat;
                    db += g;
                    // h = g w, kept in the output until the group's means are known.
                    *o = g * wc;
                }
                sum_h += f64::from(db * wc);
                sum_hx += f64::from(dw * wc);
                partial.push((dw, db));
            }
            let n = per_group as f64;
            let (mean_h, mean_hx) = ((sum_h / n) as f32, (sum_hx / n) as f32);
            for (o, &v) in out.iter_mut().zip(input) {
                let xhat = (v - mean) * inv_std;
                *o = inv_std * (*o - mean_h - xhat * mean_hx);
            }
            partial
        };
        let partials: Vec<Vec<(f32, f32)>> = if xs.len() >= PARALLEL_MIN {
            dx.par_chunks_mut(per_group).enumerate().map(backward).collect()
        } else {
            dx.chunks_mut(per_group).enumerate().map(backward).collect()
        };
        let (mut dw, mut db) = (vec![0f32; channels], vec![0f32; channels]);
        for (index, partial) in partials.iter().enumerate() {
            let first_channel = (index % self.groups) * group_channels;
            for (c, &(w, b)) in partial.iter().enumerate() {
                dw[first_channel + c] += w;
                db[first_channel + c] += b;
            }
        }
        let device = x.device();
        Ok((
            Some(Tensor::from_vec(dx, dims, device)?),
            Some(Tensor::from_vec(dw, channels, device)?),
            Some(Tensor::from_vec(db, channels, device)?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use std::collections::HashMap;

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
                let candle = candle_nn::GroupNorm::new(norm.weight.clone(), norm.bias.clone(), 32, 8, 1e-5).unwrap();
                let generic = activation.apply_tensor(&candle.forward(&x).unwrap()).unwrap();
                let diff = (fused - generic).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(diff < 1e-4, "{activation:?} {shape:?}: {diff}");
            }
        }
    }

    #[test]
    fn the_fused_gradients_match_candles_composed_ones() {
        let dev = Device::Cpu;
        let weight = candle_core::Var::from_tensor(&Tensor::randn(1f32, 0.5, 32, &dev).unwrap()).unwrap();
        let bias = candle_core::Var::from_tensor(&Tensor::randn(0f32, 0.5, 32, &dev).unwrap()).unwrap();
        for activation in [Activation::Identity, Activation::Silu, Activation::Mish] {
            let x = candle_core::Var::from_tensor(&(Tensor::randn(0.3f32, 2.0, (3, 32, 6, 7), &dev).unwrap())).unwrap();
            let upstream = Tensor::randn(0f32, 1.0, (3, 32, 6, 7), &dev).unwrap();
            let norm = GroupNormAct {
                weight: weight.as_tensor().clone(),
                bias: bias.as_tensor().clone(),
                groups: 8,
                eps: 1e-5,
                activation,
            };
            let candle =
                candle_nn::GroupNorm::new(weight.as_tensor().clone(), bias.as_tensor().clone(), 32, 8, 1e-5).unwrap();
            let fused = (norm.forward(x.as_tensor()).unwrap() * &upstream).unwrap().sum_all().unwrap();
            let composed = (activation.apply_tensor(&candle.forward(x.as_tensor()).unwrap()).unwrap() * &upstream)
                .unwrap()
                .sum_all()
                .unwrap();
            let (ours, theirs) = (fused.backward().unwrap(), composed.backward().unwrap());
            for (name, var) in [("x", &x), ("weight", &weight), ("bias", &bias)] {
                let (a, b) = (ours.get(var.as_tensor()).unwrap(), theirs.get(var.as_tensor()).unwrap());
                let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                let scale = b.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(diff < 1e-4 * scale.max(1.0), "{activation:?} {name}: {diff} of {scale}");
            }
        }
    }
}
