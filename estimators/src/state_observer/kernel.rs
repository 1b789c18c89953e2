//! The per-sample update of a designed state observer (docs/method.md §7) with its
//! dimension fixed at compile time, for the chain sizes the lab runs (`n = 3`: 8, 9 and
//! 12 augmented states). Everything lives in fixed-size arrays, so the products unroll
//! and vectorise with no bounds checks. The operations and their order are exactly those
//! of the general path in `StateObserver::step`, so both give the same bits.
//!
//! ```text
//! ẑ⁻ = Γ·u + Σ_j Φ[:, j]·ẑ_j        (column by column: the rows accumulate independently)
//! ν_r = y_r − C_r·ẑ⁻                (two interleaved partial sums; y = x0 alone: ν = y − ẑ⁻_0)
//! ẑ  = ẑ⁻ + Σ_r L[:, r]·ν_r
//! ```
//!
//! On x86-64 processors with AVX the same function is also compiled for AVX and chosen
//! at run time (four lanes instead of two). Lanes never mix and nothing is fused, so both
//! builds perform the same IEEE operations in the same order: the same bits, which a test
//! checks.

// The loops index by state number on purpose: they spell out the matrix algebra above.
#![allow(clippy::needless_range_loop)]

/// 4-lane registers the AVX prediction holds (12 states at most).
const AVX_CHUNKS: usize = 3;

/// The kernel an observer steps with.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Kernel {
    /// 8 states: `encoder` on a 3-mass chain.
    Fixed8(Box<Fixed<8>>),
    /// 9 states: `arso` on a 3-mass chain.
    Fixed9(Box<Fixed<9>>),
    /// 12 states: `arso-exact` on a 3-mass chain.
    Fixed12(Box<Fixed<12>>),
    /// Any other dimension: the general slice code.
    General,
}

impl Kernel {
    /// The fixed kernel for dimension `d`, or [`Kernel::General`].
    pub(super) fn new(d: usize, parts: &Parts<'_>) -> Self {
        match d {
            8 => Fixed::new(parts).map_or(Self::General, |k| Self::Fixed8(Box::new(k))),
            9 => Fixed::new(parts).map_or(Self::General, |k| Self::Fixed9(Box::new(k))),
            12 => Fixed::new(parts).map_or(Self::General, |k| Self::Fixed12(Box::new(k))),
            _ => Self::General,
        }
    }
}

#[cfg(test)]
impl Kernel {
    /// The same kernel stepping with the baseline build only.
    pub(super) fn portable(&self) -> Self {
        match self {
            Self::Fixed8(k) => Self::Fixed8(Box::new(k.without_avx())),
            Self::Fixed9(k) => Self::Fixed9(Box::new(k.without_avx())),
            Self::Fixed12(k) => Self::Fixed12(Box::new(k.without_avx())),
            Self::General => Self::General,
        }
    }

    /// Whether this is one of the fixed-size kernels, and whether it steps with AVX.
    pub(super) fn describe(&self) -> (bool, bool) {
        match self {
            Self::Fixed8(k) => (true, k.avx),
            Self::Fixed9(k) => (true, k.avx),
            Self::Fixed12(k) => (true, k.avx),
            Self::General => (false, false),
        }
    }
}

/// The coefficients a kernel is built from (the observer's own storage).
pub(super) struct Parts<'a> {
    /// `Φ` column-major.
    pub phi_cols: &'a [f64],
    pub gamma: &'a [f64],
    /// `C` row-major (`outputs × d`).
    pub c: &'a [f64],
    /// `L` row-major (`d × outputs`).
    pub l: &'a [f64],
    pub outputs: usize,
    pub y_is_x0: bool,
}

/// A `D`-state observer update (module docs).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Fixed<const D: usize> {
    phi_cols: [[f64; D]; D],
    gamma: [f64; D],
    /// The output rows `C_r`.
    c: [[f64; D]; 2],
    /// The gain columns `L[:, r]`.
    l: [[f64; D]; 2],
    outputs: usize,
    y_is_x0: bool,
    /// The processor has AVX: step with the AVX build of [`Fixed::step_portable`].
    avx: bool,
}

impl<const D: usize> Fixed<D> {
    fn new(p: &Parts<'_>) -> Option<Self> {
        if p.phi_cols.len() != D * D
            || p.gamma.len() != D
            || p.outputs == 0
            || p.outputs > 2
            || p.c.len() != p.outputs * D
            || p.l.len() != p.outputs * D
        {
            return None;
        }
        let mut k = Self {
            phi_cols: [[0.0; D]; D],
            gamma: [0.0; D],
            c: [[0.0; D]; 2],
            l: [[0.0; D]; 2],
            outputs: p.outputs,
            y_is_x0: p.y_is_x0,
            avx: has_avx() && D / 4 <= AVX_CHUNKS,
        };
        for (col, src) in k.phi_cols.iter_mut().zip(p.phi_cols.chunks_exact(D)) {
            col.copy_from_slice(src);
        }
        k.gamma.copy_from_slice(p.gamma);
        for r in 0..p.outputs {
            k.c[r].copy_from_slice(&p.c[r * D..(r + 1) * D]);
            for i in 0..D {
                k.l[r][i] = p.l[i * p.outputs + r];
            }
        }
        Some(k)
    }

