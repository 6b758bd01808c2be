//! A small L-BFGS minimiser with box bounds (projected two-loop direction on the free variables,
//! projected backtracking Armijo line search). Used by `fit.rs` in log-parameter space; owns no
//! GP knowledge. An objective may fail at a point (returns `None`): that point counts as +inf.
//! The gradient is asked for only at accepted points, so rejected line-search trials are cheap.

/// A function to minimise: `value` at a point (remembering it), then optionally `gradient`
/// at the last point whose value succeeded.
pub(crate) trait Objective {
    fn value(&mut self, x: &[f64]) -> Option<f64>;
    fn gradient(&mut self) -> Option<Vec<f64>>;
}

/// Adapts a closure returning value and gradient together.
pub(crate) struct FnObjective<F> {
    f: F,
    last_gradient: Option<Vec<f64>>,
}

impl<F: FnMut(&[f64]) -> Option<(f64, Vec<f64>)>> FnObjective<F> {
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) fn new(f: F) -> Self {
        Self {
            f,
            last_gradient: None,
        }
    }
}

impl<F: FnMut(&[f64]) -> Option<(f64, Vec<f64>)>> Objective for FnObjective<F> {
    fn value(&mut self, x: &[f64]) -> Option<f64> {
        let (v, g) = (self.f)(x)?;
        self.last_gradient = Some(g);
        Some(v)
    }

    fn gradient(&mut self) -> Option<Vec<f64>> {
        self.last_gradient.take()
    }
}

/// Settings of one minimisation.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LbfgsOptions {
    pub max_iterations: usize,
    /// Number of (s, y) pairs kept.
    pub memory: usize,
    /// Stop when the projected gradient's largest entry is below this.
    pub gtol: f64,
    /// Stop when the decrease of f is below `ftol * max(|f|, 1)`.
    pub ftol: f64,
    /// Largest change of any coordinate in one step.
    pub max_step: f64,
}

impl Default for LbfgsOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            memory: 10,
            gtol: 1e-6,
            ftol: 1e-10,
            max_step: 2.0,
        }
    }
}

