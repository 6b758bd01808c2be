//! The Matérn nu = 3/2 kernel with ARD lengthscales (DESIGN.md section 3):
//! k(x, x') = s (1 + sqrt(3) r) exp(-sqrt(3) r), r^2 = sum_d ((x_d - x'_d) / l_d)^2.
//! Owns kernel evaluation only; validation of the hyperparameters lives in `Hyperparameters`.

use faer::{Mat, MatRef};

pub(crate) const SQRT3: f64 = 1.732_050_807_568_877_2;

/// Matérn-3/2 kernel with outputscale s and one lengthscale per feature.
#[derive(Clone, Debug, PartialEq)]
pub struct Matern32 {
    pub outputscale: f64,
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
        self.outputscale * (1.0 + t) * (-t).exp()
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

    /// Kernel matrix between scaled row-major point sets (see `scaled_rows`).
    pub(crate) fn matrix_scaled(&self, a: &[f64], b: &[f64]) -> Mat<f64> {
        let d = self.dim();
        debug_assert!(d > 0);
        let (na, nb) = (a.len() / d, b.len() / d);
        Mat::from_fn(na, nb, |i, j| {
            let pa = &a[i * d..(i + 1) * d];
            let pb = &b[j * d..(j + 1) * d];
            let mut r2 = 0.0;
            for k in 0..d {
                let t = pa[k] - pb[k];
                r2 += t * t;
            }
            self.of_distance(r2.sqrt())
        })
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
            }
        }
    }
}
