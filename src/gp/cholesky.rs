//! Cholesky factorisation with jitter escalation, and the growing [`IncrementalCholesky`].
//!
//! Jitter (DESIGN.md section 3): on failure add 1e-10 x mean(diag) to the diagonal, x10 per try,
//! up to 1e-4 x mean(diag); then a typed [`GpError::NotPositiveDefinite`]. Factors returned here
//! are lower triangular with an explicitly zeroed upper triangle.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{
    LltRegularization, cholesky_in_place, cholesky_in_place_scratch,
};
use faer::{Mat, MatMut, MatRef, Par};

use super::GpError;

pub(crate) const JITTER_START: f64 = 1e-10;
pub(crate) const JITTER_MAX: f64 = 1e-4;
/// A pivot (L_jj^2) below this fraction of the mean diagonal counts as a loss of definiteness:
/// the solves would be ill-conditioned beyond what the smallest jitter gives.
pub(crate) const MIN_PIVOT_REL: f64 = 1e-12;

/// Mean absolute diagonal of a square matrix (1 when empty or degenerate).
pub(crate) fn mean_abs_diag(a: MatRef<'_, f64>) -> f64 {
    let n = a.nrows();
    if n == 0 {
        return 1.0;
    }
    let m = (0..n).map(|i| a[(i, i)].abs()).sum::<f64>() / n as f64;
    if m > 0.0 && m.is_finite() { m } else { 1.0 }
}

/// Factors `a` in place (lower triangle) without jitter; `Err(pivot index)` if not SPD or a
/// pivot is below `MIN_PIVOT_REL` x mean(diag).
pub(crate) fn cholesky_plain(mut a: MatMut<'_, f64>) -> Result<(), usize> {
    let n = a.nrows();
    if n == 0 {
        return Ok(());
    }
    let min_pivot = MIN_PIVOT_REL * mean_abs_diag(a.as_ref());
    let mut buf = MemBuffer::new(cholesky_in_place_scratch::<f64>(
        n,
        Par::Seq,
        Default::default(),
    ));
    let stack = MemStack::new(&mut buf);
    match cholesky_in_place(
        a.as_mut(),
        LltRegularization::default(),
        Par::Seq,
        stack,
        Default::default(),
    ) {
        Ok(_) => {}
        Err(faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index }) => {
            return Err(index);
        }
    }
    for j in 0..n {
        let d = a[(j, j)];
        if !(d.is_finite() && d > 0.0 && d * d >= min_pivot) {
            return Err(j);
        }
        for i in 0..j {
            a[(i, j)] = 0.0;
        }
    }
    Ok(())
}

/// Lower Cholesky factor of `a + jitter I`, with the smallest jitter of the escalation ladder
/// (0 first) that works. Returns the factor and the jitter used (absolute).
pub(crate) fn factor_with_jitter(
    a: MatRef<'_, f64>,
    what: &str,
) -> Result<(Mat<f64>, f64), GpError> {
    let n = a.nrows();
    let mut l = a.to_owned();
    if cholesky_plain(l.as_mut()).is_ok() {
        return Ok((l, 0.0));
    }
    let scale = mean_abs_diag(a);
    let mut rel = JITTER_START;
    let mut last_index = 0;
    while rel <= JITTER_MAX * (1.0 + 1e-9) {
        let jitter = rel * scale;
        l.copy_from(a);
        for i in 0..n {
            l[(i, i)] += jitter;
        }
        match cholesky_plain(l.as_mut()) {
            Ok(()) => return Ok((l, jitter)),
            Err(index) => last_index = index,
        }
        rel *= 10.0;
    }
    Err(GpError::NotPositiveDefinite {
        what: what.into(),
        index: last_index,
        jitter: JITTER_MAX * scale,
    })
}

/// Solves L X = B in place (L lower triangular), sequentially.
pub(crate) fn solve_lower_in_place(l: MatRef<'_, f64>, rhs: MatMut<'_, f64>) {
    if l.nrows() == 0 {
        return;
    }
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, rhs, Par::Seq);
}

