//! PyTorch's default initialization, for the layers a network trained from scratch starts
//! with (loaded weights replace it). candle's `linear` draws Kaiming-normal weights for ReLU,
//! √6 times PyTorch's uniform ±1/√fan-in: through NoMaD's un-normalized linear layers (the
//! compressions, the transformer's residual branches, the distance head) that grew the encoding
//! to a mean magnitude of 3.2 and killed every ReLU of the distance head within 100 steps.

use candle_core::Result;
use candle_nn::{Init, Linear, VarBuilder};

/// `nn.Linear`'s initial values: weight and bias uniform in ±1/√inputs.
pub fn linear(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Linear> {
    let bound = 1.0 / (inputs as f64).sqrt();
    let uniform = Init::Uniform { lo: -bound, up: bound };
    Ok(Linear::new(
        vb.get_with_hints((outputs, inputs), "weight", uniform)?,
        Some(vb.get_with_hints(outputs, "bias", uniform)?),
    ))
}
