//! Matrix exponential by scaling and squaring with Padé approximants
//! (Higham 2005, "The scaling and squaring method for the matrix exponential
//! revisited"), used by the ZOH discretisation (docs/method.md §7).
//!
//! ```text
//! e^A = (e^{A/2^s})^{2^s},   e^{X} ≈ r_m(X) = q_m(X)⁻¹ p_m(X),  p_m(X) = U + V, q_m(X) = V − U
//! ```
//! with `U` the odd and `V` the even part of the degree-`m` Padé numerator. The degree
//! `m ∈ {3, 5, 7, 9, 13}` and the scaling `s` are chosen from the 1-norm so that the
//! backward error is below the unit roundoff (Higham's `θ_m` table): for
//! `‖A‖₁ ≤ θ_m` no scaling is needed, otherwise `s = ⌈log₂(‖A‖₁/θ₁₃)⌉` with `m = 13`.

use nalgebra::DMatrix;

use crate::error::{expect_finite, LinalgError};

/// Higham 2005, Table 2.3: largest 1-norm for which `r_m` is accurate to unit roundoff.
const THETA: [(usize, f64); 4] = [
    (3, 1.495_585_217_958_292e-2),
    (5, 2.539_398_330_063_23e-1),
    (7, 9.504_178_996_162_932e-1),
    (9, 2.097_847_961_257_068),
];
const THETA_13: f64 = 5.371_920_351_148_152;

/// Padé numerator coefficients `b_0..b_m` (Higham 2005, eq. 2.4 / Alg. 2.3).
const B3: [f64; 4] = [120.0, 60.0, 12.0, 1.0];
const B5: [f64; 6] = [30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0];
const B7: [f64; 8] = [
    17_297_280.0,
    8_648_640.0,
    1_995_840.0,
    277_200.0,
    25_200.0,
    1_512.0,
    56.0,
    1.0,
];
const B9: [f64; 10] = [
    17_643_225_600.0,
    8_821_612_800.0,
    2_075_673_600.0,
    302_702_400.0,
    30_270_240.0,
    2_162_160.0,
    110_880.0,
    3_960.0,
    90.0,
    1.0,
];
const B13: [f64; 14] = [
    64_764_752_532_480_000.0,
    32_382_376_266_240_000.0,
    7_771_770_303_897_600.0,
    1_187_353_796_428_800.0,
    129_060_195_264_000.0,
    10_559_470_521_600.0,
    670_442_572_800.0,
    33_522_128_640.0,
    1_323_241_920.0,
    40_840_800.0,
    960_960.0,
    16_380.0,
    182.0,
    1.0,
];

