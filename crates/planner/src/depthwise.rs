//! Depthwise 2-D convolution (one k × k filter per channel) as a dedicated CPU kernel, with its
//! gradients for training. candle runs a grouped convolution as one convolution per group: for
//! EfficientNet-B0's depthwise layers that is hundreds of tiny im2col + matrix products per
//! layer, most of a plan's time.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// "Same" padding as TensorFlow computes it (EfficientNet's convention): the output is
/// ceil(input / stride), and an odd total padding puts the extra row and column at the end.
pub fn same_padding(input: usize, kernel: usize, stride: usize) -> (usize, usize) {
    let output = input.div_ceil(stride);
    let total = ((output - 1) * stride + kernel).saturating_sub(input);
    (total / 2, total - total / 2)
}

struct Depthwise {
    stride: usize,
    kernel: usize,
}

fn f32_slice<'a>(storage: &'a CpuStorage, layout: &Layout, what: &str) -> Result<&'a [f32]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("depthwise conv: non-contiguous {what}")))?;
    match storage {
        CpuStorage::F32(v) => Ok(&v[start..end]),
        _ => Err(candle_core::Error::Msg(format!("depthwise conv: {what} must be f32"))),
    }
}

impl CustomOp2 for Depthwise {
    fn name(&self) -> &'static str {
        "depthwise-conv2d"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l1.shape().dims4()?;
        let (x, weights) = (f32_slice(s1, l1, "input")?, f32_slice(s2, l2, "weight")?);
        let (k, s) = (self.kernel, self.stride);
        if weights.len() != c * k * k {
            candle_core::bail!("depthwise conv: weight has {} values, expected {c}×1×{k}×{k}", weights.len());
        }
        let (pad_top, _) = same_padding(h, k, s);
        let (pad_left, _) = same_padding(w, k, s);
        let (oh, ow) = (h.div_ceil(s), w.div_ceil(s));
        let mut out = vec![0f32; b * c * oh * ow];
        // Each plane is copied once into a zero-padded buffer, so the inner loops run without
        // bounds checks and, at stride 1, vectorize.
        let (ph, pw) = ((oh - 1) * s + k, (ow - 1) * s + k);
        out.par_chunks_mut(oh * ow).enumerate().for_each_init(
            || vec![0f32; ph * pw],
            |padded, (plane, y)| {
                let channel = plane % c;
                let x = &x[plane * h * w..(plane + 1) * h * w];
                for (row, input) in x.chunks(w).enumerate().take(ph.saturating_sub(pad_top)) {
                    let cols = w.min(pw - pad_left);
                    padded[(row + pad_top) * pw + pad_left..][..cols].copy_from_slice(&input[..cols]);
                }
                let filter = &weights[channel * k * k..(channel + 1) * k * k];
                for oy in 0..oh {
                    let row = &mut y[oy * ow..(oy + 1) * ow];
                    for ky in 0..k {
                        let input = &padded[(oy * s + ky) * pw..(oy * s + ky + 1) * pw];
                        for kx in 0..k {
                            let f = filter[ky * k + kx];
                            if s == 1 {
                                for (o, &v) in row.iter_mut().zip(&input[kx..kx + ow]) {
                                    *o += f * v;
                                }
                            } else {
                                for (ox, o) in row.iter_mut().enumerate() {
                                    *o += f * input[ox * s + kx];
                                }
                            }
                        }
                    }
                }
            },
        );
        Ok((CpuStorage::F32(out), Shape::from((b, c, oh, ow))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let op = |wanted| DepthwiseGrad { stride: self.stride, kernel: self.kernel, wanted };
        let grad_x = x.apply_op3_no_bwd(weight, &grad, &op(Wanted::Input))?;
        let grad_w = x.apply_op3_no_bwd(weight, &grad, &op(Wanted::Weight))?;
        Ok((Some(grad_x), Some(grad_w)))
    }
}

#[derive(Clone, Copy)]
enum Wanted {
    Input,
    Weight,
}

/// The gradients of `Depthwise` with respect to its input or its weight, from (input, weight,
/// output gradient).
struct DepthwiseGrad {
    stride: usize,
    kernel: usize,
    wanted: Wanted,
}

impl CustomOp3 for DepthwiseGrad {
    fn name(&self) -> &'static str {
        "depthwise-conv2d-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l1.shape().dims4()?;
        let (x, weights, grad) =
            (f32_slice(s1, l1, "input")?, f32_slice(s2, l2, "weight")?, f32_slice(s3, l3, "gradient")?);
        let (k, s) = (self.kernel, self.stride);
        let (pad_top, _) = same_padding(h, k, s);
        let (pad_left, _) = same_padding(w, k, s);
        let (oh, ow) = (h.div_ceil(s), w.div_ceil(s));
        // As in the forward pass, each plane works in a zero-padded buffer of ph × pw, so the
        // inner loops are plain row operations (vectorized at stride 1).
        let (ph, pw) = ((oh - 1) * s + k, (ow - 1) * s + k);
        let rows = h.min(ph.saturating_sub(pad_top));
        let cols = w.min(pw - pad_left);
        match self.wanted {
            Wanted::Input => {
                let mut out = vec![0f32; b * c * h * w];
                out.par_chunks_mut(h * w).enumerate().for_each_init(
                    || vec![0f32; ph * pw],
                    |padded, (plane, gx)| {
                        padded.fill(0.0);
                        let filter = &weights[(plane % c) * k * k..(plane % c + 1) * k * k];
                        let g = &grad[plane * oh * ow..(plane + 1) * oh * ow];
                        for (oy, g_row) in g.chunks(ow).enumerate() {
                            for ky in 0..k {
                                let target = &mut padded[(oy * s + ky) * pw..(oy * s + ky + 1) * pw];
                                for kx in 0..k {
                                    let f = filter[ky * k + kx];
                                    if s == 1 {
                                        for (t, &v) in target[kx..kx + ow].iter_mut().zip(g_row) {
                                            *t += f * v;
                                        }
                                    } else {
                                        for (ox, &v) in g_row.iter().enumerate() {
                                            target[ox * s + kx] += f * v;
                                        }
                                    }
                                }
                            }
                        }
                        for (row, gx_row) in gx.chunks_mut(w).enumerate().take(rows) {
                            gx_row[..cols].copy_from_slice(&padded[(row + pad_top) * pw + pad_left..][..cols]);
                        }
                    },
                );
                Ok((CpuStorage::F32(out), Shape::from((b, c, h, w))))
            }
            Wanted::Weight => {
                let per_plane: Vec<Vec<f32>> = (0..b * c)
                    .into_par_iter()
                    .map_init(
                        || vec![0f32; ph * pw],
                        |padded, plane| {
                            let xs = &x[plane * h * w..(plane + 1) * h * w];
                            for (row, input) in xs.chunks(w).enumerate().take(rows) {
                                padded[(row + pad_top) * pw + pad_left..][..cols].copy_from_slice(&input[..cols]);
                            }
                            let g = &grad[plane * oh * ow..(plane + 1) * oh * ow];
                            let mut gw = vec![0f32; k * k];
                            for (oy, g_row) in g.chunks(ow).enumerate() {
                                for ky in 0..k {
                                    let source = &padded[(oy * s + ky) * pw..(oy * s + ky + 1) * pw];
                                    for kx in 0..k {
                                        gw[ky * k + kx] += if s == 1 {
                                            source[kx..kx + ow].iter().zip(g_row).map(|(a, b)| a * b).sum::<f32>()
                                        } else {
                                            g_row
                                                .iter()
                                                .enumerate()
                                                .map(|(ox, &v)| source[ox * s + kx] * v)
                                                .sum::<f32>()
                                        };
                                    }
                                }
                            }
                            gw
                        },
                    )
                    .collect();
                let mut out = vec![0f32; c * k * k];
                for (plane, gw) in per_plane.iter().enumerate() {
                    let channel = plane % c;
                    for (o, v) in out[channel * k * k..(channel + 1) * k * k].iter_mut().zip(gw) {
                        *o += v;
                    }
                }
                Ok((CpuStorage::F32(out), Shape::from((c, 1, k, k))))
            }
        }
    }
}

