//! Diffusion Policy's `ConditionalUnet1D` (Chi et al. 2023) with its parameter names: residual
//! blocks of Conv1d → GroupNorm → Mish, FiLM-style additive conditioning on the diffusion-step
//! embedding and a global condition, two downsamplings and two upsamplings.

use candle_core::{D, Result, Tensor};
use candle_nn::{Init, Linear, Module, VarBuilder};

use crate::norm::{Activation, GroupNormAct, mish};

#[derive(Clone, Debug)]
pub struct UnetConfig {
    pub input_dim: usize,
    pub global_cond_dim: usize,
    pub step_embed_dim: usize,
    pub down_dims: Vec<usize>,
    pub kernel: usize,
    pub groups: usize,
}

impl Default for UnetConfig {
    /// NoMaD's: 2-d waypoint deltas conditioned on the 256-d vision encoding.
    fn default() -> Self {
        Self {
            input_dim: 2,
            global_cond_dim: 256,
            step_embed_dim: 256,
            down_dims: vec![64, 128, 256],
            kernel: 3,
            groups: 8,
        }
    }
}

/// A 1-D convolution with PyTorch's parameter names. candle 0.11's conv1d computes the weight's
/// gradient wrongly for batches of more than one sample (off by whole units against finite
/// differences, while its conv2d is right), so where gradients are wanted it runs as a conv2d
/// over a 1-pixel-high image, at stride 1 then subsampled (candle's conv2d backward gets the
/// input gradient's length wrong for strides above 1).
#[derive(Clone)]
struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    padding: usize,
    stride: usize,
}

impl Conv1d {
    /// Initialized as candle's `conv1d` (Kaiming-normal weights, uniform biases) or to `init`.
    fn new(
        inputs: usize,
        outputs: usize,
        kernel: usize,
        padding: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        Self::with_init(inputs, outputs, kernel, padding, stride, None, vb)
    }

    fn with_init(
        inputs: usize,
        outputs: usize,
        kernel: usize,
        padding: usize,
        stride: usize,
        init: Option<Init>,
        vb: VarBuilder,
    ) -> Result<Self> {
        let bound = 1.0 / ((inputs * kernel) as f64).sqrt();
        let (weight_init, bias_init) = match init {
            Some(init) => (init, init),
            None => (candle_nn::init::DEFAULT_KAIMING_NORMAL, Init::Uniform { lo: -bound, up: bound }),
        };
        Ok(Self {
            weight: vb.get_with_hints((outputs, inputs, kernel), "weight", weight_init)?,
            bias: vb.get_with_hints(outputs, "bias", bias_init)?,
            padding,
            stride,
        })
    }
}

impl Module for Conv1d {
    /// On B × C × T.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = if x.track_op() || self.weight.track_op() {
            let padded = x.pad_with_zeros(2, self.padding, self.padding)?.unsqueeze(2)?;
            let full = padded.conv2d(&self.weight.unsqueeze(2)?, 0, 1, 1, 1)?.squeeze(2)?;
            if self.stride == 1 {
                full
            } else {
                // Every stride-th output: pad to a multiple of the stride, fold, keep the first.
                let (b, c, t) = full.dims3()?;
                let kept = t.div_ceil(self.stride);
                let folded = full.pad_with_zeros(2, 0, kept * self.stride - t)?.reshape((b, c, kept, self.stride))?;
                folded.narrow(3, 0, 1)?.squeeze(3)?
            }
        } else {
            x.conv1d(&self.weight, self.padding, self.stride, 1, 1)?
        };
        y.broadcast_add(&self.bias.reshape((1, (), 1))?)
    }
}

/// Conv1d → GroupNorm → Mish (`block.0`, `block.1`).
struct ConvBlock {
    conv: Conv1d,
    norm: GroupNormAct,
}

impl ConvBlock {
    fn new(inputs: usize, outputs: usize, c: &UnetConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv: Conv1d::new(inputs, outputs, c.kernel, c.kernel / 2, 1, vb.pp("block.0"))?,
            norm: GroupNormAct::new(c.groups, outputs, 1e-5, Activation::Mish, vb.pp("block.1"))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward(&self.conv.forward(x)?)
    }
}

struct ResidualBlock {
    blocks: [ConvBlock; 2],
    cond: Linear,
    residual: Option<Conv1d>,
}

impl ResidualBlock {
    fn new(inputs: usize, outputs: usize, cond_dim: usize, c: &UnetConfig, vb: VarBuilder) -> Result<Self> {
        let residual =
            if inputs != outputs { Some(Conv1d::new(inputs, outputs, 1, 0, 1, vb.pp("residual_conv"))?) } else { None };
        Ok(Self {
            blocks: [
                ConvBlock::new(inputs, outputs, c, vb.pp("blocks.0"))?,
                ConvBlock::new(outputs, outputs, c, vb.pp("blocks.1"))?,
            ],
            cond: crate::init::linear(cond_dim, outputs, vb.pp("cond_encoder.1"))?,
            residual,
        })
    }

