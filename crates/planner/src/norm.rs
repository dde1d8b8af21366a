//! GroupNorm followed by an activation, fused into one CPU pass forward and one backward.
//! candle's `GroupNorm` runs nine tensor operations (reshape, two reductions, subtract, square,
//! divide, square root, scale, shift), each allocating, and the activation adds two to five
//! more; in NoMaD every convolution is followed by one, so at 96 × 96 they cost more than the
//! convolutions, and in training their recorded graph cost more than everything else together.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use candle_nn::{Module, VarBuilder};
use quadnav_training_tools::fast_math::{exp, vectorized};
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

impl GroupNormAct {
    /// On channels-last B × … × C (the image encoders' layout).
    pub fn forward_channels_last(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, true)
    }

    fn apply(&self, x: &Tensor, channels_last: bool) -> Result<Tensor> {
        let op = FusedGroupNorm { groups: self.groups, eps: self.eps, activation: self.activation, channels_last };
        let x = x.contiguous()?;
        if self.weight.track_op() || self.bias.track_op() || x.track_op() {
            x.apply_op3(&self.weight, &self.bias, op)
        } else {
            x.apply_op3_no_bwd(&self.weight, &self.bias, &op)
        }
    }
}

impl Module for GroupNormAct {
    /// On B × C × … .
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.apply(x, false)
    }
}

/// GroupNorm and activation in one pass, with a hand-written backward pass (two passes over
/// the values again) where candle's composed GroupNorm would record a dozen operations, each
/// allocating, for the backward pass to replay.
struct FusedGroupNorm {
    groups: usize,
    eps: f64,
    activation: Activation,
    /// B × … × C rather than B × C × … .
    channels_last: bool,
}

/// Below this many values per call the work is not split across cores; above it, channels
/// first splits it by group of a sample, channels last by sample.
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

/// The activation of z, element by element over `out`, with z = v · scale + shift per channel
/// (one loop per activation, so each is a plain loop the compiler vectorizes).
#[inline(always)]
fn normalize_pixel(activation: Activation, out: &mut [f32], input: &[f32], scale: &[f32], shift: &[f32]) {
    let values = out.iter_mut().zip(input).zip(scale.iter().zip(shift));
    match activation {
        Activation::Identity => values.for_each(|((o, &v), (&a, &b))| *o = v * a + b),
        Activation::Silu => values.for_each(|((o, &v), (&a, &b))| *o = silu(v * a + b)),
        Activation::Mish => values.for_each(|((o, &v), (&a, &b))| *o = mish_scalar(v * a + b)),
    }
}

/// One channels-last sample (pixels × C) of a backward pass, with its per-channel statistics.
struct SampleGradient<'a> {
    input: &'a [f32],
    upstream: &'a [f32],
    mean: &'a [f32],
    inv_std: &'a [f32],
    w: &'a [f32],
    b: &'a [f32],
}

impl SampleGradient<'_> {
    /// With x̂ the normalized input and g = ∂L/∂out · act′(w x̂ + b): h = g w into `out`, and
    /// Σ g x̂ and Σ g per channel added into `dw` and `db`.
    #[inline(always)]
    fn first_pass(&self, slope: impl Fn(f32) -> f32, out: &mut [f32], dw: &mut [f32], db: &mut [f32]) {
        let c = self.w.len();
        let (mean, inv_std, w, b) = (&self.mean[..c], &self.inv_std[..c], &self.w[..c], &self.b[..c]);
        let (dw, db) = (&mut dw[..c], &mut db[..c]);
        let pixels = self.input.chunks_exact(c).zip(self.upstream.chunks_exact(c));
        for ((pixel, up), out) in pixels.zip(out.chunks_exact_mut(c)) {
            let (pixel, up, out) = (&pixel[..c], &up[..c], &mut out[..c]);
            for i in 0..c {
                let xhat = (pixel[i] - mean[i]) * inv_std[i];
                let g = up[i] * slope(w[i] * xhat + b[i]);
                dw[i] += g * xhat;
                db[i] += g;
                out[i] = g * w[i];
            }
        }
    }
}

