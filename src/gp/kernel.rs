//! The Matérn nu = 3/2 kernel with ARD lengthscales (DESIGN.md section 3):
//! k(x, x') = s (1 + sqrt(3) r) exp(-sqrt(3) r), r^2 = sum_d ((x_d - x'_d) / l_d)^2.
//! [`Kernel`] is what the rest of the engine (and the planner, through
//! `gp::ConditionalCovariance`) needs of a covariance function; [`Matern32`] implements it.
//! Owns kernel evaluation only; validation of the hyperparameters lives in `Hyperparameters`.

use faer::{Mat, MatRef};

pub(crate) const SQRT3: f64 = 1.732_050_807_568_877_2;

/// exp(x) for x <= 0 (0 below -708), written branch-free so loops over it vectorise; relative
/// error within a few ulp of `f64::exp` (tested). Range reduction x = k ln 2 + r, |r| <= ln2/2,
/// then a degree-13 Taylor polynomial (truncation error < 1e-17).
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer
    const INV_LN2: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    let xc = x.max(-708.0);
    let shifted = xc * INV_LN2 + MAGIC;
    let kf = shifted - MAGIC;
    let r = (xc - kf * LN2_HI) - kf * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0; // 1/13!
    for c in [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    let k = shifted.to_bits().wrapping_sub(MAGIC.to_bits()) as i64;
    let scale = f64::from_bits(((k + 1023) as u64) << 52);
    if x >= -708.0 { p * scale } else { 0.0 }
}

/// A stationary covariance function evaluated on points embedded in the kernel's own
/// coordinates (for ARD kernels: each feature divided by its lengthscale), so that a point
/// met many times is embedded once.
pub trait Kernel {
    /// Number of features of a raw point.
    fn dim(&self) -> usize;
    /// k(x, x), the same for every x.
    fn prior_variance(&self) -> f64;
    /// Appends the embedding of the raw point `x` (`dim()` entries) to `out`.
    fn embed_into(&self, x: &[f64], out: &mut Vec<f64>);
    /// k between two embedded points.
    fn eval_embedded(&self, a: &[f64], b: &[f64]) -> f64;
    /// k(a, b) for two raw points.
    fn eval(&self, a: &[f64], b: &[f64]) -> f64;
}

/// Matérn-3/2 kernel with outputscale s and one lengthscale per feature.
#[derive(Clone, Debug, PartialEq)]
pub struct Matern32 {
    /// Outputscale s: the prior variance k(x, x), > 0.
    pub outputscale: f64,
    /// ARD lengthscales l_d, one per feature, each > 0, in the units of that feature.
    pub lengthscales: Vec<f64>,
}

impl Matern32 {
    /// Number of features the kernel expects.
    pub fn dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// k(x, x) = s for every x.
    pub fn diag_value(&self) -> f64 {
        self.outputscale
    }

    /// k as a function of the scaled distance r.
    #[inline]
    pub fn of_distance(&self, r: f64) -> f64 {
        let t = SQRT3 * r;
        self.outputscale * (1.0 + t) * exp_nonpositive(-t)
    }

    /// k(a, b) for two single points given as slices.
    pub fn value(&self, a: &[f64], b: &[f64]) -> f64 {
        debug_assert_eq!(a.len(), self.dim());
        debug_assert_eq!(b.len(), self.dim());
        let r2: f64 = a
            .iter()
            .zip(b)
            .zip(&self.lengthscales)
            .map(|((x, y), l)| {
                let d = (x - y) / l;
                d * d
            })
            .sum();
        self.of_distance(r2.sqrt())
    }

    /// Rows of `x` divided by the lengthscales, stored row-major (point i at `[i*d .. (i+1)*d]`).
    pub(crate) fn scaled_rows(&self, x: MatRef<'_, f64>) -> Vec<f64> {
        let d = self.dim();
        debug_assert_eq!(x.ncols(), d);
        let mut out = Vec::with_capacity(x.nrows() * d);
        for i in 0..x.nrows() {
            for (k, l) in self.lengthscales.iter().enumerate() {
                out.push(x[(i, k)] / l);
            }
        }
        out
    }

    /// k between two scaled points (see `scaled_rows`).
    #[inline]
    pub(crate) fn value_scaled(&self, a: &[f64], b: &[f64]) -> f64 {
        let r2: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
        self.of_distance(r2.sqrt())
    }

