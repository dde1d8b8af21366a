//! EfficientNet-B0 (Tan & Le 2019) as NoMaD builds it: the `efficientnet_pytorch` layout and
//! parameter names, every BatchNorm replaced by a GroupNorm of 16 channels per group, TensorFlow
//! "same" padding, swish, squeeze-and-excitation. The classifier (`_fc`) is never run: the
//! encoder is the average-pooled 1280-d output of the head convolution. EfficientNet's own
//! width and depth multipliers give the narrower networks we train on a CPU.

use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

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
/// Convolution weights of a network trained from scratch (PyTorch's Kaiming-normal, fan in).
const CONV_INIT: Init = candle_nn::init::DEFAULT_KAIMING_NORMAL;

/// Width and depth multipliers (B0: 1 and 1) and the training-only stochastic depth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EfficientNetConfig {
    pub width: f64,
    pub depth: f64,
    /// efficientnet_pytorch's `drop_connect_rate`: the last block's probability of skipping
    /// its residual branch in training, scaled linearly from 0 at the first block.
    pub drop_connect: f64,
}

impl EfficientNetConfig {
    pub fn b0() -> Self {
        Self { width: 1.0, depth: 1.0, drop_connect: 0.2 }
    }

    /// efficientnet_pytorch's `round_filters`: the scaled channel count to a multiple of 8,
    /// never more than 10 % below the scaled value.
    fn channels(&self, base: usize) -> usize {
        let scaled = base as f64 * self.width;
        let mut rounded = (((scaled + 4.0) as usize) / 8 * 8).max(8);
        if (rounded as f64) < 0.9 * scaled {
            rounded += 8;
        }
        rounded
    }

    /// `round_repeats`.
    fn repeats(&self, base: usize) -> usize {
        (base as f64 * self.depth).ceil() as usize
    }

    /// The output feature size.
    pub fn features(&self) -> usize {
        self.channels(HEAD)
    }
}

/// 16 channels per group as NoMaD's; narrower networks take the largest group count that
/// divides the channels (B0's channels all divide by their count).
fn norm(channels: usize, activation: Activation, vb: VarBuilder) -> Result<GroupNormAct> {
    let groups = (1..=(channels / CHANNELS_PER_GROUP).max(1)).rev().find(|&g| channels.is_multiple_of(g)).unwrap_or(1);
    GroupNormAct::new(groups, channels, NORM_EPS, activation, vb)
}

/// A 1 × 1 convolution as a matrix product over pixels (no im2col copy).
struct Pointwise {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Pointwise {
    fn new(inputs: usize, outputs: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints((outputs, inputs, 1, 1), "weight", CONV_INIT)?.reshape((outputs, inputs))?;
        let bias = if bias { Some(vb.get_with_hints(outputs, "bias", Init::Const(0.0))?) } else { None };
        Ok(Self { weight, bias })
    }

    /// On channels-last B × H × W × C: one matrix product over every pixel of the batch.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        self.forward_vector(&x.reshape((b * h * w, c))?)?.reshape((b, h, w, ()))
    }

    /// On rows of C values (pixels, or pooled features).
    fn forward_vector(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&self.weight.t()?)?;
        match &self.bias {
            Some(bias) => y.broadcast_add(bias),
            None => Ok(y),
        }
    }
}

/// The mean over the pixels of channels-last B × H × W × C, to B × C, as a matrix product with
/// a row of 1 / (H W): candle's reduction over the middle dimensions walks them with strides, a
/// sixth of an encoder's time.
fn pixel_mean(x: &Tensor) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    let weights = Tensor::full(1.0 / (h * w) as f32, (b, 1, h * w), x.device())?;
    weights.matmul(&x.reshape((b, h * w, c))?)?.reshape((b, c))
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
    /// The probability of skipping the residual branch in training (stochastic depth).
    drop_connect: f64,
}

/// One block's shape: kernel, stride, expansion, input and output channels.
struct BlockShape {
    kernel: usize,
    stride: usize,
    expansion: usize,
    inputs: usize,
    outputs: usize,
}

