//! DDPM (Ho et al. 2020) as diffusers' `DDPMScheduler` runs it for NoMaD: the squared-cosine
//! schedule capped at 0.999 (`squaredcos_cap_v2`), epsilon prediction, the predicted clean sample
//! clipped to [−1, 1], and the "fixed small" posterior variance.

use candle_core::{Result, Tensor};

#[derive(Clone, Debug)]
pub struct Ddpm {
    pub betas: Vec<f32>,
    pub alphas_cumprod: Vec<f32>,
}

impl Ddpm {
    /// `steps` training (and inference) steps.
    pub fn squared_cosine(steps: usize) -> Self {
        let alpha_bar = |t: f64| ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2).cos().powi(2);
        let betas: Vec<f32> = (0..steps)
            .map(|i| {
                let (t1, t2) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999) as f32
            })
            .collect();
        // In float32 as diffusers' cumulative product, so the coefficients match its own.
        let mut product = 1f32;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                product *= 1.0 - b;
                product
            })
            .collect();
        Self { betas, alphas_cumprod }
    }

    pub fn steps(&self) -> usize {
        self.betas.len()
    }

    /// The inference timesteps, last first.
    pub fn timesteps(&self) -> impl Iterator<Item = usize> {
        (0..self.steps()).rev()
    }

    /// One reverse step from `sample` at timestep `t` given the predicted noise; `noise` (same
    /// shape) is the Gaussian draw added when t > 0.
    pub fn step(&self, predicted_noise: &Tensor, t: usize, sample: &Tensor, noise: Option<&Tensor>) -> Result<Tensor> {
        let alpha_prod = f64::from(self.alphas_cumprod[t]);
        let alpha_prod_prev = if t > 0 { f64::from(self.alphas_cumprod[t - 1]) } else { 1.0 };
        let (beta_prod, beta_prod_prev) = (1.0 - alpha_prod, 1.0 - alpha_prod_prev);
        let current_alpha = alpha_prod / alpha_prod_prev;
        let current_beta = 1.0 - current_alpha;
        let original = ((sample - (predicted_noise * beta_prod.sqrt())?)? / alpha_prod.sqrt())?.clamp(-1f32, 1f32)?;
        let original_coeff = alpha_prod_prev.sqrt() * current_beta / beta_prod;
        let sample_coeff = current_alpha.sqrt() * beta_prod_prev / beta_prod;
        let previous = ((original * original_coeff)? + (sample * sample_coeff)?)?;
        match noise {
            Some(noise) if t > 0 => {
                let variance = (beta_prod_prev / beta_prod * current_beta).max(1e-20);
                previous + (noise * variance.sqrt())?
            }
            _ => Ok(previous),
        }
    }
}