    /// Kernel matrix between scaled row-major point sets (see `scaled_rows`).
    pub(crate) fn matrix_scaled(&self, a: &[f64], b: &[f64]) -> Mat<f64> {
        let d = self.dim();
        debug_assert!(d > 0);
        let (na, nb) = (a.len() / d, b.len() / d);
        // feature-major copy of `a` so the loop over rows vectorises
        let mut a_fm = vec![0.0; na * d];
        for i in 0..na {
            for k in 0..d {
                a_fm[k * na + i] = a[i * d + k];
            }
        }
        let mut out = Mat::<f64>::zeros(na, nb);
        let s = self.outputscale;
        for j in 0..nb {
            let pb = &b[j * d..(j + 1) * d];
            let col = out
                .col_mut(j)
                .try_as_col_major_mut()
                .expect("owned matrix columns are contiguous")
                .as_slice_mut();
            for (k, &bk) in pb.iter().enumerate() {
                let feature = &a_fm[k * na..(k + 1) * na];
                for (acc, &ak) in col.iter_mut().zip(feature) {
                    let t = ak - bk;
                    *acc += t * t;
                }
            }
            for v in col.iter_mut() {
                let t = SQRT3 * v.sqrt();
                *v = s * (1.0 + t) * exp_nonpositive(-t);
            }
        }
        out
    }

    /// K(a, b): one row per point of `a`, one column per point of `b`.
    /// Both must have `dim()` columns (checked by the callers in `ExactGp`; here a debug assert).
    pub fn matrix(&self, a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
        debug_assert_eq!(a.ncols(), self.dim());
        debug_assert_eq!(b.ncols(), self.dim());
        if self.dim() == 0 {
            // no features: every pair is at distance 0
            return Mat::from_fn(a.nrows(), b.nrows(), |_, _| self.outputscale);
        }
        let sa = self.scaled_rows(a);
        let sb = self.scaled_rows(b);
        self.matrix_scaled(&sa, &sb)
    }
}

impl Kernel for Matern32 {
    fn dim(&self) -> usize {
        Matern32::dim(self)
    }

    fn prior_variance(&self) -> f64 {
        self.diag_value()
    }

    fn embed_into(&self, x: &[f64], out: &mut Vec<f64>) {
        debug_assert_eq!(x.len(), Matern32::dim(self));
        out.extend(x.iter().zip(&self.lengthscales).map(|(x, l)| x / l));
    }

    #[inline]
    fn eval_embedded(&self, a: &[f64], b: &[f64]) -> f64 {
        self.value_scaled(a, b)
    }

    fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        self.value(a, b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_at_zero_distance_is_outputscale_and_decays() {
        let k = Matern32 {
            outputscale: 2.0,
            lengthscales: vec![1.0, 3.0],
        };
        assert_eq!(k.value(&[1.0, 2.0], &[1.0, 2.0]), 2.0);
        let near = k.value(&[0.0, 0.0], &[0.1, 0.0]);
        let far = k.value(&[0.0, 0.0], &[1.0, 0.0]);
        assert!(near < 2.0 && far < near && far > 0.0);
        // the longer lengthscale makes the second feature matter less
        assert!(k.value(&[0.0, 0.0], &[0.0, 1.0]) > far);
    }

    #[test]
    fn fast_exp_matches_std_exp() {
        let mut worst: f64 = 0.0;
        for i in 0..200_000 {
            let x = -(i as f64) * 0.0036; // 0 .. -720
            let want = x.exp();
            let got = exp_nonpositive(x);
            if x >= -708.0 {
                worst = worst.max((got - want).abs() / want);
            } else {
                assert_eq!(got, 0.0);
            }
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
    }

    #[test]
    fn matrix_matches_pointwise_values() {
        let k = Matern32 {
            outputscale: 1.5,
            lengthscales: vec![0.7, 2.0],
        };
        let a = Mat::from_fn(3, 2, |i, j| (i * 2 + j) as f64 * 0.3);
        let b = Mat::from_fn(4, 2, |i, j| (i as f64) - (j as f64) * 0.5);
        let m = k.matrix(a.as_ref(), b.as_ref());
        assert_eq!((m.nrows(), m.ncols()), (3, 4));
        for i in 0..3 {
            for j in 0..4 {
                let ra: Vec<f64> = (0..2).map(|c| a[(i, c)]).collect();
                let rb: Vec<f64> = (0..2).map(|c| b[(j, c)]).collect();
                assert!((m[(i, j)] - k.value(&ra, &rb)).abs() < 1e-14);
                let r: f64 = ra
                    .iter()
                    .zip(&rb)
                    .zip(&k.lengthscales)
                    .map(|((x, y), l)| ((x - y) / l).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let t = SQRT3 * r;
                let reference = 1.5 * (1.0 + t) * (-t).exp();
                assert!((m[(i, j)] - reference).abs() <= 1e-15 * reference.max(1e-300) * 4.0);
            }
        }
    }
}