/// Depthwise convolution of `x` (B × C × H × W) with `weight` (C × 1 × k × k), "same" padding.
pub fn depthwise_conv2d(x: &Tensor, weight: &Tensor, stride: usize) -> Result<Tensor> {
    let kernel = weight.dim(3)?;
    x.contiguous()?.apply_op2(&weight.contiguous()?, Depthwise { stride, kernel })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// The same convolution through candle's generic grouped path.
    fn reference(x: &Tensor, weight: &Tensor, stride: usize) -> Tensor {
        let (_, c, h, w) = x.dims4().unwrap();
        let k = weight.dim(3).unwrap();
        let (top, bottom) = same_padding(h, k, stride);
        let (left, right) = same_padding(w, k, stride);
        let padded = x.pad_with_zeros(2, top, bottom).unwrap().pad_with_zeros(3, left, right).unwrap();
        padded.conv2d(weight, 0, stride, 1, c).unwrap()
    }

    #[test]
    fn gradients_match_the_grouped_convolution() {
        let dev = Device::Cpu;
        for (k, s, size) in [(3, 1, 7), (5, 2, 9), (3, 2, 8)] {
            let x =
                candle_core::Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 3, size, size), &dev).unwrap()).unwrap();
            let wt = candle_core::Var::from_tensor(&Tensor::randn(0f32, 1.0, (3, 1, k, k), &dev).unwrap()).unwrap();
            // A loss that weighs every output differently.
            let probe = Tensor::randn(0f32, 1.0, (2, 3, size.div_ceil(s), size.div_ceil(s)), &dev).unwrap();
            let ours =
                (depthwise_conv2d(x.as_tensor(), wt.as_tensor(), s).unwrap() * &probe).unwrap().sum_all().unwrap();
            let theirs = (reference(x.as_tensor(), wt.as_tensor(), s) * &probe).unwrap().sum_all().unwrap();
            let (g1, g2) = (ours.backward().unwrap(), theirs.backward().unwrap());
            for var in [&x, &wt] {
                let (a, b) = (g1.get(var.as_tensor()).unwrap(), g2.get(var.as_tensor()).unwrap());
                let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
                assert!(diff < 1e-4, "k {k} s {s}: gradient differs by {diff}");
            }
        }
    }

    #[test]
    fn matches_the_grouped_convolution_for_every_kernel_and_stride() {
        let dev = Device::Cpu;
        for (k, s, size) in [(3, 1, 9), (3, 2, 10), (5, 1, 7), (5, 2, 12), (5, 2, 3), (3, 2, 3)] {
            let x = Tensor::randn(0f32, 1.0, (2, 3, size, size + 1), &dev).unwrap();
            let wt = Tensor::randn(0f32, 1.0, (3, 1, k, k), &dev).unwrap();
            let ours = depthwise_conv2d(&x, &wt, s).unwrap();
            let theirs = reference(&x, &wt, s);
            assert_eq!(ours.dims(), theirs.dims(), "k {k} s {s} size {size}");
            let diff = (ours - theirs).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(diff < 1e-4, "k {k} s {s} size {size}: {diff}");
        }
    }
}