/// Solves L^T X = B in place (L lower triangular), sequentially.
pub(crate) fn solve_lower_transpose_in_place(l: MatRef<'_, f64>, rhs: MatMut<'_, f64>) {
    if l.nrows() == 0 {
        return;
    }
    faer::linalg::triangular_solve::solve_upper_triangular_in_place(l.transpose(), rhs, Par::Seq);
}

/// 2 sum ln L_ii.
pub(crate) fn logdet_of_factor(l: MatRef<'_, f64>) -> f64 {
    (0..l.nrows()).map(|i| l[(i, i)].ln()).sum::<f64>() * 2.0
}

/// Lower Cholesky factor of a growing SPD matrix; `push` appends one row/column in O(n^2).
///
/// Rows are stored packed (row i holds i + 1 entries), so `truncate` is O(1) and a search tree
/// can factor a shared prefix once and backtrack.
#[derive(Clone, Debug, Default)]
pub struct IncrementalCholesky {
    /// Packed lower rows: row i starts at i (i + 1) / 2.
    data: Vec<f64>,
    /// `logdet_prefix[i]` = logdet of the leading (i + 1) x (i + 1) block.
    logdet_prefix: Vec<f64>,
}

impl IncrementalCholesky {
    /// An empty factor with room for `n` rows.
    pub fn with_capacity(n: usize) -> Self {
        Self {
            data: Vec::with_capacity(n * (n + 1) / 2),
            logdet_prefix: Vec::with_capacity(n),
        }
    }

    /// Number of rows factored.
    pub fn len(&self) -> usize {
        self.logdet_prefix.len()
    }

    /// True when nothing is factored.
    pub fn is_empty(&self) -> bool {
        self.logdet_prefix.is_empty()
    }

    /// Row i of L (its i + 1 leading entries).
    pub fn row(&self, i: usize) -> &[f64] {
        let start = i * (i + 1) / 2;
        &self.data[start..start + i + 1]
    }

    /// Solves L z = b by forward substitution (b has `len()` entries).
    pub fn solve_lower(&self, b: &[f64]) -> Vec<f64> {
        let n = self.len();
        debug_assert_eq!(b.len(), n);
        let mut z = Vec::with_capacity(n);
        for i in 0..n {
            let row = self.row(i);
            let s: f64 = row[..i].iter().zip(&z).map(|(a, b)| a * b).sum();
            z.push((b[i] - s) / row[i]);
        }
        z
    }

    /// Appends one item. `cross[i]` = covariance of the new item with item i (i < len), `diag` its
    /// variance. Returns ln(new pivot^2), the increase of logdet. Errors (leaving the factor
    /// unchanged) if the inputs are not finite or the pivot is not positive (below
    /// 1e-12 x `diag`: the new item is numerically determined by the previous ones).
    pub fn push(&mut self, cross: &[f64], diag: f64) -> Result<f64, GpError> {
        let n = self.len();
        if cross.len() != n {
            return Err(GpError::Dimension {
                what: "IncrementalCholesky::push cross".into(),
                expected: n,
                got: cross.len(),
            });
        }
        if !diag.is_finite() {
            return Err(GpError::NonFinite {
                what: "IncrementalCholesky::push diag".into(),
            });
        }
        super::check_finite_slice("IncrementalCholesky::push cross", cross)?;
        // The new row z = L^-1 cross, solved in place in the packed storage (no allocation once
        // the capacity is reserved); on failure the storage is cut back.
        let start = self.data.len();
        self.data.extend_from_slice(cross);
        for i in 0..n {
            let (done, new_row) = self.data.split_at_mut(start);
            let row = &done[i * (i + 1) / 2..i * (i + 1) / 2 + i + 1];
            let s: f64 = row[..i].iter().zip(&new_row[..i]).map(|(a, b)| a * b).sum();
            new_row[i] = (new_row[i] - s) / row[i];
        }
        let pivot2 = diag - self.data[start..].iter().map(|v| v * v).sum::<f64>();
        if !(pivot2.is_finite() && pivot2 > 0.0 && pivot2 >= MIN_PIVOT_REL * diag.abs()) {
            self.data.truncate(start);
            return Err(GpError::NotPositiveDefinite {
                what: "incremental covariance".into(),
                index: n,
                jitter: 0.0,
            });
        }
        let gain = pivot2.ln();
        self.data.push(pivot2.sqrt());
        let prev = self.logdet();
        self.logdet_prefix.push(prev + gain);
        Ok(gain)
    }