/// Result of a minimisation: the best point, its value, iterations and evaluations spent.
#[derive(Clone, Debug)]
pub(crate) struct LbfgsOutcome {
    pub x: Vec<f64>,
    pub f: f64,
    pub iterations: usize,
    pub evaluations: usize,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn project(x: &mut [f64], lo: &[f64], hi: &[f64]) {
    for ((v, l), h) in x.iter_mut().zip(lo).zip(hi) {
        *v = v.clamp(*l, *h);
    }
}

/// Minimises `f` (value and gradient) over the box [lo, hi] from `x0` (projected into the box).
/// Returns `None` only if `f` fails at the starting point.
pub(crate) fn minimize(
    f: &mut impl Objective,
    x0: &[f64],
    lo: &[f64],
    hi: &[f64],
    opts: &LbfgsOptions,
) -> Option<LbfgsOutcome> {
    let n = x0.len();
    let mut x = x0.to_vec();
    project(&mut x, lo, hi);
    let mut fx = f.value(&x)?;
    let mut g = f.gradient()?;
    let mut evaluations = 1;
    let mut s_hist: Vec<Vec<f64>> = Vec::new();
    let mut y_hist: Vec<Vec<f64>> = Vec::new();
    let mut iterations = 0;

    while iterations < opts.max_iterations {
        // variables at a bound with the gradient pushing outwards are held fixed
        let free: Vec<bool> = (0..n)
            .map(|i| !((x[i] <= lo[i] && g[i] > 0.0) || (x[i] >= hi[i] && g[i] < 0.0)))
            .collect();
        let pg: Vec<f64> = (0..n).map(|i| if free[i] { g[i] } else { 0.0 }).collect();
        if pg.iter().all(|v| v.abs() < opts.gtol) {
            break;
        }
        iterations += 1;

        // two-loop recursion on the free subspace
        let mask =
            |v: &[f64]| -> Vec<f64> { (0..n).map(|i| if free[i] { v[i] } else { 0.0 }).collect() };
        let mut q = pg.clone();
        let k = s_hist.len();
        let mut alphas = vec![0.0; k];
        let mut rhos = vec![0.0; k];
        for j in (0..k).rev() {
            let (s, y) = (mask(&s_hist[j]), mask(&y_hist[j]));
            let sy = dot(&s, &y);
            rhos[j] = if sy > 0.0 { 1.0 / sy } else { 0.0 };
            alphas[j] = rhos[j] * dot(&s, &q);
            for i in 0..n {
                q[i] -= alphas[j] * y[i];
            }
        }
        let gamma = match (s_hist.last(), y_hist.last()) {
            (Some(s), Some(y)) => {
                let (s, y) = (mask(s), mask(y));
                let yy = dot(&y, &y);
                if yy > 0.0 && dot(&s, &y) > 0.0 {
                    dot(&s, &y) / yy
                } else {
                    1.0
                }
            }
            _ => 1.0,
        };
        for v in &mut q {
            *v *= gamma;
        }
        for j in 0..k {
            let (s, y) = (mask(&s_hist[j]), mask(&y_hist[j]));
            let beta = rhos[j] * dot(&y, &q);
            for i in 0..n {
                q[i] += s[i] * (alphas[j] - beta);
            }
        }
        let mut d: Vec<f64> = q.iter().map(|v| -v).collect();
        if dot(&d, &pg) >= 0.0 || d.iter().any(|v| !v.is_finite()) {
            // not a descent direction: restart from steepest descent
            s_hist.clear();
            y_hist.clear();
            d = pg.iter().map(|v| -v).collect();
        }
        let dmax = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut t = if s_hist.is_empty() {
            (opts.max_step.min(1.0) / dmax).min(1.0)
        } else {
            1.0f64.min(opts.max_step / dmax)
        };

        // projected backtracking line search (Armijo on the projected step)
        let mut accepted = None;
        for _ in 0..40 {
            let mut xt: Vec<f64> = (0..n).map(|i| x[i] + t * d[i]).collect();
            project(&mut xt, lo, hi);
            let step: Vec<f64> = (0..n).map(|i| xt[i] - x[i]).collect();
            if step.iter().all(|v| v.abs() < 1e-14) {
                break;
            }
            evaluations += 1;
            if let Some(ft) = f.value(&xt)
                && ft <= fx + 1e-4 * dot(&g, &step)
                && let Some(gt) = f.gradient()
            {
                accepted = Some((xt, ft, gt, step));
                break;
            }
            t *= 0.5;
        }
        let Some((xt, ft, gt, step)) = accepted else {
            break; // no progress possible along this direction
        };
        let yv: Vec<f64> = (0..n).map(|i| gt[i] - g[i]).collect();
        if dot(&step, &yv) > 1e-12 * dot(&step, &step).sqrt() * dot(&yv, &yv).sqrt() {
            s_hist.push(step);
            y_hist.push(yv);
            if s_hist.len() > opts.memory {
                s_hist.remove(0);
                y_hist.remove(0);
            }
        }
        let decrease = fx - ft;
        x = xt;
        fx = ft;
        g = gt;
        if decrease <= opts.ftol * fx.abs().max(1.0) {
            break;
        }
    }
    Some(LbfgsOutcome {
        x,
        f: fx,
        iterations,
        evaluations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64]) -> Option<(f64, Vec<f64>)> {
        let (a, b) = (x[0], x[1]);
        let f = (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2);
        let g = vec![
            -2.0 * (1.0 - a) - 400.0 * a * (b - a * a),
            200.0 * (b - a * a),
        ];
        Some((f, g))
    }

    #[test]
    fn finds_rosenbrock_minimum() {
        let opts = LbfgsOptions {
            max_iterations: 500,
            ..Default::default()
        };
        let out = minimize(
            &mut FnObjective::new(rosenbrock),
            &[-1.2, 1.0],
            &[-5.0, -5.0],
            &[5.0, 5.0],
            &opts,
        )
        .unwrap();
        assert!(
            (out.x[0] - 1.0).abs() < 1e-4 && (out.x[1] - 1.0).abs() < 1e-4,
            "{out:?}"
        );
    }

    #[test]
    fn respects_bounds_and_stops_at_the_active_one() {
        // minimum at (1, 1) is outside the box; the constrained minimum is (0.5, 0.25)
        let opts = LbfgsOptions::default();
        let out = minimize(
            &mut FnObjective::new(rosenbrock),
            &[0.0, 0.0],
            &[-2.0, -2.0],
            &[0.5, 2.0],
            &opts,
        )
        .unwrap();
        assert!(out.x[0] <= 0.5);
        assert!(
            (out.x[0] - 0.5).abs() < 1e-6 && (out.x[1] - 0.25).abs() < 1e-4,
            "{out:?}"
        );
    }

    #[test]
    fn failing_regions_are_avoided_and_failing_start_is_none() {
        let f = |x: &[f64]| -> Option<(f64, Vec<f64>)> {
            if x[0] > 2.0 {
                None
            } else {
                Some(((x[0] - 3.0).powi(2), vec![2.0 * (x[0] - 3.0)]))
            }
        };
        let opts = LbfgsOptions::default();
        let out = minimize(&mut FnObjective::new(f), &[0.0], &[-10.0], &[10.0], &opts).unwrap();
        assert!(out.x[0] <= 2.0 && out.x[0] > 1.5, "{out:?}");
        assert!(minimize(&mut FnObjective::new(f), &[5.0], &[-10.0], &[10.0], &opts).is_none());
    }
}
