//! The morphology parameters of paper Table 1a, their ranges, a seeded sampler and validation.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One quadruped body as the paper parameterizes it. All four legs are equal.
///
/// How the numbers map onto a body (see [`crate::builder`]):
/// - `base_length`: distance between the front and rear hip (abduction) axes, also the trunk
///   box's length;
/// - `base_width`: distance between the left and right leg planes (where thighs and calves
///   swing), so it includes the hip offset the way a robot's published width does;
/// - `base_height`: the trunk box's height;
/// - thigh and calf lengths are joint-to-joint and knee-to-foot-centre distances; the calf
///   radius is also the foot sphere's radius;
/// - `motor_p_gain` and `motor_d_gain` are factors on the nominal PD gains.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Morphology {
    pub base_length: f64,
    pub base_width: f64,
    pub base_height: f64,
    pub base_mass: f64,
    pub thigh_radius: f64,
    pub thigh_length: f64,
    pub thigh_mass: f64,
    pub calf_radius: f64,
    pub calf_length: f64,
    pub calf_mass: f64,
    pub motor_p_gain: f64,
    pub motor_d_gain: f64,
}

/// Mass of each hip link (the abduction motor housing) as a fraction of the thigh mass: the
/// paper gives no hip mass, and a massless link between two hinges is badly conditioned. Part
/// of how the numbers map onto a body, so it lives with them; the builder places the mass.
pub const HIP_MASS_FRACTION: f64 = 0.5;

/// A parameter's name, unit and the paper's sampling range.
#[derive(Clone, Copy, Debug)]
pub struct Range {
    pub name: &'static str,
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
}