impl FusedGroupNorm {
    /// Per channel of one channels-last sample (pixels × C): its group's mean and
    /// 1 / standard deviation, from per-channel sums over the pixels.
    #[inline(always)]
    fn channel_statistics(&self, sample: &[f32], channels: usize) -> (Vec<f32>, Vec<f32>) {
        let per_group = channels / self.groups;
        let n = (sample.len() / self.groups) as f64;
        // Each group's total of `per_channel`, repeated for each of its channels.
        let per_group_total = |per_channel: &[f32], f: &dyn Fn(f64) -> f32| -> Vec<f32> {
            per_channel
                .chunks(per_group)
                .flat_map(|group| std::iter::repeat_n(f(group.iter().map(|&v| f64::from(v)).sum()), per_group))
                .collect()
        };
        let mut sums = vec![0f32; channels];
        for pixel in sample.chunks_exact(channels) {
            sums.iter_mut().zip(pixel).for_each(|(s, &v)| *s += v);
        }
        let mean = per_group_total(&sums, &|total| (total / n) as f32);
        let mut squares = vec![0f32; channels];
        for pixel in sample.chunks_exact(channels) {
            squares.iter_mut().zip(pixel).zip(&mean).for_each(|((s, &v), &m)| *s += (v - m) * (v - m));
        }
        let inv_std = per_group_total(&squares, &|total| (1.0 / (total / n + self.eps).sqrt()) as f32);
        (mean, inv_std)
    }

    /// The forward pass on `samples` channels-last samples.
    fn forward_channels_last(&self, x: &[f32], weight: &[f32], bias: &[f32], samples: usize) -> Vec<f32> {
        let channels = weight.len();
        let mut y = vec![0f32; x.len()];
        let normalize = |(input, out): (&[f32], &mut [f32])| {
            vectorized(
                #[inline(always)]
                || {
                    let (mean, inv_std) = self.channel_statistics(input, channels);
                    let scale: Vec<f32> = weight.iter().zip(&inv_std).map(|(w, s)| w * s).collect();
                    let shift: Vec<f32> = bias.iter().zip(&mean).zip(&scale).map(|((b, m), s)| b - m * s).collect();
                    for (input, out) in input.chunks_exact(channels).zip(out.chunks_exact_mut(channels)) {
                        normalize_pixel(self.activation, out, input, &scale, &shift);
                    }
                },
            )
        };
        // At least 1: chunks of 0 values panic, and an empty input has no sample to normalize.
        let per_sample = (x.len() / samples.max(1)).max(1);
        if x.len() >= PARALLEL_MIN {
            x.par_chunks(per_sample).zip(y.par_chunks_mut(per_sample)).for_each(normalize);
        } else {
            x.chunks(per_sample).zip(y.chunks_mut(per_sample)).for_each(normalize);
        }
        y
    }

    /// The backward pass on `samples` channels-last samples: (∂L/∂x, ∂L/∂w, ∂L/∂b), as in
    /// [`CustomOp3::bwd`] for channels first.
    fn backward_channels_last(
        &self,
        xs: &[f32],
        gs: &[f32],
        w: &[f32],
        b: &[f32],
        samples: usize,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let channels = w.len();
        let per_sample = (xs.len() / samples.max(1)).max(1);
        let n = (per_sample / self.groups) as f64;
        let mut dx = vec![0f32; xs.len()];
        let backward = |((input, upstream), out): ((&[f32], &[f32]), &mut [f32])| -> (Vec<f32>, Vec<f32>) {
            vectorized(
                #[inline(always)]
                || self.backward_sample_channels_last(input, upstream, out, w, b, n),
            )
        };
        let partials: Vec<(Vec<f32>, Vec<f32>)> = if xs.len() >= PARALLEL_MIN {
            xs.par_chunks(per_sample)
                .zip(gs.par_chunks(per_sample))
                .zip(dx.par_chunks_mut(per_sample))
                .map(backward)
                .collect()
        } else {
            xs.chunks(per_sample).zip(gs.chunks(per_sample)).zip(dx.chunks_mut(per_sample)).map(backward).collect()
        };
        let (mut dw, mut db) = (vec![0f32; channels], vec![0f32; channels]);
        for (w_part, b_part) in &partials {
            dw.iter_mut().zip(w_part).for_each(|(t, v)| *t += v);
            db.iter_mut().zip(b_part).for_each(|(t, v)| *t += v);
        }
        (dx, dw, db)
    }