    /// `x`: B × C × T; `cond`: B × cond_dim.
    fn forward(&self, x: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let embed = self.cond.forward(&mish(cond)?)?.unsqueeze(D::Minus1)?;
        let h = self.blocks[1].forward(&self.blocks[0].forward(x)?.broadcast_add(&embed)?)?;
        match &self.residual {
            Some(conv) => h + conv.forward(x)?,
            None => h + x,
        }
    }
}

/// A 1 × 1 output convolution that a network trained from scratch starts at zero: its first
/// noise predictions are then the zero prediction (loss 1) instead of random ones (loss 2.2 at
/// our initialization), which cost the first few hundred steps of a short CPU run.
fn zero_conv1d(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Conv1d> {
    Conv1d::with_init(inputs, outputs, 1, 0, 1, Some(Init::Const(0.0)), vb)
}

/// Diffusion Policy's `Upsample1d`: a transposed convolution (kernel 4, stride 2, padding 1)
/// that doubles the horizon. candle's transposed convolution has no backward pass, so when
/// gradients are wanted it runs as what it equals: the input with a zero between samples,
/// padded by k − 1 − p, through an ordinary convolution with the kernel transposed and flipped.
struct Upsample {
    weight: Tensor,
    bias: Tensor,
}

const UPSAMPLE_KERNEL: usize = 4;

impl Upsample {
    fn new(channels: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(
            (channels, channels, UPSAMPLE_KERNEL),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_NORMAL,
        )?;
        Ok(Self { weight, bias: vb.get_with_hints(channels, "bias", candle_nn::Init::Const(0.0))? })
    }
}

impl Module for Upsample {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let bias = self.bias.reshape((1, (), 1))?;
        if !(x.track_op() || self.weight.track_op()) {
            // Padding 1, no output padding, stride 2, dilation 1, one group.
            return x.conv_transpose1d(&self.weight, 1, 0, 2, 1, 1)?.broadcast_add(&bias);
        }
        let (b, c, t) = x.dims3()?;
        let dilated = Tensor::stack(&[x, &x.zeros_like()?], 3)?.reshape((b, c, 2 * t))?.narrow(2, 0, 2 * t - 1)?;
        let padded = dilated.pad_with_zeros(2, UPSAMPLE_KERNEL - 2, UPSAMPLE_KERNEL - 2)?;
        let flip = Tensor::new(&[3u32, 2, 1, 0], x.device())?;
        let kernel = self.weight.transpose(0, 1)?.contiguous()?.index_select(&flip, 2)?;
        // As a conv2d: candle's conv1d gets the kernel's gradient wrong for batches (see Conv1d).
        padded.unsqueeze(2)?.conv2d(&kernel.unsqueeze(2)?, 0, 1, 1, 1)?.squeeze(2)?.broadcast_add(&bias)
    }
}

/// One resolution level: two residual blocks and an optional resampling convolution.
struct Level {
    first: ResidualBlock,
    second: ResidualBlock,
    resample: Option<Box<dyn Module + Send + Sync>>,
}

pub struct ConditionalUnet1d {
    step_embed_dim: usize,
    step_linear1: Linear,
    step_linear2: Linear,
    down: Vec<Level>,
    mid: [ResidualBlock; 2],
    up: Vec<Level>,
    final_block: ConvBlock,
    final_conv: Conv1d,
}

impl ConditionalUnet1d {
    pub fn new(c: &UnetConfig, vb: VarBuilder) -> Result<Self> {
        let dsed = c.step_embed_dim;
        let cond_dim = dsed + c.global_cond_dim;
        let mut dims = vec![c.input_dim];
        dims.extend(&c.down_dims);
        let pairs: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let mut down = Vec::new();
        for (i, &(inputs, outputs)) in pairs.iter().enumerate() {
            let vb = vb.pp(format!("down_modules.{i}"));
            let resample: Option<Box<dyn Module + Send + Sync>> = if i + 1 < pairs.len() {
                Some(Box::new(Conv1d::new(outputs, outputs, 3, 1, 2, vb.pp("2.conv"))?))
            } else {
                None
            };
            down.push(Level {
                first: ResidualBlock::new(inputs, outputs, cond_dim, c, vb.pp("0"))?,
                second: ResidualBlock::new(outputs, outputs, cond_dim, c, vb.pp("1"))?,
                resample,
            });
        }
        let deepest = *c.down_dims.last().expect("at least one level");
        let mid = [
            ResidualBlock::new(deepest, deepest, cond_dim, c, vb.pp("mid_modules.0"))?,
            ResidualBlock::new(deepest, deepest, cond_dim, c, vb.pp("mid_modules.1"))?,
        ];
        let mut up = Vec::new();
        for (i, &(inputs, outputs)) in pairs[1..].iter().rev().enumerate() {
            let vb = vb.pp(format!("up_modules.{i}"));
            let upsample = Upsample::new(inputs, vb.pp("2.conv"))?;
            up.push(Level {
                first: ResidualBlock::new(outputs * 2, inputs, cond_dim, c, vb.pp("0"))?,
                second: ResidualBlock::new(inputs, inputs, cond_dim, c, vb.pp("1"))?,
                resample: Some(Box::new(upsample)),
            });
        }
        let start = c.down_dims[0];
        Ok(Self {
            step_embed_dim: dsed,
            step_linear1: crate::init::linear(dsed, dsed * 4, vb.pp("diffusion_step_encoder.1"))?,
            step_linear2: crate::init::linear(dsed * 4, dsed, vb.pp("diffusion_step_encoder.3"))?,
            down,
            mid,
            up,
            final_block: ConvBlock::new(start, start, c, vb.pp("final_conv.0"))?,
            final_conv: zero_conv1d(start, c.input_dim, vb.pp("final_conv.1"))?,
        })
    }

