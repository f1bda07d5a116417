//! L1 trend filtering of order 1: the piecewise-linear curve `f` (a value at every step, linear
//! between steps) that minimises
//!
//! ```text
//!     1/2 sum w_i (y_i - f_i)^2  +  lambda sum_i |slope change of f at step i|
//! ```
//!
//! over the sorted steps. The slope change at an interior step is `(f[i+1] - f[i]) / h[i] -
//! (f[i] - f[i-1]) / h[i-1]` with `h` the spacing, so uneven spacing is accounted for. The L1
//! penalty puts knots only where the data pay for them and shrinks the kinks it keeps rather than
//! selecting them all or none, which is what weak kinks at a coarse spacing need.
//!
//! Solved through its dual, a box-constrained quadratic programme in the kinks' multipliers
//! `nu` (`|nu_i| <= lambda`) whose matrix `D W^-1 D^T` is pentadiagonal: a primal-dual
//! interior-point method (Kim, Koh, Boyd and Gorinevsky, "l1 trend filtering", SIAM Review 2009)
//! with one banded factorisation per iteration, so each iteration is `O(n)` and the number of
//! iterations is capped ([`MAX_ITERATIONS`]) whatever the input. The primal curve is `f = y -
//! W^-1 D^T nu`.

/// Most interior-point iterations per solve (typically 15-30 reach the tolerance).
pub const MAX_ITERATIONS: usize = 60;
/// Most backtracking steps of one line search.
const MAX_LINE_SEARCH: usize = 30;
/// Duality gap at which a solve stops, in units of the objective (half a chi-square): far below
/// the one unit of chi-square that separates models of different quality.
const GAP_TOLERANCE: f64 = 1e-6;
const ALPHA: f64 = 0.01;
const BETA: f64 = 0.5;
const MU: f64 = 2.0;

/// The problem's fixed parts: the second-difference operator over the steps' spacing and the
/// dual matrix `D W^-1 D^T`, in banded form.
pub struct Problem {
    /// `D` row `i` (interior step `i + 1`): coefficients at steps `i, i+1, i+2`.
    d: Vec<[f64; 3]>,
    /// `D W^-1 D^T`: diagonal, first and second off-diagonals.
    a0: Vec<f64>,
    a1: Vec<f64>,
    a2: Vec<f64>,
    /// `D y`.
    dy: Vec<f64>,
    inverse_weight: Vec<f64>,
    y: Vec<f64>,
}

/// A solve at one `lambda`.
pub struct Solution {
    /// The curve at every step.
    pub values: Vec<f64>,
    /// The slope change at each interior step (`D f`).
    pub kinks: Vec<f64>,
    /// The dual variables, `|nu_i| <= lambda`; `|nu_i| = lambda` where a knot is kept.
    pub nu: Vec<f64>,
    /// Interior-point iterations taken and the duality gap reached (an upper bound on the
    /// objective's distance from the optimum); the tests assert convergence with them.
    #[allow(dead_code)]
    pub iterations: usize,
    #[allow(dead_code)]
    pub gap: f64,
}

impl Problem {
    /// `x` strictly increasing, `w > 0`, at least three steps.
    pub fn new(x: &[f64], y: &[f64], w: &[f64]) -> Self {
        let n = x.len();
        debug_assert!(n >= 3 && y.len() == n && w.len() == n);
        // x in units of the range, so that D's entries are of order n whatever the units.
        let range = x[n - 1] - x[0];
        let inverse_h: Vec<f64> = x.windows(2).map(|p| range / (p[1] - p[0])).collect();
        let d: Vec<[f64; 3]> = (0..n - 2)
            .map(|i| {
                let (a, c) = (inverse_h[i], inverse_h[i + 1]);
                [a, -(a + c), c]
            })
            .collect();
        let inverse_weight: Vec<f64> = w.iter().map(|w| 1.0 / w).collect();
        let m = n - 2;
        let (mut a0, mut a1, mut a2) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        for i in 0..m {
            // Row i touches steps i..i+2; row i+1 steps i+1..i+3; row i+2 steps i+2..i+4.
            a0[i] = (0..3)
                .map(|k| d[i][k] * d[i][k] * inverse_weight[i + k])
                .sum();
            if i + 1 < m {
                a1[i] = d[i][1] * d[i + 1][0] * inverse_weight[i + 1]
                    + d[i][2] * d[i + 1][1] * inverse_weight[i + 2];
            }
            if i + 2 < m {
                a2[i] = d[i][2] * d[i + 2][0] * inverse_weight[i + 2];
            }
        }
        let dy = (0..m)
            .map(|i| (0..3).map(|k| d[i][k] * y[i + k]).sum())
            .collect();
        Problem {
            d,
            a0,
            a1,
            a2,
            dy,
            inverse_weight,
            y: y.to_vec(),
        }
    }