    /// Keeps only the first `n` rows (no-op if `n >= len()`).
    pub fn truncate(&mut self, n: usize) {
        if n < self.len() {
            self.data.truncate(n * (n + 1) / 2);
            self.logdet_prefix.truncate(n);
        }
    }

    /// logdet of the factored matrix (0 when empty).
    pub fn logdet(&self) -> f64 {
        self.logdet_prefix.last().copied().unwrap_or(0.0)
    }

    /// The factor as a dense lower-triangular matrix.
    pub fn to_mat(&self) -> Mat<f64> {
        let n = self.len();
        Mat::from_fn(n, n, |i, j| if j <= i { self.row(i)[j] } else { 0.0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(n: usize) -> Mat<f64> {
        let b = Mat::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.4);
        let mut a = &b * b.transpose();
        for i in 0..n {
            a[(i, i)] += 0.5;
        }
        a
    }

    #[test]
    fn incremental_matches_full_and_truncates() {
        let a = spd(6);
        let (l, jitter) = factor_with_jitter(a.as_ref(), "test").unwrap();
        assert_eq!(jitter, 0.0);
        let mut inc = IncrementalCholesky::with_capacity(6);
        for k in 0..6 {
            let cross: Vec<f64> = (0..k).map(|i| a[(k, i)]).collect();
            inc.push(&cross, a[(k, k)]).unwrap();
        }
        let m = inc.to_mat();
        for i in 0..6 {
            for j in 0..6 {
                assert!((m[(i, j)] - l[(i, j)]).abs() < 1e-12);
            }
        }
        assert!((inc.logdet() - logdet_of_factor(l.as_ref())).abs() < 1e-12);
        inc.truncate(3);
        assert_eq!(inc.len(), 3);
        let (l3, _) = factor_with_jitter(a.as_ref().submatrix(0, 0, 3, 3), "t").unwrap();
        assert!((inc.logdet() - logdet_of_factor(l3.as_ref())).abs() < 1e-12);
    }

    #[test]
    fn push_rejects_non_pd_and_nan_without_changing_state() {
        let mut inc = IncrementalCholesky::with_capacity(2);
        inc.push(&[], 1.0).unwrap();
        // perfectly correlated duplicate with zero noise: pivot 0
        assert!(matches!(
            inc.push(&[1.0], 1.0),
            Err(GpError::NotPositiveDefinite { .. })
        ));
        assert!(matches!(
            inc.push(&[f64::NAN], 1.0),
            Err(GpError::NonFinite { .. })
        ));
        assert!(matches!(
            inc.push(&[0.5], -1.0),
            Err(GpError::NotPositiveDefinite { .. })
        ));
        assert_eq!(inc.len(), 1);
        assert!(inc.push(&[0.5], 1.0).is_ok());
    }

    #[test]
    fn jitter_rescues_semidefinite_and_rejects_indefinite() {
        // rank-1 PSD matrix: needs jitter
        let v = [1.0, 2.0, 3.0];
        let a = Mat::from_fn(3, 3, |i, j| v[i] * v[j]);
        let (_, jitter) = factor_with_jitter(a.as_ref(), "rank one").unwrap();
        assert!(jitter > 0.0);
        // indefinite: fails with a typed error naming the matrix
        let b = Mat::from_fn(2, 2, |i, j| if i == j { 1.0 } else { 3.0 });
        match factor_with_jitter(b.as_ref(), "indefinite test matrix") {
            Err(GpError::NotPositiveDefinite { what, .. }) => {
                assert!(what.contains("indefinite"))
            }
            other => panic!("expected NotPositiveDefinite, got {other:?}"),
        }
    }
}