/// Matrix 1-norm (maximum absolute column sum).
fn norm1(a: &DMatrix<f64>) -> f64 {
    a.column_iter()
        .map(|c| c.iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// `U`, `V` of the degree-`m` Padé approximant for `m ∈ {3, 5, 7, 9}`:
/// `U = A·Σ b_{2j+1} A^{2j}`, `V = Σ b_{2j} A^{2j}`.
fn pade_low(a: &DMatrix<f64>, b: &[f64]) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let a2 = a * a;
    let mut pow = DMatrix::<f64>::identity(n, n); // A^{2j}
    let mut u_inner = DMatrix::<f64>::zeros(n, n);
    let mut v = DMatrix::<f64>::zeros(n, n);
    for j in 0..b.len() / 2 {
        u_inner += &pow * b[2 * j + 1];
        v += &pow * b[2 * j];
        pow = &pow * &a2;
    }
    (a * u_inner, v)
}

/// `U`, `V` of the degree-13 Padé approximant (Higham 2005, Alg. 2.3, lines 11–13).
fn pade13(a: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let b = &B13;
    let id = DMatrix::<f64>::identity(n, n);
    let a2 = a * a;
    let a4 = &a2 * &a2;
    let a6 = &a2 * &a4;
    let u_hi = &a6 * b[13] + &a4 * b[11] + &a2 * b[9];
    let u = a * (&a6 * u_hi + &a6 * b[7] + &a4 * b[5] + &a2 * b[3] + &id * b[1]);
    let v_hi = &a6 * b[12] + &a4 * b[10] + &a2 * b[8];
    let v = &a6 * v_hi + &a6 * b[6] + &a4 * b[4] + &a2 * b[2] + &id * b[0];
    (u, v)
}

/// `r_m = (V − U)⁻¹ (U + V)`.
fn pade_solve(u: DMatrix<f64>, v: DMatrix<f64>) -> Result<DMatrix<f64>, LinalgError> {
    let q = &v - &u;
    let p = v + u;
    q.lu()
        .solve(&p)
        .ok_or(LinalgError::Singular("expm Padé denominator"))
}

/// The matrix exponential `e^A` of a square, finite matrix (module docs for the method).
///
/// Returns an error (instead of panicking) for a non-square or non-finite input.
pub fn expm(a: &DMatrix<f64>) -> Result<DMatrix<f64>, LinalgError> {
    if !a.is_square() {
        return Err(LinalgError::dims(
            "expm input",
            (a.nrows(), a.nrows()),
            a.shape(),
        ));
    }
    expect_finite("expm input", a)?;
    let n = a.nrows();
    if n == 0 {
        return Ok(DMatrix::zeros(0, 0));
    }
    let norm = norm1(a);
    for (m, theta) in THETA {
        if norm <= theta {
            let b: &[f64] = match m {
                3 => &B3,
                5 => &B5,
                7 => &B7,
                _ => &B9,
            };
            let (u, v) = pade_low(a, b);
            return pade_solve(u, v);
        }
    }
    let s = if norm > THETA_13 {
        (norm / THETA_13).log2().ceil().max(0.0) as i32
    } else {
        0
    };
    let scaled = a * 2f64.powi(-s);
    let (u, v) = pade13(&scaled);
    let mut e = pade_solve(u, v)?;
    for _ in 0..s {
        e = &e * &e;
    }
    if e.iter().all(|x| x.is_finite()) {
        Ok(e)
    } else {
        Err(LinalgError::NonFinite("expm result (overflow)"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn max_rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).amax() / b.amax()
    }

    #[test]
    fn diagonal_matrix_gives_scalar_exponentials() {
        for scale in [1e-3, 0.1, 1.0, 4.0, 30.0] {
            let d = [-1.3, 0.2, 2.0];
            let a = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
                3,
                d.iter().map(|x| x * scale),
            ));
            let e = expm(&a).unwrap();
            for (i, x) in d.iter().enumerate() {
                let want = (x * scale).exp();
                // The relative condition number of e^λ is |λ|: allow a few ulps per unit.
                let rel = (e[(i, i)] - want).abs() / want;
                assert!(
                    rel <= 1e-15 * (1.0 + 2.0 * (x * scale).abs()),
                    "{scale} {i}: {rel:e}"
                );
            }
            assert_eq!(e[(0, 1)], 0.0);
        }
    }

    #[test]
    fn rotation_generator_gives_cos_sin() {
        // exp([[0, w], [−w, 0]]) = [[cos w, sin w], [−sin w, cos w]], every Padé branch.
        for w in [1e-3, 0.1, 0.5, 1.5, 3.0, 12.0, 100.0] {
            let a = DMatrix::from_row_slice(2, 2, &[0.0, w, -w, 0.0]);
            let e = expm(&a).unwrap();
            let want = DMatrix::from_row_slice(2, 2, &[w.cos(), w.sin(), -w.sin(), w.cos()]);
            // Squaring amplifies rounding by ~ the number of squarings; still ≪ 1e-12.
            assert!(
                (&e - &want).amax() < 1e-13 * (1.0 + w),
                "w={w}: {e} vs {want}"
            );
        }
    }

    #[test]
    fn nilpotent_jordan_block_gives_the_truncated_series() {
        // A = t·J (4×4 shift): e^A = I + A + A²/2 + A³/6 exactly.
        for t in [0.01, 1.0, 7.0] {
            let mut a = DMatrix::zeros(4, 4);
            for i in 0..3 {
                a[(i, i + 1)] = t;
            }
            let id = DMatrix::<f64>::identity(4, 4);
            let a2 = &a * &a;
            let want = &id + &a + &a2 / 2.0 + &a2 * &a / 6.0;
            assert!(max_rel(&expm(&a).unwrap(), &want) < 1e-15, "t={t}");
        }
    }

    #[test]
    fn inverse_and_non_square_and_non_finite() {
        let a = DMatrix::from_row_slice(3, 3, &[0.1, 2.0, -1.0, 0.3, -4.0, 0.7, 1.1, 0.0, 0.5]);
        let prod = expm(&a).unwrap() * expm(&(-&a)).unwrap();
        assert!((prod - DMatrix::<f64>::identity(3, 3)).amax() < 1e-13);
        assert!(matches!(
            expm(&DMatrix::zeros(2, 3)),
            Err(LinalgError::DimensionMismatch { .. })
        ));
        let mut bad = DMatrix::zeros(2, 2);
        bad[(0, 1)] = f64::NAN;
        assert!(matches!(expm(&bad), Err(LinalgError::NonFinite(_))));
    }
}