    /// Sinusoidal embedding of the diffusion steps (B) as Diffusion Policy's `SinusoidalPosEmb`.
    fn step_embedding(&self, steps: &Tensor) -> Result<Tensor> {
        let half = self.step_embed_dim / 2;
        let scale = (10000f64).ln() / (half as f64 - 1.0);
        let freqs: Vec<f32> = (0..half).map(|i| (-(i as f64) * scale).exp() as f32).collect();
        let freqs = Tensor::from_vec(freqs, (1, half), steps.device())?;
        let angles = steps.to_dtype(candle_core::DType::F32)?.unsqueeze(1)?.broadcast_mul(&freqs)?;
        Tensor::cat(&[angles.sin()?, angles.cos()?], 1)
    }

    /// Predicted noise for `sample` (B × horizon × input_dim) at diffusion steps `steps` (B),
    /// conditioned on `global_cond` (B × global_cond_dim). `steps` and `global_cond` may also
    /// have one row for all samples (as in a plan), which computes the conditioning once.
    pub fn forward(&self, sample: &Tensor, steps: &Tensor, global_cond: &Tensor) -> Result<Tensor> {
        let embed = self.step_embedding(steps)?;
        let embed = self.step_linear2.forward(&mish(&self.step_linear1.forward(&embed)?)?)?;
        let cond = Tensor::cat(&[&embed, global_cond], 1)?;
        let mut x = sample.transpose(1, 2)?.contiguous()?;
        let mut skips = Vec::new();
        for level in &self.down {
            x = level.second.forward(&level.first.forward(&x, &cond)?, &cond)?;
            skips.push(x.clone());
            if let Some(resample) = &level.resample {
                x = resample.forward(&x)?;
            }
        }
        for block in &self.mid {
            x = block.forward(&x, &cond)?;
        }
        for level in &self.up {
            let skip = skips.pop().expect("one skip per level");
            x = Tensor::cat(&[&x, &skip], 1)?;
            x = level.second.forward(&level.first.forward(&x, &cond)?, &cond)?;
            if let Some(resample) = &level.resample {
                x = resample.forward(&x)?;
            }
        }
        let x = self.final_conv.forward(&self.final_block.forward(&x)?)?;
        x.transpose(1, 2)?.contiguous()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    /// The convolution's weight gradient over a batch of two against finite differences (what
    /// candle's own conv1d gets wrong).
    #[test]
    fn the_convolution_weight_gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let conv = Conv1d::new(3, 4, 3, 1, 2, VarBuilder::from_varmap(&varmap, DType::F32, &dev)).unwrap();
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 3, 8), &dev).unwrap()).unwrap();
        let upstream = Tensor::randn(0f32, 1.0, (2, 4, 4), &dev).unwrap();
        let loss = |conv: &Conv1d| conv.forward(x.as_tensor()).unwrap().mul(&upstream).unwrap().sum_all().unwrap();
        let grads = loss(&conv).backward().unwrap();
        let analytic = grads.get(&conv.weight).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let weights = conv.weight.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let at = |values: Vec<f32>| {
            let shifted = Conv1d { weight: Tensor::from_vec(values, (4, 3, 3), &dev).unwrap(), ..conv.clone() };
            loss(&shifted).to_scalar::<f32>().unwrap()
        };
        for i in 0..weights.len() {
            let (mut plus, mut minus) = (weights.clone(), weights.clone());
            plus[i] += 1e-2;
            minus[i] -= 1e-2;
            let numeric = (at(plus) - at(minus)) / 2e-2;
            assert!((numeric - analytic[i]).abs() < 1e-2, "weight {i}: {} vs {numeric}", analytic[i]);
        }
    }
}