    /// One channels-last sample's backward pass: ∂L/∂x into `out`, and the sample's
    /// (∂L/∂w, ∂L/∂b); `n` is the number of values per group.
    #[inline(always)]
    fn backward_sample_channels_last(
        &self,
        input: &[f32],
        upstream: &[f32],
        out: &mut [f32],
        w: &[f32],
        b: &[f32],
        n: f64,
    ) -> (Vec<f32>, Vec<f32>) {
        let channels = w.len();
        let (mean, inv_std) = self.channel_statistics(input, channels);
        let (mut dw, mut db) = (vec![0f32; channels], vec![0f32; channels]);
        let sample = SampleGradient { input, upstream, mean: &mean, inv_std: &inv_std, w, b };
        // The activation chosen here, outside the loops, so each loop is a plain one the
        // compiler vectorizes.
        match self.activation {
            Activation::Identity => sample.first_pass(|_| 1.0, out, &mut dw, &mut db),
            Activation::Silu => sample.first_pass(|z| activation_slope(Activation::Silu, z), out, &mut dw, &mut db),
            Activation::Mish => sample.first_pass(|z| activation_slope(Activation::Mish, z), out, &mut dw, &mut db),
        }
        // The group means of h and of h x̂, repeated per channel.
        let per_group = channels / self.groups;
        let group_mean = |partial: &[f32]| -> Vec<f32> {
            partial
                .chunks(per_group)
                .zip(w.chunks(per_group))
                .flat_map(|(partial, w)| {
                    let total: f64 = partial.iter().zip(w).map(|(&p, &w)| f64::from(p * w)).sum();
                    std::iter::repeat_n((total / n) as f32, per_group)
                })
                .collect()
        };
        let (mean_h, mean_hx) = (group_mean(&db), group_mean(&dw));
        let (mean, inv_std, mean_h, mean_hx) =
            (&mean[..channels], &inv_std[..channels], &mean_h[..channels], &mean_hx[..channels]);
        for (pixel, out) in input.chunks_exact(channels).zip(out.chunks_exact_mut(channels)) {
            let (pixel, out) = (&pixel[..channels], &mut out[..channels]);
            for c in 0..channels {
                let xhat = (pixel[c] - mean[c]) * inv_std[c];
                out[c] = inv_std[c] * (out[c] - mean_h[c] - xhat * mean_hx[c]);
            }
        }
        (dw, db)
    }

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
        let channel_dim = if self.channels_last { dims[dims.len() - 1] } else { channels };
        if weight.len() != channel_dim || bias.len() != channel_dim {
            candle_core::bail!("group norm: {} weights for {channel_dim} channels ({dims:?})", weight.len());
        }
        if self.channels_last {
            return Ok((
                CpuStorage::F32(self.forward_channels_last(x, weight, bias, dims[0])),
                x_layout.shape().clone(),
            ));
        }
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
        let device = x.device();
        if self.channels_last {
            let (dx, dw, db) = self.backward_channels_last(&xs, &gs, &w, &b, dims[0]);
            return Ok((
                Some(Tensor::from_vec(dx, dims, device)?),
                Some(Tensor::from_vec(dw, w.len(), device)?),
                Some(Tensor::from_vec(db, w.len(), device)?),
            ));
        }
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

    #[test]
    fn channels_last_matches_channels_first_forward_and_backward() {
        let dev = Device::Cpu;
        let weight = candle_core::Var::from_tensor(&Tensor::randn(1f32, 0.5, 32, &dev).unwrap()).unwrap();
        let bias = candle_core::Var::from_tensor(&Tensor::randn(0f32, 0.5, 32, &dev).unwrap()).unwrap();
        for activation in [Activation::Identity, Activation::Silu, Activation::Mish] {
            // Large enough for the parallel path, and a small one for the sequential path.
            for shape in [(3, 32, 6, 7), (2, 32, 30, 20)] {
                let x = candle_core::Var::from_tensor(&(Tensor::randn(0.3f32, 2.0, shape, &dev).unwrap())).unwrap();
                let upstream = Tensor::randn(0f32, 1.0, shape, &dev).unwrap();
                let norm = GroupNormAct {
                    weight: weight.as_tensor().clone(),
                    bias: bias.as_tensor().clone(),
                    groups: 4,
                    eps: 1e-5,
                    activation,
                };
                let first = norm.forward(x.as_tensor()).unwrap();
                let last = norm
                    .forward_channels_last(&x.as_tensor().permute((0, 2, 3, 1)).unwrap())
                    .unwrap()
                    .permute((0, 3, 1, 2))
                    .unwrap();
                let diff = (&first - &last).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(diff < 1e-4, "{activation:?} {shape:?}: outputs differ by {diff}");
                let ours = (first * &upstream).unwrap().sum_all().unwrap().backward().unwrap();
                let theirs = (last * &upstream).unwrap().sum_all().unwrap().backward().unwrap();
                for (name, var) in [("x", &x), ("weight", &weight), ("bias", &bias)] {
                    let (a, b) = (ours.get(var.as_tensor()).unwrap(), theirs.get(var.as_tensor()).unwrap());
                    let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                    let scale = a.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                    assert!(diff < 1e-4 * scale.max(1.0), "{activation:?} {shape:?} {name}: {diff} of {scale}");
                }
            }
        }
    }
}