impl MbConv {
    fn new(shape: BlockShape, drop_connect: f64, vb: VarBuilder) -> Result<Self> {
        let BlockShape { kernel, stride, expansion, inputs, outputs } = shape;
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
            depthwise: vb.get_with_hints((hidden, 1, kernel, kernel), "_depthwise_conv.weight", CONV_INIT)?,
            stride,
            norm1: norm(hidden, Activation::Silu, vb.pp("_bn1"))?,
            se_reduce: Pointwise::new(hidden, squeezed, true, vb.pp("_se_reduce"))?,
            se_expand: Pointwise::new(squeezed, hidden, true, vb.pp("_se_expand"))?,
            project: Pointwise::new(hidden, outputs, false, vb.pp("_project_conv"))?,
            norm2: norm(outputs, Activation::Identity, vb.pp("_bn2"))?,
            residual: stride == 1 && inputs == outputs,
            drop_connect,
        })
    }

    /// On channels-last B × H × W × C.
    fn forward(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut h = x.clone();
        if let Some((conv, norm)) = &self.expand {
            h = norm.forward_channels_last(&conv.forward(&h)?)?;
        }
        h = self.norm1.forward_channels_last(&depthwise_conv2d(&h, &self.depthwise, self.stride)?)?;
        let squeezed = pixel_mean(&h)?;
        let gate = candle_nn::ops::sigmoid(
            &self.se_expand.forward_vector(&self.se_reduce.forward_vector(&squeezed)?.silu()?)?,
        )?;
        h = h.broadcast_mul(&gate.unsqueeze(1)?.unsqueeze(1)?)?;
        h = self.norm2.forward_channels_last(&self.project.forward(&h)?)?;
        if !self.residual {
            return Ok(h);
        }
        if train && self.drop_connect > 0.0 {
            // Each sample keeps its branch with probability 1 − p, scaled by 1 / (1 − p).
            let keep = 1.0 - self.drop_connect;
            let draw = Tensor::rand(0f32, 1f32, (h.dim(0)?, 1, 1, 1), h.device())?;
            let mask = (draw.lt(keep as f32)?.to_dtype(h.dtype())? / keep)?;
            h = h.broadcast_mul(&mask)?;
        }
        h + x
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
        Self::new(in_channels, &EfficientNetConfig::b0(), vb)
    }

    pub fn new(in_channels: usize, config: &EfficientNetConfig, vb: VarBuilder) -> Result<Self> {
        let total: usize = STAGES.iter().map(|s| config.repeats(s.0)).sum();
        let mut blocks = Vec::new();
        for (repeats, kernel, stride, expansion, inputs, outputs) in STAGES {
            let (inputs, outputs) = (config.channels(inputs), config.channels(outputs));
            for r in 0..config.repeats(repeats) {
                let (stride, inputs) = if r == 0 { (stride, inputs) } else { (1, outputs) };
                let shape = BlockShape { kernel, stride, expansion, inputs, outputs };
                let drop_connect = config.drop_connect * blocks.len() as f64 / total as f64;
                blocks.push(MbConv::new(shape, drop_connect, vb.pp(format!("_blocks.{}", blocks.len())))?);
            }
        }
        let stem = config.channels(STEM);
        Ok(Self {
            stem: vb.get_with_hints((stem, in_channels, 3, 3), "_conv_stem.weight", CONV_INIT)?,
            stem_norm: norm(stem, Activation::Silu, vb.pp("_bn0"))?,
            blocks,
            head: Pointwise::new(config.channels(STAGES[6].5), config.features(), false, vb.pp("_conv_head"))?,
            head_norm: norm(config.features(), Activation::Silu, vb.pp("_bn1"))?,
        })
    }

    /// B × C × H × W images to B × features (inference).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_t(x, false)
    }

    /// The head convolution's output, channels last (B × h × w × features), with stochastic
    /// depth where `train`. The blocks run channels last, where their depthwise convolutions
    /// and norms vectorize along the channels and each 1 × 1 convolution is one matrix product
    /// for the whole batch; the stem runs on candle's convolution, channels first.
    fn trunk(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (_, _, h, w) = x.dims4()?;
        let (top, bottom) = same_padding(h, 3, 2);
        let (left, right) = same_padding(w, 3, 2);
        let padded = x.pad_with_zeros(2, top, bottom)?.pad_with_zeros(3, left, right)?;
        let stem = padded.conv2d(&self.stem, 0, 2, 1, 1)?.permute((0, 2, 3, 1))?;
        let mut x = self.stem_norm.forward_channels_last(&stem)?;
        for block in &self.blocks {
            x = block.forward(&x, train)?;
        }
        self.head.forward(&x)
    }

    /// Floating-point operations of one forward pass of an `h` × `w` image: 2 per multiply-add
    /// of the convolutions and products (what benchmarks divide by their time; norms,
    /// activations and pooling left out).
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let product = |outputs: usize, inputs: usize, pixels: usize| 2.0 * (outputs * inputs * pixels) as f64;
        let dims = |t: &Tensor| t.dims().to_vec();
        let (mut h, mut w) = (h.div_ceil(2), w.div_ceil(2));
        let stem = dims(&self.stem);
        let mut total = product(stem[0], stem[1] * stem[2] * stem[3], h * w);
        for block in &self.blocks {
            if let Some((expand, _)) = &block.expand {
                let e = dims(&expand.weight);
                total += product(e[0], e[1], h * w);
            }
            (h, w) = (h.div_ceil(block.stride), w.div_ceil(block.stride));
            let d = dims(&block.depthwise);
            total += product(d[0], d[2] * d[3], h * w);
            let (r, x, p) = (dims(&block.se_reduce.weight), dims(&block.se_expand.weight), dims(&block.project.weight));
            total += product(r[0], r[1], 1) + product(x[0], x[1], 1) + product(p[0], p[1], h * w);
        }
        let head = dims(&self.head.weight);
        total + product(head[0], head[1], h * w)
    }

    /// `forward`, with stochastic depth where `train`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        pixel_mean(&self.head_norm.forward_channels_last(&self.trunk(x, train)?)?)
    }

    /// The head convolution's output pooled before its GroupNorm. From scratch, GroupNorm right
    /// before the global average pool leaves features that barely differ between samples: on
    /// our distance task a plain 4-layer CNN learned with GroupNorm or with pooling, but with
    /// both stayed at the labels' variance (docs/planner.md), so the goal-distance
    /// pretraining reads the features here.
    pub fn forward_before_head_norm(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        pixel_mean(&self.trunk(x, train)?)
    }
}