    fn kinks_len(&self) -> usize {
        self.a0.len()
    }

    /// `(D W^-1 D^T) v`.
    fn apply(&self, v: &[f64], out: &mut [f64]) {
        let m = v.len();
        for i in 0..m {
            let mut s = self.a0[i] * v[i];
            if i + 1 < m {
                s += self.a1[i] * v[i + 1];
            }
            if i + 2 < m {
                s += self.a2[i] * v[i + 2];
            }
            if i >= 1 {
                s += self.a1[i - 1] * v[i - 1];
            }
            if i >= 2 {
                s += self.a2[i - 2] * v[i - 2];
            }
            out[i] = s;
        }
    }

    /// The smallest `lambda` (per unit of `scale`) at which the solution is the weighted
    /// least-squares line: the largest multiplier of the line's dual, `D^T nu = W (y - line)`.
    /// That system is solved by forward recursion over its columns (a double cumulative sum of
    /// the weighted residuals), which stays accurate where `D W^-1 D^T` is too ill-conditioned to
    /// factorise (its condition grows as `n^4`). `None` when the line is not determined.
    pub fn lambda_max(&self, scale: &[f64]) -> Option<f64> {
        let n = self.y.len();
        let m = self.kinks_len();
        // The weighted least-squares line, in the scaled x of the rows of D (any affine x will
        // do: only its residuals enter).
        let mut u = vec![0.0; n];
        for i in 0..m {
            u[i + 1] = u[i] + 1.0 / self.d[i][0];
        }
        u[n - 1] = u[n - 2] + 1.0 / self.d[m - 1][2];
        let sw: f64 = self.inverse_weight.iter().map(|v| 1.0 / v).sum();
        let mean = |f: &dyn Fn(usize) -> f64| {
            (0..n).map(|i| f(i) / self.inverse_weight[i]).sum::<f64>() / sw
        };
        let (mu, my) = (mean(&|i| u[i]), mean(&|i| self.y[i]));
        let suu = mean(&|i| (u[i] - mu).powi(2));
        if !(suu > 0.0) {
            return None;
        }
        let k = mean(&|i| (u[i] - mu) * (self.y[i] - my)) / suu;
        let g: Vec<f64> = (0..n)
            .map(|i| (self.y[i] - my - k * (u[i] - mu)) / self.inverse_weight[i])
            .collect();
        // Column j of D^T nu: D[j][0] nu_j + D[j-1][1] nu_(j-1) + D[j-2][2] nu_(j-2) = g_j.
        let mut nu = vec![0.0; m];
        for j in 0..m {
            let mut rest = g[j];
            if j >= 1 {
                rest -= self.d[j - 1][1] * nu[j - 1];
            }
            if j >= 2 {
                rest -= self.d[j - 2][2] * nu[j - 2];
            }
            nu[j] = rest / self.d[j][0];
        }
        let largest = nu
            .iter()
            .zip(scale)
            .fold(0.0, |acc: f64, (v, c)| acc.max(v.abs() / c));
        largest.is_finite().then_some(largest)
    }

    /// The noise's standard deviation of each step's raw slope change, `sqrt(diag(D W^-1 D^T))`.
    pub fn kink_noise(&self) -> Vec<f64> {
        self.a0.iter().map(|a| a.sqrt()).collect()
    }

