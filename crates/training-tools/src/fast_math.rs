//! Element-wise math for the learners' hot loops.

/// Runs `f` compiled for the widest vector instructions this CPU has (AVX2 and FMA on our
/// machines), chosen at run time: the build targets baseline x86-64, where the compiler
/// vectorizes loops four floats wide. `f` and what it calls with `#[inline(always)]` are
/// compiled once per instruction set; a rayon closure inside runs on another thread and needs
/// its own call.
#[inline(always)]
pub fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

/// eˣ to about 2e-7 relative, without branches or calls so that loops over it vectorize
/// (libm's expf is a call per element, 80 ns a call on our 2-core training machines): x = n ln 2 + r
/// with |r| ≤ ln 2 / 2, eʳ by its Taylor polynomial of degree 7, 2ⁿ through the exponent bits.
/// Inputs are clamped to [−87, 88], where f32 stays normal.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding 1.5 · 2²³ rounds to the nearest integer with plain arithmetic, and leaves that
    // integer n in the sum's low mantissa bits: its bits are those of 1.5 · 2²³ plus n. Reading
    // n from there rather than by a float-to-integer cast keeps the loop vectorized (the cast
    // saturates, which the baseline x86-64 instruction set does one lane at a time).
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r / 5040.0))))));
    p * f32::from_bits(shifted.to_bits().wrapping_sub(ROUND.to_bits() - 127) << 23)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_polynomial_exponential_is_accurate_everywhere() {
        for i in -8700..=8800 {
            let x = i as f32 / 100.0;
            let (ours, libm) = (exp(x), x.exp());
            assert!((ours - libm).abs() <= 3e-7 * libm, "{x}: {ours} vs {libm}");
        }
    }
}
