//! Depthwise 2-D convolution (one k × k filter per channel) on channels-last images
//! (B × H × W × C) as a dedicated CPU kernel, with its gradients for training. candle runs a
//! grouped convolution as one convolution per group: for EfficientNet-B0's depthwise layers that
//! is hundreds of tiny im2col + matrix products per layer. Channels last, each tap is one
//! multiply-add over a pixel's contiguous channels, which vectorizes at every image size and
//! stride (the last layers' images are 3 × 3 pixels, too short a row to vectorize along).

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use quadnav_training_tools::fast_math::vectorized;
use rayon::prelude::*;

/// "Same" padding as TensorFlow computes it (EfficientNet's convention): the output is
/// ceil(input / stride), and an odd total padding puts the extra row and column at the end.
pub fn same_padding(input: usize, kernel: usize, stride: usize) -> (usize, usize) {
    let output = input.div_ceil(stride);
    let total = ((output - 1) * stride + kernel).saturating_sub(input);
    (total / 2, total - total / 2)
}

/// Output rows of the weight gradient summed together before the blocks are added in order: a
/// fixed split, so the sum does not depend on the number of cores.
const ROWS_PER_BLOCK: usize = 8;

/// The sizes of one convolution: input B × H × W × C, output B × OH × OW × C.
#[derive(Clone, Copy)]
struct Geometry {
    batch: usize,
    h: usize,
    w: usize,
    c: usize,
    k: usize,
    stride: usize,
    oh: usize,
    ow: usize,
    pad_top: usize,
    pad_left: usize,
}

impl Geometry {
    fn new(layout: &Layout, kernel: usize, stride: usize) -> Result<Self> {
        let (batch, h, w, c) = layout.shape().dims4()?;
        Ok(Self {
            batch,
            h,
            w,
            c,
            k: kernel,
            stride,
            oh: h.div_ceil(stride),
            ow: w.div_ceil(stride),
            pad_top: same_padding(h, kernel, stride).0,
            pad_left: same_padding(w, kernel, stride).0,
        })
    }

    /// The input index that tap `tap` of output `o` reads, if it is inside the image (not padding).
    #[inline(always)]
    fn input_of(&self, o: usize, tap: usize, pad: usize, len: usize) -> Option<usize> {
        (o * self.stride + tap).checked_sub(pad).filter(|&i| i < len)
    }

    /// The output index whose tap `tap` reads input `i`, if there is one.
    #[inline(always)]
    fn output_of(&self, i: usize, tap: usize, pad: usize, len: usize) -> Option<usize> {
        let t = (i + pad).checked_sub(tap)?;
        (t.is_multiple_of(self.stride) && t / self.stride < len).then_some(t / self.stride)
    }

    /// out[n, y, x] += Σ over taps of taps[ky, kx] · source[n, link(y, ky), link(x, kx)], where
    /// the link lands inside `source` (images of `source_size` pixels); `out` has images of
    /// `out_size`. The forward pass links with `input_of`, the input gradient with `output_of`.
    /// Rows of the output are independent and split across cores.
    fn gather(
        &self,
        taps: &[f32],
        source: &[f32],
        (out_h, out_w): (usize, usize),
        (source_h, source_w): (usize, usize),
        link: impl Fn(&Self, usize, usize, usize, usize) -> Option<usize> + Sync,
    ) -> Vec<f32> {
        let (c, k) = (self.c, self.k);
        let mut out = vec![0f32; self.batch * out_h * out_w * c];
        out.par_chunks_mut(out_w * c).enumerate().for_each(|(row, y)| {
            vectorized(
                #[inline(always)]
                || {
                    let (n, oy) = (row / out_h, row % out_h);
                    for ky in 0..k {
                        let Some(sy) = link(self, oy, ky, self.pad_top, source_h) else { continue };
                        let source_row = &source[(n * source_h + sy) * source_w * c..][..source_w * c];
                        for (ox, pixel) in y.chunks_exact_mut(c).enumerate() {
                            for kx in 0..k {
                                let Some(sx) = link(self, ox, kx, self.pad_left, source_w) else { continue };
                                multiply_add(pixel, &taps[(ky * k + kx) * c..][..c], &source_row[sx * c..][..c]);
                            }
                        }
                    }
                },
            )
        });
        out
    }

    /// The filters rearranged from PyTorch's C × 1 × k × k to k × k × C, so each tap's weights
    /// lie along the channels as the pixels' values do.
    fn taps(&self, weights: &[f32]) -> Result<Vec<f32>> {
        let (c, kk) = (self.c, self.k * self.k);
        if weights.len() != c * kk {
            candle_core::bail!(
                "depthwise conv: weight has {} values, expected {c}×1×{}×{}",
                weights.len(),
                self.k,
                self.k
            );
        }
        Ok((0..kk * c).map(|i| weights[(i % c) * kk + i / c]).collect())
    }
}