/// Paper Table 1a, in the field order of [`Morphology`].
pub const RANGES: [Range; 12] = [
    Range { name: "base_length", unit: "m", min: 0.24, max: 0.91 },
    Range { name: "base_width", unit: "m", min: 0.16, max: 0.39 },
    Range { name: "base_height", unit: "m", min: 0.06, max: 0.21 },
    Range { name: "base_mass", unit: "kg", min: 4.8, max: 19.5 },
    Range { name: "thigh_radius", unit: "m", min: 0.02, max: 0.05 },
    Range { name: "thigh_length", unit: "m", min: 0.16, max: 0.46 },
    Range { name: "thigh_mass", unit: "kg", min: 0.56, max: 1.69 },
    Range { name: "calf_radius", unit: "m", min: 0.02, max: 0.05 },
    Range { name: "calf_length", unit: "m", min: 0.12, max: 0.39 },
    Range { name: "calf_mass", unit: "kg", min: 0.12, max: 0.39 },
    Range { name: "motor_p_gain", unit: "", min: 0.7, max: 1.3 },
    Range { name: "motor_d_gain", unit: "", min: 0.7, max: 1.3 },
];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MorphologyError {
    #[error("{name} = {value} is not a finite positive number")]
    NotPhysical { name: &'static str, value: f64 },
    #[error("{name} = {value} {unit} is outside the training range [{min}, {max}] {unit}")]
    OutOfRange { name: &'static str, value: f64, unit: &'static str, min: f64, max: f64 },
    #[error("unknown morphology parameter '{0}'")]
    UnknownParameter(String),
}

impl Morphology {
    /// The parameters in the order of [`RANGES`]; also the morphology part of the privileged
    /// critic observation.
    pub fn to_array(&self) -> [f64; 12] {
        [
            self.base_length,
            self.base_width,
            self.base_height,
            self.base_mass,
            self.thigh_radius,
            self.thigh_length,
            self.thigh_mass,
            self.calf_radius,
            self.calf_length,
            self.calf_mass,
            self.motor_p_gain,
            self.motor_d_gain,
        ]
    }

    pub fn from_array(v: [f64; 12]) -> Self {
        Self {
            base_length: v[0],
            base_width: v[1],
            base_height: v[2],
            base_mass: v[3],
            thigh_radius: v[4],
            thigh_length: v[5],
            thigh_mass: v[6],
            calf_radius: v[7],
            calf_length: v[8],
            calf_mass: v[9],
            motor_p_gain: v[10],
            motor_d_gain: v[11],
        }
    }

    /// Draws every parameter uniformly within its range. The same seed always gives the same
    /// robot (ChaCha8 is portable and independent of the platform).
    pub fn sample(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Self::sample_with(&mut rng)
    }

    pub fn sample_with(rng: &mut impl Rng) -> Self {
        Self::from_array(RANGES.map(|r| rng.random_range(r.min..=r.max)))
    }

    /// Rejects values that describe no physical body (zero, negative, NaN or infinite).
    pub fn validate_physical(&self) -> Result<(), MorphologyError> {
        for (range, value) in RANGES.iter().zip(self.to_array()) {
            if !(value.is_finite() && value > 0.0) {
                return Err(MorphologyError::NotPhysical { name: range.name, value });
            }
        }
        Ok(())
    }

    /// Rejects non-physical values and values outside the paper's ranges, naming the parameter.
    pub fn validate(&self) -> Result<(), MorphologyError> {
        self.validate_physical()?;
        for (r, value) in RANGES.iter().zip(self.to_array()) {
            // A tolerance of a few ULPs so that values printed and parsed back still validate.
            let tol = 1e-9 * r.max;
            if value < r.min - tol || value > r.max + tol {
                return Err(MorphologyError::OutOfRange { name: r.name, value, unit: r.unit, min: r.min, max: r.max });
            }
        }
        Ok(())
    }

    /// Sets one parameter by its name in [`RANGES`].
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), MorphologyError> {
        let index = RANGES
            .iter()
            .position(|r| r.name == name)
            .ok_or_else(|| MorphologyError::UnknownParameter(name.to_string()))?;
        let mut values = self.to_array();
        values[index] = value;
        *self = Self::from_array(values);
        Ok(())
    }

    /// Mass of the trunk, the four hip links, thighs and calves (hip link mass per
    /// [`HIP_MASS_FRACTION`]).
    pub fn total_mass(&self) -> f64 {
        self.base_mass + 4.0 * ((1.0 + HIP_MASS_FRACTION) * self.thigh_mass + self.calf_mass)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_reproducible_and_within_range() {
        assert_eq!(Morphology::sample(7), Morphology::sample(7));
        assert_ne!(Morphology::sample(7), Morphology::sample(8));
        for seed in 0..200 {
            Morphology::sample(seed).validate().unwrap();
        }
    }

    #[test]
    fn samples_cover_the_ranges() {
        let samples: Vec<_> = (0..500).map(|s| Morphology::sample(s).to_array()).collect();
        for (i, r) in RANGES.iter().enumerate() {
            let lo = samples.iter().map(|s| s[i]).fold(f64::INFINITY, f64::min);
            let hi = samples.iter().map(|s| s[i]).fold(f64::NEG_INFINITY, f64::max);
            let span = r.max - r.min;
            assert!(lo < r.min + 0.05 * span && hi > r.max - 0.05 * span, "{}: [{lo}, {hi}]", r.name);
        }
    }

    #[test]
    fn errors_name_the_parameter_its_value_and_its_range() {
        let mut m = Morphology::sample(1);
        m.base_mass = 30.0;
        assert_eq!(
            m.validate().unwrap_err().to_string(),
            "base_mass = 30 kg is outside the training range [4.8, 19.5] kg"
        );
        m.base_mass = -2.0;
        assert_eq!(m.validate().unwrap_err().to_string(), "base_mass = -2 is not a finite positive number");
        m.base_mass = 10.0;
        m.calf_length = f64::NAN;
        assert!(m.validate().unwrap_err().to_string().starts_with("calf_length = NaN"));
        assert!(m.set("tail_length", 1.0).is_err());
    }
}
