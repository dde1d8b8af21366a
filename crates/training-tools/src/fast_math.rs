//! Element-wise math for the learners' hot loops.

/// Runs `f` compiled for the widest vector instructions this CPU has up to AVX2 and FMA (what
/// `pulp` dispatches to by default; our machines have them), chosen at run time: the build targets baseline x86-64, where the compiler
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
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r / 5040.0))))));
    p * power_of_two(shifted)
}

/// 1.5 · 2²³: adding it rounds a float to the nearest integer with plain arithmetic.
const ROUND: f32 = 12_582_912.0;

/// 2ⁿ for `shifted` = n + [`ROUND`], −126 ≤ n ≤ 127. The sum keeps n in its low mantissa bits
/// (its bits are those of `ROUND` plus n), so n is read from there: a float-to-integer cast
/// saturates, which baseline x86-64 does one lane at a time, and the loop would not vectorize.
#[inline(always)]
fn power_of_two(shifted: f32) -> f32 {
    f32::from_bits(shifted.to_bits().wrapping_sub(ROUND.to_bits() - 127) << 23)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_power_of_two_read_from_the_bits_is_exact_over_the_normal_range() {
        for n in -126..=127 {
            let shifted = n as f32 + ROUND;
            assert_eq!(power_of_two(shifted), 2f32.powi(n), "n = {n}");
            // What a float-to-integer cast gives, bit for bit.
            assert_eq!(power_of_two(shifted).to_bits(), (((shifted - ROUND) as i32 + 127) as u32) << 23);
        }
    }

    #[test]
    fn the_polynomial_exponential_is_accurate_everywhere() {
        for i in -8700..=8800 {
            let x = i as f32 / 100.0;
            let (ours, libm) = (exp(x), x.exp());
            assert!((ours - libm).abs() <= 3e-7 * libm, "{x}: {ours} vs {libm}");
        }
    }
}