/// out += a · b, element by element (vectorized).
#[inline(always)]
fn multiply_add(out: &mut [f32], a: &[f32], b: &[f32]) {
    for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
        *o += x * y;
    }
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
        let g = Geometry::new(l1, self.kernel, self.stride)?;
        let (x, taps) = (f32_slice(s1, l1, "input")?, g.taps(f32_slice(s2, l2, "weight")?)?);
        let out = g.gather(&taps, x, (g.oh, g.ow), (g.h, g.w), Geometry::input_of);
        Ok((CpuStorage::F32(out), Shape::from((g.batch, g.oh, g.ow, g.c))))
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
        let g = Geometry::new(l1, self.kernel, self.stride)?;
        let (x, grad) = (f32_slice(s1, l1, "input")?, f32_slice(s3, l3, "gradient")?);
        let taps = g.taps(f32_slice(s2, l2, "weight")?)?;
        let (c, k) = (g.c, g.k);
        match self.wanted {
            Wanted::Input => {
                // Each input pixel gathers the outputs that read it, so rows are independent.
                let out = g.gather(&taps, grad, (g.h, g.w), (g.oh, g.ow), Geometry::output_of);
                Ok((CpuStorage::F32(out), Shape::from((g.batch, g.h, g.w, c))))
            }
            Wanted::Weight => {
                let rows = g.batch * g.oh;
                let blocks: Vec<Vec<f32>> = (0..rows.div_ceil(ROWS_PER_BLOCK))
                    .into_par_iter()
                    .map(|block| {
                        vectorized(
                            #[inline(always)]
                            || {
                                let mut sums = vec![0f32; k * k * c];
                                for row in block * ROWS_PER_BLOCK..((block + 1) * ROWS_PER_BLOCK).min(rows) {
                                    let (n, oy) = (row / g.oh, row % g.oh);
                                    let upstream = &grad[row * g.ow * c..][..g.ow * c];
                                    for ky in 0..k {
                                        let Some(iy) = g.input_of(oy, ky, g.pad_top, g.h) else { continue };
                                        let input = &x[(n * g.h + iy) * g.w * c..][..g.w * c];
                                        for (ox, u) in upstream.chunks_exact(c).enumerate() {
                                            for kx in 0..k {
                                                let Some(ix) = g.input_of(ox, kx, g.pad_left, g.w) else { continue };
                                                multiply_add(
                                                    &mut sums[(ky * k + kx) * c..][..c],
                                                    &input[ix * c..][..c],
                                                    u,
                                                );
                                            }
                                        }
                                    }
                                }
                                sums
                            },
                        )
                    })
                    .collect();
                let mut tap_sums = vec![0f32; k * k * c];
                for block in &blocks {
                    for (total, v) in tap_sums.iter_mut().zip(block) {
                        *total += v;
                    }
                }
                // Back from k × k × C to PyTorch's C × 1 × k × k.
                let kk = k * k;
                let out = (0..c * kk).map(|i| tap_sums[(i % kk) * c + i / kk]).collect();
                Ok((CpuStorage::F32(out), Shape::from((c, 1, k, k))))
            }
        }
    }
}

/// Depthwise convolution of channels-last `x` (B × H × W × C) with `weight` in PyTorch's
/// layout (C × 1 × k × k), "same" padding.
pub fn depthwise_conv2d(x: &Tensor, weight: &Tensor, stride: usize) -> Result<Tensor> {
    let kernel = weight.dim(3)?;
    x.contiguous()?.apply_op2(&weight.contiguous()?, Depthwise { stride, kernel })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// The same convolution through candle's generic grouped path, channels first.
    fn reference(x: &Tensor, weight: &Tensor, stride: usize) -> Tensor {
        let x = x.permute((0, 3, 1, 2)).unwrap();
        let (_, c, h, w) = x.dims4().unwrap();
        let k = weight.dim(3).unwrap();
        let (top, bottom) = same_padding(h, k, stride);
        let (left, right) = same_padding(w, k, stride);
        let padded = x.pad_with_zeros(2, top, bottom).unwrap().pad_with_zeros(3, left, right).unwrap();
        padded.conv2d(weight, 0, stride, 1, c).unwrap().permute((0, 2, 3, 1)).unwrap()
    }

    #[test]
    fn gradients_match_the_grouped_convolution() {
        let dev = Device::Cpu;
        // Images wider than high (rows and columns kept apart), enough output rows for several
        // of the weight gradient's blocks, and images smaller than the kernel.
        for (k, s, size) in [(3, 1, 7), (5, 2, 9), (3, 2, 8), (5, 1, 19), (5, 1, 2), (5, 2, 3)] {
            let (h, w) = (size, size + 3);
            let x = candle_core::Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, h, w, 3), &dev).unwrap()).unwrap();
            let wt = candle_core::Var::from_tensor(&Tensor::randn(0f32, 1.0, (3, 1, k, k), &dev).unwrap()).unwrap();
            // A loss that weighs every output differently.
            let probe = Tensor::randn(0f32, 1.0, (2, h.div_ceil(s), w.div_ceil(s), 3), &dev).unwrap();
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
            let x = Tensor::randn(0f32, 1.0, (2, size, size + 1, 5), &dev).unwrap();
            let wt = Tensor::randn(0f32, 1.0, (5, 1, k, k), &dev).unwrap();
            let ours = depthwise_conv2d(&x, &wt, s).unwrap();
            let theirs = reference(&x, &wt, s);
            assert_eq!(ours.dims(), theirs.dims(), "k {k} s {s} size {size}");
            let diff = (ours - theirs).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(diff < 1e-4, "k {k} s {s} size {size}: {diff}");
        }
    }
}