    /// One update of `z` with input `u` and outputs `y` (module docs).
    #[inline]
    pub(super) fn step(&self, z: &mut [f64; D], u: f64, y: [f64; 2]) {
        #[cfg(target_arch = "x86_64")]
        if self.avx {
            // SAFETY: `avx` is true only when the running processor reports AVX.
            unsafe { self.step_avx(z, u, y) };
            return;
        }
        self.step_portable(z, u, y);
    }

    /// The update with the prediction in explicit 4-lane AVX arithmetic.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    fn step_avx(&self, z: &mut [f64; D], u: f64, y: [f64; 2]) {
        use std::arch::x86_64::{
            __m256d, _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd, _mm256_set1_pd,
            _mm256_storeu_pd,
        };
        // Rows `0..4·chunks` in 4-lane registers, the rest (D = 9: one row) scalar.
        let chunks = (D / 4).min(AVX_CHUNKS);
        let load = |v: &[f64; D], c: usize| -> __m256d {
            // SAFETY: `c < chunks ≤ D/4`, so the four lanes `4c..4c+4` lie inside `v`.
            unsafe { _mm256_loadu_pd(v.as_ptr().add(4 * c)) }
        };
        let mut p = [0.0f64; D];
        let mut acc = [_mm256_set1_pd(0.0); AVX_CHUNKS];
        let uu = _mm256_set1_pd(u);
        for c in 0..chunks {
            acc[c] = _mm256_mul_pd(load(&self.gamma, c), uu);
        }
        for i in 4 * chunks..D {
            p[i] = self.gamma[i] * u;
        }
        for j in 0..D {
            let zj = z[j];
            let zz = _mm256_set1_pd(zj);
            let col = &self.phi_cols[j];
            for c in 0..chunks {
                acc[c] = _mm256_add_pd(acc[c], _mm256_mul_pd(load(col, c), zz));
            }
            for i in 4 * chunks..D {
                p[i] += col[i] * zj;
            }
        }
        for c in 0..chunks {
            // SAFETY: as for `load`, the lanes `4c..4c+4` lie inside `p`.
            unsafe { _mm256_storeu_pd(p.as_mut_ptr().add(4 * c), acc[c]) };
        }
        self.correct(z, &p, y);
    }

    /// The same kernel without the AVX build (to compare both in tests).
    #[cfg(test)]
    fn without_avx(&self) -> Self {
        Self {
            avx: false,
            ..self.clone()
        }
    }

    /// The update itself, for the baseline instruction set.
    #[inline(always)]
    fn step_portable(&self, z: &mut [f64; D], u: f64, y: [f64; 2]) {
        let mut p = [0.0f64; D];
        for i in 0..D {
            p[i] = self.gamma[i] * u;
        }
        for j in 0..D {
            let zj = z[j];
            let col = &self.phi_cols[j];
            for i in 0..D {
                p[i] += col[i] * zj;
            }
        }
        self.correct(z, &p, y);
    }

    /// `ẑ = ẑ⁻ + L·(y − C·ẑ⁻)` from the prediction `p`.
    #[inline(always)]
    fn correct(&self, z: &mut [f64; D], p: &[f64; D], y: [f64; 2]) {
        if self.y_is_x0 {
            let innov = y[0] - p[0];
            let l = &self.l[0];
            for i in 0..D {
                z[i] = p[i] + l[i] * innov;
            }
            return;
        }
        let mut innov = [0.0f64; 2];
        for r in 0..self.outputs {
            let row = &self.c[r];
            let (mut even, mut odd) = (0.0, 0.0);
            for i in 0..D / 2 {
                even += row[2 * i] * p[2 * i];
                odd += row[2 * i + 1] * p[2 * i + 1];
            }
            if D % 2 == 1 {
                even += row[D - 1] * p[D - 1];
            }
            innov[r] = y[r] - (even + odd);
        }
        if self.outputs == 2 {
            for i in 0..D {
                z[i] = p[i] + self.l[0][i] * innov[0] + self.l[1][i] * innov[1];
            }
        } else {
            for i in 0..D {
                z[i] = p[i] + self.l[0][i] * innov[0];
            }
        }
    }
}

/// Whether the running processor has AVX.
fn has_avx() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
