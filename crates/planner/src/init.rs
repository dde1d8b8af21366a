//! PyTorch's default initialization, for the layers a network trained from scratch starts
//! with (loaded weights replace it). candle's `linear` draws Kaiming-normal weights for ReLU,
//! √6 times PyTorch's uniform ±1/√fan-in: through NoMaD's un-normalized linear layers (the
//! compressions, the transformer's residual branches, the distance head) that grew the encoding
//! to a mean magnitude of 3.2 and killed every ReLU of the distance head within 100 steps.

use std::sync::Mutex;

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::init::NormalOrUniform;
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, Linear, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// `nn.Linear`'s initial values: weight and bias uniform in ±1/√inputs.
pub fn linear(inputs: usize, outputs: usize, vb: VarBuilder) -> Result<Linear> {
    let bound = 1.0 / (inputs as f64).sqrt();
    let uniform = Init::Uniform { lo: -bound, up: bound };
    Ok(Linear::new(
        vb.get_with_hints((outputs, inputs), "weight", uniform)?,
        Some(vb.get_with_hints(outputs, "bias", uniform)?),
    ))
}

/// A `VarMap` whose new variables draw their initial values from a seeded generator, in the
/// order the model asks for them: candle's CPU initializers use an unseeded thread generator,
/// so without this two trainings with one seed start from different weights.
pub struct SeededVarMap {
    vars: VarMap,
    rng: Mutex<ChaCha8Rng>,
}

impl SeededVarMap {
    pub fn new(vars: &VarMap, seed: u64) -> Self {
        Self { vars: vars.clone(), rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)) }
    }

    /// `init`'s distribution for `shape`, drawn from our generator.
    fn draw(&self, init: Init, shape: &Shape) -> Vec<f32> {
        let n = shape.elem_count();
        let mut rng = self.rng.lock().expect("the generator is not poisoned");
        let uniform = |rng: &mut ChaCha8Rng, lo: f64, up: f64| -> Vec<f32> {
            (0..n).map(|_| if up > lo { rng.random_range(lo..up) as f32 } else { lo as f32 }).collect()
        };
        let normal = |rng: &mut ChaCha8Rng, mean: f64, std: f64| -> Vec<f32> {
            (0..n).map(|_| (mean + std * rng.sample::<f64, _>(StandardNormal)) as f32).collect()
        };
        match init {
            Init::Const(value) => vec![value as f32; n],
            Init::Uniform { lo, up } => uniform(&mut rng, lo, up),
            Init::Randn { mean, stdev } => normal(&mut rng, mean, stdev),
            Init::Kaiming { dist, fan, non_linearity } => {
                let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
                match dist {
                    NormalOrUniform::Uniform => uniform(&mut rng, -(3f64.sqrt() * std), 3f64.sqrt() * std),
                    NormalOrUniform::Normal => normal(&mut rng, 0.0, std),
                }
            }
        }
    }
}

impl SimpleBackend for SeededVarMap {
    fn get(&self, shape: Shape, name: &str, init: Init, dtype: DType, device: &Device) -> Result<Tensor> {
        let mut vars = self.vars.data().lock().expect("the var map is not poisoned");
        if let Some(var) = vars.get(name) {
            if var.shape() != &shape {
                candle_core::bail!("shape mismatch on {name}: {shape:?} <> {:?}", var.shape())
            }
            return Ok(var.as_tensor().clone());
        }
        let values = Tensor::from_vec(self.draw(init, &shape), shape, device)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&values)?;
        let tensor = var.as_tensor().clone();
        vars.insert(name.to_string(), var);
        Ok(tensor)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _device: &Device) -> Result<Tensor> {
        candle_core::bail!("{name}: a seeded var map creates variables, it has none to look up unchecked")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.vars.data().lock().expect("the var map is not poisoned").contains_key(name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(seed: u64) -> Vec<f32> {
        let vars = VarMap::new();
        let vb = VarBuilder::from_backend(Box::new(SeededVarMap::new(&vars, seed)), DType::F32, Device::Cpu);
        let layer = linear(16, 4, vb.pp("layer")).unwrap();
        assert_eq!(vars.all_vars().len(), 2, "the weight and bias are registered in the var map");
        layer.weight().flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn one_seed_gives_one_initialization() {
        let (a, b, other) = (layer(7), layer(7), layer(8));
        assert_eq!(a, b);
        assert_ne!(a, other);
        // PyTorch's bound ±1/√16, and spread over it rather than stuck at one value.
        assert!(a.iter().all(|w| w.abs() <= 0.25));
        assert!(a.iter().cloned().fold(f32::MIN, f32::max) - a.iter().cloned().fold(f32::MAX, f32::min) > 0.25);
    }
}