    /// The curve for the multipliers `nu`: `f = y - W^-1 D^T nu`.
    fn primal(&self, nu: &[f64]) -> Vec<f64> {
        let mut f = self.y.clone();
        for (i, (row, v)) in self.d.iter().zip(nu).enumerate() {
            for k in 0..3 {
                f[i + k] -= self.inverse_weight[i + k] * row[k] * v;
            }
        }
        f
    }

    /// Solves at `lambda > 0`, starting from `warm` multipliers when given (pulled strictly
    /// inside the box).
    pub fn solve(&self, lambda0: f64, scale: &[f64], warm: Option<&[f64]>) -> Solution {
        let m = self.kinks_len();
        let bound: Vec<f64> = scale.iter().map(|c| lambda0 * c).collect();
        let mut nu: Vec<f64> = match warm {
            Some(w) => w
                .iter()
                .zip(&bound)
                .map(|(v, b)| v.clamp(-0.9 * b, 0.9 * b))
                .collect(),
            None => vec![0.0; m],
        };
        let mut mu1 = vec![1.0; m];
        let mut mu2 = vec![1.0; m];
        let mut t = 1e-10;
        let mut step = f64::INFINITY;
        let mut a_nu = vec![0.0; m];
        let mut gap = f64::INFINITY;
        let mut iterations = 0;
        let (mut rhs, mut diag, mut dmu1, mut dmu2) =
            (vec![0.0; m], vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        let (mut new_nu, mut new_mu1, mut new_mu2, mut new_a_nu) =
            (vec![0.0; m], vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        let mut best_primal = f64::INFINITY;
        while iterations < MAX_ITERATIONS {
            self.apply(&nu, &mut a_nu);
            let quadratic: f64 = nu.iter().zip(&a_nu).map(|(a, b)| a * b).sum();
            let linear: f64 = nu.iter().zip(&self.dy).map(|(a, b)| a * b).sum();
            let l1: f64 = (0..m)
                .map(|i| bound[i] * (self.dy[i] - a_nu[i]).abs())
                .sum();
            best_primal = best_primal.min(0.5 * quadratic + l1);
            let dual = -0.5 * quadratic + linear;
            gap = best_primal - dual;
            if !gap.is_finite() || gap <= GAP_TOLERANCE * (1.0 + dual.abs()) {
                break;
            }
            iterations += 1;
            if step >= 0.2 {
                t = (2.0 * m as f64 * MU / gap).max(1.2 * t);
            }
            let inverse_t = 1.0 / t;
            for i in 0..m {
                let lambda = bound[i];
                let f1 = nu[i] - lambda;
                let f2 = -nu[i] - lambda;
                diag[i] = -(mu1[i] / f1 + mu2[i] / f2);
                rhs[i] = -a_nu[i] + self.dy[i] + inverse_t / f1 - inverse_t / f2;
            }
            let Some(dnu) = solve_banded(&self.a0, &self.a1, &self.a2, &diag, &rhs) else {
                break;
            };
            step = 1.0;
            for i in 0..m {
                let lambda = bound[i];
                let f1 = nu[i] - lambda;
                let f2 = -nu[i] - lambda;
                dmu1[i] = -(mu1[i] + (inverse_t + dnu[i] * mu1[i]) / f1);
                dmu2[i] = -(mu2[i] + (inverse_t - dnu[i] * mu2[i]) / f2);
                if dmu1[i] < 0.0 {
                    step = step.min(-0.99 * mu1[i] / dmu1[i]);
                }
                if dmu2[i] < 0.0 {
                    step = step.min(-0.99 * mu2[i] / dmu2[i]);
                }
            }
            let residual = |nu: &[f64], mu1: &[f64], mu2: &[f64], a_nu: &[f64]| -> f64 {
                (0..m)
                    .map(|i| {
                        let lambda = bound[i];
                        let dual = a_nu[i] - self.dy[i] + mu1[i] - mu2[i];
                        let c1 = -mu1[i] * (nu[i] - lambda) - inverse_t;
                        let c2 = -mu2[i] * (-nu[i] - lambda) - inverse_t;
                        dual * dual + c1 * c1 + c2 * c2
                    })
                    .sum::<f64>()
                    .sqrt()
            };
            let before = residual(&nu, &mu1, &mu2, &a_nu);
            let mut accepted = false;
            for _ in 0..MAX_LINE_SEARCH {
                for i in 0..m {
                    new_nu[i] = nu[i] + step * dnu[i];
                    new_mu1[i] = mu1[i] + step * dmu1[i];
                    new_mu2[i] = mu2[i] + step * dmu2[i];
                }
                let inside = new_nu.iter().zip(&bound).all(|(v, b)| v.abs() < *b);
                if inside {
                    self.apply(&new_nu, &mut new_a_nu);
                    if residual(&new_nu, &new_mu1, &new_mu2, &new_a_nu)
                        <= (1.0 - ALPHA * step) * before
                    {
                        accepted = true;
                        break;
                    }
                }
                step *= BETA;
            }
            if !accepted {
                break;
            }
            std::mem::swap(&mut nu, &mut new_nu);
            std::mem::swap(&mut mu1, &mut new_mu1);
            std::mem::swap(&mut mu2, &mut new_mu2);
        }
        let values = self.primal(&nu);
        let kinks = (0..m)
            .map(|i| (0..3).map(|k| self.d[i][k] * values[i + k]).sum())
            .collect();
        Solution {
            values,
            kinks,
            nu,
            iterations,
            gap,
        }
    }
}

/// Solves `(A + diag(extra)) v = rhs` for the symmetric pentadiagonal `A` (diagonal `a0`,
/// off-diagonals `a1`, `a2`) by `LDL^T`; `None` when a pivot is not clearly positive.
fn solve_banded(
    a0: &[f64],
    a1: &[f64],
    a2: &[f64],
    extra: &[f64],
    rhs: &[f64],
) -> Option<Vec<f64>> {
    let m = a0.len();
    // L has unit diagonal and two sub-diagonals l1, l2.
    let mut d = vec![0.0; m];
    let mut l1 = vec![0.0; m];
    let mut l2 = vec![0.0; m];
    let scale = a0.iter().zip(extra).map(|(a, e)| a + e).fold(0.0, f64::max);
    let tolerance = 1e-14 * scale;
    for i in 0..m {
        // Entries of row i left of the diagonal: A[i][i-2] = a2[i-2], A[i][i-1] = a1[i-1].
        let mut pivot = a0[i] + extra[i];
        if i >= 2 {
            l2[i] = a2[i - 2] / d[i - 2];
        }
        if i >= 1 {
            let mut s = a1[i - 1];
            if i >= 2 {
                s -= l2[i] * d[i - 2] * l1[i - 1];
            }
            l1[i] = s / d[i - 1];
        }
        if i >= 1 {
            pivot -= l1[i] * l1[i] * d[i - 1];
        }
        if i >= 2 {
            pivot -= l2[i] * l2[i] * d[i - 2];
        }
        if !(pivot > tolerance) {
            return None;
        }
        d[i] = pivot;
    }
    let mut v = rhs.to_vec();
    for i in 0..m {
        if i >= 1 {
            v[i] -= l1[i] * v[i - 1];
        }
        if i >= 2 {
            v[i] -= l2[i] * v[i - 2];
        }
    }
    for i in 0..m {
        v[i] /= d[i];
    }
    for i in (0..m).rev() {
        if i + 1 < m {
            v[i] -= l1[i + 1] * v[i + 1];
        }
        if i + 2 < m {
            v[i] -= l2[i + 2] * v[i + 2];
        }
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steps every 10 deg/s over +-300 with `error(x)` and a fixed pseudo-random noise pattern.
    fn problem(error: impl Fn(f64) -> f64, sigma: f64, weight: f64) -> Problem {
        let x: Vec<f64> = (-30..=30).map(|i| i as f64 * 10.0).collect();
        let y: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(i, &x)| error(x) + sigma * (((i * 7919) % 101) as f64 / 50.0 - 1.0))
            .collect();
        Problem::new(&x, &y, &vec![weight; x.len()])
    }

    #[test]
    fn the_solver_converges_well_inside_its_iteration_cap() {
        let p = problem(|x| 0.001 * x.abs(), 0.0045, 1.0 / 0.0045f64.powi(2));
        let lambda_max = p.lambda_max(&[1.0; 59]).unwrap();
        for k in 1..=36 {
            let s = p.solve(lambda_max * 10f64.powf(-k as f64 / 6.0), &[1.0; 59], None);
            assert!(s.iterations < MAX_ITERATIONS, "{k}: {}", s.iterations);
            assert!(s.gap.is_finite() && s.gap >= -1e-9, "{k}: {}", s.gap);
        }
    }

    #[test]
    fn adversarial_inputs_stop_within_the_cap_with_a_finite_curve() {
        // Constant errors, weights of 1e30 (a variance of 1e-30), a huge jump, and steps
        // almost on top of each other: each solve ends, at the cap at worst, finite.
        let cases = [
            problem(|_| 0.25, 0.0, 1.0),
            problem(|x| 0.001 * x, 0.0045, 1e30),
            problem(|x| if x > 0.0 { 1e6 } else { 0.0 }, 0.0, 1.0),
            Problem::new(
                &[0.0, 1e-9, 2e-9, 1.0, 2.0],
                &[0.0, 1.0, -1.0, 0.0, 3.0],
                &[1.0, 1e12, 1e-12, 1.0, 1.0],
            ),
        ];
        for (c, p) in cases.iter().enumerate() {
            let m = p.kinks_len();
            let scale = vec![1.0; m];
            let lambda = p.lambda_max(&scale).filter(|l| *l > 0.0).unwrap_or(1.0);
            for factor in [0.5, 1e-3, 1e-6] {
                let s = p.solve(lambda * factor, &scale, None);
                assert!(s.iterations <= MAX_ITERATIONS);
                assert!(s.values.iter().all(|v| v.is_finite()), "case {c}");
            }
        }
    }

    #[test]
    fn lambda_max_matches_the_unconstrained_dual_and_leaves_the_line() {
        let p = problem(
            |x| 0.001 * x.abs() + 1e-6 * x * x,
            0.0045,
            1.0 / 0.0045f64.powi(2),
        );
        let m = p.kinks_len();
        let scale = vec![1.0; m];
        let nu = solve_banded(&p.a0, &p.a1, &p.a2, &vec![0.0; m], &p.dy).unwrap();
        let direct = nu.iter().fold(0.0, |a: f64, v| a.max(v.abs()));
        let lambda_max = p.lambda_max(&scale).unwrap();
        assert!(
            (lambda_max - direct).abs() < 1e-6 * direct,
            "{lambda_max} vs {direct}"
        );
        // Just above it every kink is zero to the solver's tolerance (against the kinks of a
        // lightly penalised curve); well below, some are kept.
        let largest = |l: f64| {
            p.solve(l, &scale, None)
                .kinks
                .iter()
                .fold(0.0, |a: f64, k| a.max(k.abs()))
        };
        let reference = largest(0.01 * lambda_max);
        assert!(largest(1.01 * lambda_max) < 1e-3 * reference);
        assert!(largest(0.5 * lambda_max) > 1e-2 * reference);
    }

    #[test]
    fn the_banded_solve_matches_a_dense_one() {
        let m = 9;
        let a0: Vec<f64> = (0..m).map(|i| 6.0 + i as f64).collect();
        let a1: Vec<f64> = (0..m).map(|i| -2.0 + 0.1 * i as f64).collect();
        let a2: Vec<f64> = (0..m).map(|i| 0.5 - 0.05 * i as f64).collect();
        let extra: Vec<f64> = (0..m).map(|i| 0.3 * (i % 3) as f64).collect();
        let rhs: Vec<f64> = (0..m).map(|i| (i as f64 * 1.7).sin()).collect();
        let dense = nalgebra::DMatrix::from_fn(m, m, |r, c| match r.abs_diff(c) {
            0 => a0[r] + extra[r],
            1 => a1[r.min(c)],
            2 => a2[r.min(c)],
            _ => 0.0,
        });
        let expected = dense
            .lu()
            .solve(&nalgebra::DVector::from_vec(rhs.clone()))
            .unwrap();
        let v = solve_banded(&a0, &a1, &a2, &extra, &rhs).unwrap();
        for (a, b) in v.iter().zip(expected.iter()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }
}
