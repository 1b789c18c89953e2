//! `sin(2π·r)` and `cos(2π·r)` of an angle given in turns, for the cogging basis
//! (docs/method.md §4): the per-sample compensation evaluates it at every sample, so it is
//! written out here instead of calling the platform's `sin_cos`.
//!
//! ```text
//! k = round(256·r),  f = r − k/256 ∈ [−1/512, 1/512],  θ = 2π·f,  |θ| ≤ π/256
//! (s_k, c_k) = (sin 2πk/256, cos 2πk/256)            (table, correctly rounded)
//! sin θ ≈ θ − θ³/6 + θ⁵/120,  cos θ − 1 ≈ −θ²/2 + θ⁴/24 − θ⁶/720   (truncation < 1e−17)
//! sin 2πr = s_k + (s_k·(cos θ − 1) + c_k·sin θ)
//! cos 2πr = c_k + (c_k·(cos θ − 1) − s_k·sin θ)
//! ```
//!
//! Only IEEE additions and multiplications in a fixed order and a table of bit patterns
//! are used (no fused multiply-add, no platform library), so the result is the same bits
//! on every platform and in every build profile — which the bit-exact replay relies on.
//! The error is within a few units in the last place.

mod table;
use table::TABLE;

/// Table steps per turn (a power of two).
const STEPS: u64 = 256;

/// Largest `|r|` handled by the fast path; beyond it (or for a non-finite `r`) the
/// platform's `sin_cos` is used. A position of 1 km on a 1 mm pitch is still inside.
const FAST_LIMIT: f64 = (1u64 << 40) as f64;

/// `1.5·2⁵²`: adding and subtracting it rounds a double of magnitude < 2⁵¹ to the nearest
/// integer (ties to even) without a library call.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

const S3: f64 = -1.0 / 6.0;
const S5: f64 = 1.0 / 120.0;
const C2: f64 = -0.5;
const C4: f64 = 1.0 / 24.0;
const C6: f64 = -1.0 / 720.0;

/// `(sin 2πr, cos 2πr)` (module docs). Deterministic to the bit; within a few units in the
/// last place of the exact values.
#[inline]
pub fn sin_cos_turns(r: f64) -> (f64, f64) {
    // One comparison for both the range and NaN (a NaN is not less than anything).
    if r.abs().partial_cmp(&FAST_LIMIT) != Some(std::cmp::Ordering::Less) {
        return (std::f64::consts::TAU * r).sin_cos();
    }
    let shifted = STEPS as f64 * r + ROUND_MAGIC;
    let k = shifted - ROUND_MAGIC;
    // The sum's unit in the last place is 1, so its low mantissa bits are k mod 2^j
    // (also for negative k): the eight lowest index the table.
    let [s_k, c_k] = TABLE[(shifted.to_bits() % STEPS) as usize];
    let theta = std::f64::consts::TAU * (r - k * (1.0 / STEPS as f64));
    let z = theta * theta;
    let sin_theta = theta + theta * z * (S3 + z * S5);
    let cos_theta_m1 = z * (C2 + z * (C4 + z * C6));
    (
        s_k + (s_k * cos_theta_m1 + c_k * sin_theta),
        c_k + (c_k * cos_theta_m1 - s_k * sin_theta),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_platform_within_a_few_ulp() {
        // Against the platform's correctly-rounded-ish sin_cos of the same angle: the only
        // extra error is the kernels' and the rounding of 2π·f (≤ 2 ulp of 1).
        let mut worst = 0.0f64;
        for k in -200_000i64..=200_000 {
            let r = k as f64 * 1.234_567e-4 + 1e-9 * (k as f64).sin();
            let (s, c) = sin_cos_turns(r);
            let f = r - r.round();
            let (ws, wc) = (std::f64::consts::TAU * f).sin_cos();
            worst = worst.max((s - ws).abs()).max((c - wc).abs());
        }
        assert!(worst < 1e-15, "worst absolute error {worst:e}");
    }

    #[test]
    fn exact_at_the_quarter_turns_and_odd_even() {
        assert_eq!(sin_cos_turns(0.0), (0.0, 1.0));
        assert_eq!(sin_cos_turns(0.25), (1.0, 0.0));
        assert_eq!(sin_cos_turns(0.5), (0.0, -1.0));
        assert_eq!(sin_cos_turns(-0.25), (-1.0, 0.0));
        assert_eq!(sin_cos_turns(0.125).0, std::f64::consts::FRAC_1_SQRT_2);
        for r in [0.01, 0.1, 0.3, 0.49, 1.7, 123.456] {
            let (s, c) = sin_cos_turns(r);
            let (sn, cn) = sin_cos_turns(-r);
            assert_eq!((sn, cn), (-s, c), "r = {r}");
            assert!((s * s + c * c - 1.0).abs() < 4e-16, "r = {r}");
        }
    }

    #[test]
    fn the_table_is_the_sine_and_cosine_of_its_angles() {
        // Against the platform, whose own rounding of the angle (up to 4.4e-16 at 2π)
        // shows in its result; a wrong or misplaced entry is off by far more.
        for (i, &[s, c]) in TABLE.iter().enumerate() {
            let (ws, wc) = (std::f64::consts::TAU * i as f64 / STEPS as f64).sin_cos();
            assert!(
                (s - ws).abs() < 1e-15 && (c - wc).abs() < 1e-15,
                "entry {i}"
            );
            assert!((s * s + c * c - 1.0).abs() < 4e-16, "entry {i}");
        }
    }

    #[test]
    fn huge_and_non_finite_angles_take_the_platform_path() {
        let r = 3.0e15;
        assert_eq!(sin_cos_turns(r), (std::f64::consts::TAU * r).sin_cos());
        let (s, c) = sin_cos_turns(f64::NAN);
        assert!(s.is_nan() && c.is_nan());
        let (s, c) = sin_cos_turns(f64::INFINITY);
        assert!(s.is_nan() && c.is_nan());
    }
}
