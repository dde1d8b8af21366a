//! PyTorch's `nn.TransformerEncoderLayer` with `norm_first=True`, `batch_first=True` and GELU, with
//! its parameter names (`self_attn.in_proj_weight`, `linear1`, `norm1`, …).

use candle_core::{D, Result, Tensor};
use candle_nn::{Init, Linear, Module, VarBuilder};

/// LayerNorm (ε 1e-5). candle's fused kernels for layer norm and softmax have no backward pass,
/// so where gradients are wanted (the input or the parameters are tracked) the composed,
/// differentiable forms run instead.
struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
}

impl LayerNorm {
    fn new(width: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(width, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(width, "bias", Init::Const(0.0))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.track_op() || self.weight.track_op() {
            candle_nn::ops::layer_norm_slow(x, &self.weight, &self.bias, 1e-5)
        } else {
            candle_nn::ops::layer_norm(&x.contiguous()?, &self.weight, &self.bias, 1e-5)
        }
    }
}

fn softmax(logits: &Tensor) -> Result<Tensor> {
    if logits.track_op() {
        candle_nn::ops::softmax(logits, D::Minus1)
    } else {
        candle_nn::ops::softmax_last_dim(logits)
    }
}

pub struct EncoderLayer {
    in_proj: Linear,
    out_proj: Linear,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    heads: usize,
}

impl EncoderLayer {
    pub fn new(width: usize, heads: usize, feedforward: usize, vb: VarBuilder) -> Result<Self> {
        let attn = vb.pp("self_attn");
        // PyTorch's Xavier-uniform for the packed projection, zero biases.
        let bound = (6.0 / (4 * width) as f64).sqrt();
        let in_proj = Linear::new(
            attn.get_with_hints((3 * width, width), "in_proj_weight", Init::Uniform { lo: -bound, up: bound })?,
            Some(attn.get_with_hints(3 * width, "in_proj_bias", Init::Const(0.0))?),
        );
        Ok(Self {
            in_proj,
            out_proj: crate::init::linear(width, width, attn.pp("out_proj"))?,
            linear1: crate::init::linear(width, feedforward, vb.pp("linear1"))?,
            linear2: crate::init::linear(feedforward, width, vb.pp("linear2"))?,
            norm1: LayerNorm::new(width, vb.pp("norm1"))?,
            norm2: LayerNorm::new(width, vb.pp("norm2"))?,
            heads,
        })
    }

    /// `x`: B × T × width. `key_bias`: B × T, added to the attention logits of each key (0 to
    /// attend, −∞ to ignore: PyTorch's `src_key_padding_mask`). `dropout` is the training-only
    /// dropout probability (0 at inference), in PyTorch's four places.
    pub fn forward(&self, x: &Tensor, key_bias: Option<&Tensor>, dropout: f64) -> Result<Tensor> {
        let drop = |t: Tensor| if dropout > 0.0 { candle_nn::ops::dropout(&t, dropout as f32) } else { Ok(t) };
        let (b, t, width) = x.dims3()?;
        let head = width / self.heads;
        let qkv = self.in_proj.forward(&self.norm1.forward(x)?)?;
        let split = |i: usize| -> Result<Tensor> {
            qkv.narrow(D::Minus1, i * width, width)?.reshape((b, t, self.heads, head))?.transpose(1, 2)?.contiguous()
        };
        let (q, k, v) = (split(0)?, split(1)?, split(2)?);
        let mut logits = (q.matmul(&k.t()?)? / (head as f64).sqrt())?;
        if let Some(bias) = key_bias {
            logits = logits.broadcast_add(&bias.reshape((b, 1, 1, t))?)?;
        }
        let attention = drop(softmax(&logits)?)?.matmul(&v)?;
        let attention = attention.transpose(1, 2)?.reshape((b, t, width))?;
        let x = (x + drop(self.out_proj.forward(&attention)?)?)?;
        let hidden = drop(self.linear1.forward(&self.norm2.forward(&x)?)?.gelu_erf()?)?;
        x + drop(self.linear2.forward(&hidden)?)?
    }
}
