//! EfficientNet-B0 (Tan & Le 2019) as NoMaD builds it: the `efficientnet_pytorch` layout and
//! parameter names, every BatchNorm replaced by a GroupNorm of 16 channels per group, TensorFlow
//! "same" padding, swish, squeeze-and-excitation. The classifier (`_fc`) is never run: the
//! encoder is the average-pooled 1280-d output of the head convolution.

use candle_core::{D, Result, Tensor};
use candle_nn::{Module, VarBuilder};

use crate::depthwise::{depthwise_conv2d, same_padding};
use crate::norm::{Activation, GroupNormAct};

/// One stage of B0: (repeats, kernel, stride, expansion, input channels, output channels).
const STAGES: [(usize, usize, usize, usize, usize, usize); 7] = [
    (1, 3, 1, 1, 32, 16),
    (2, 3, 2, 6, 16, 24),
    (2, 5, 2, 6, 24, 40),
    (3, 3, 2, 6, 40, 80),
    (3, 5, 1, 6, 80, 112),
    (4, 5, 2, 6, 112, 192),
    (1, 3, 1, 6, 192, 320),
];
const STEM: usize = 32;
const HEAD: usize = 1280;
/// NoMaD's `replace_bn_with_gn(features_per_group=16)`, with GroupNorm's default epsilon.
const CHANNELS_PER_GROUP: usize = 16;
const NORM_EPS: f64 = 1e-5;
const SE_RATIO: f64 = 0.25;

/// The output feature size.
pub const FEATURES: usize = HEAD;

fn norm(channels: usize, activation: Activation, vb: VarBuilder) -> Result<GroupNormAct> {
    GroupNormAct::new(channels / CHANNELS_PER_GROUP, channels, NORM_EPS, activation, vb)
}

/// A 1 × 1 convolution as a matrix product over pixels (no im2col copy).
struct Pointwise {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Pointwise {
    fn new(inputs: usize, outputs: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get((outputs, inputs, 1, 1), "weight")?.reshape((outputs, inputs))?;
        let bias = if bias { Some(vb.get(outputs, "bias")?) } else { None };
        Ok(Self { weight, bias })
    }

    /// On B × C × H × W.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let y = self.weight.broadcast_matmul(&x.reshape((b, c, h * w))?)?;
        let y = match &self.bias {
            Some(bias) => y.broadcast_add(&bias.reshape((1, (), 1))?)?,
            None => y,
        };
        y.reshape((b, (), h, w))
    }

    /// On B × C (a pooled feature).
    fn forward_vector(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.weight.t()?)?;
        match &self.bias {
            Some(bias) => y.broadcast_add(bias),
            None => Ok(y),
        }
    }
}

/// Mobile inverted bottleneck block with squeeze-and-excitation.
struct MbConv {
    expand: Option<(Pointwise, GroupNormAct)>,
    depthwise: Tensor,
    stride: usize,
    norm1: GroupNormAct,
    se_reduce: Pointwise,
    se_expand: Pointwise,
    project: Pointwise,
    norm2: GroupNormAct,
    residual: bool,
}

impl MbConv {
    fn new(
        kernel: usize,
        stride: usize,
        expansion: usize,
        inputs: usize,
        outputs: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let hidden = inputs * expansion;
        let expand = if expansion != 1 {
            Some((
                Pointwise::new(inputs, hidden, false, vb.pp("_expand_conv"))?,
                norm(hidden, Activation::Silu, vb.pp("_bn0"))?,
            ))
        } else {
            None
        };
        let squeezed = ((inputs as f64 * SE_RATIO) as usize).max(1);
        Ok(Self {
            expand,
            depthwise: vb.get((hidden, 1, kernel, kernel), "_depthwise_conv.weight")?,
            stride,
            norm1: norm(hidden, Activation::Silu, vb.pp("_bn1"))?,
            se_reduce: Pointwise::new(hidden, squeezed, true, vb.pp("_se_reduce"))?,
            se_expand: Pointwise::new(squeezed, hidden, true, vb.pp("_se_expand"))?,
            project: Pointwise::new(hidden, outputs, false, vb.pp("_project_conv"))?,
            norm2: norm(outputs, Activation::Identity, vb.pp("_bn2"))?,
            residual: stride == 1 && inputs == outputs,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        if let Some((conv, norm)) = &self.expand {
            h = norm.forward(&conv.forward(&h)?)?;
        }
        h = self.norm1.forward(&depthwise_conv2d(&h, &self.depthwise, self.stride)?)?;
        let squeezed = h.mean((2, 3))?;
        let gate = candle_nn::ops::sigmoid(
            &self.se_expand.forward_vector(&self.se_reduce.forward_vector(&squeezed)?.silu()?)?,
        )?;
        h = h.broadcast_mul(&gate.unsqueeze(D::Minus1)?.unsqueeze(D::Minus1)?)?;
        h = self.norm2.forward(&self.project.forward(&h)?)?;
        if self.residual { h + x } else { Ok(h) }
    }
}

pub struct EfficientNet {
    stem: Tensor,
    stem_norm: GroupNormAct,
    blocks: Vec<MbConv>,
    head: Pointwise,
    head_norm: GroupNormAct,
}

impl EfficientNet {
    /// B0 on images with `in_channels` channels, from `vb` (e.g. `vision_encoder.obs_encoder`).
    pub fn b0(in_channels: usize, vb: VarBuilder) -> Result<Self> {
        let mut blocks = Vec::new();
        for (repeats, kernel, stride, expansion, inputs, outputs) in STAGES {
            for r in 0..repeats {
                let (stride, inputs) = if r == 0 { (stride, inputs) } else { (1, outputs) };
                let block = MbConv::new(
                    kernel,
                    stride,
                    expansion,
                    inputs,
                    outputs,
                    vb.pp(format!("_blocks.{}", blocks.len())),
                )?;
                blocks.push(block);
            }
        }
        Ok(Self {
            stem: vb.get((STEM, in_channels, 3, 3), "_conv_stem.weight")?,
            stem_norm: norm(STEM, Activation::Silu, vb.pp("_bn0"))?,
            blocks,
            head: Pointwise::new(STAGES[6].5, HEAD, false, vb.pp("_conv_head"))?,
            head_norm: norm(HEAD, Activation::Silu, vb.pp("_bn1"))?,
        })
    }

    /// B × C × H × W images to B × 1280 features.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (_, _, h, w) = x.dims4()?;
        let (top, bottom) = same_padding(h, 3, 2);
        let (left, right) = same_padding(w, 3, 2);
        let padded = x.pad_with_zeros(2, top, bottom)?.pad_with_zeros(3, left, right)?;
        let mut x = self.stem_norm.forward(&padded.conv2d(&self.stem, 0, 2, 1, 1)?)?;
        for block in &self.blocks {
            x = block.forward(&x)?;
        }
        self.head_norm.forward(&self.head.forward(&x)?)?.mean((2, 3))
    }
}
