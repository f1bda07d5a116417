//! Optimal breakpoints by dynamic programming over the sorted points.
//!
//! A segmentation into `m` segments is a run of knot indices `0 = t0 < t1 < ... < tm = n-1`; the
//! segment between two knots holds the points `t(j-1)..=tj`, so neighbours share their knot point,
//! as the paper's ranges share their ends. With a line fitted to each segment, the total
//! chi-square is a sum of per-segment costs, and the best knots for every `m` follow from one
//! table: `best[m][q] = min over p of best[m-1][p] + cost(p, q)`.
//!
//! Knots may sit at any point while there are at most [`EXACT_CANDIDATES`] of them, which covers
//! every real session (a few hundred rates an axis), and the programme is then exact. Beyond
//! that the knots are thinned to [`THINNED_CANDIDATES`] evenly spaced candidates (the first and last point
//! always among them), and the cost of a segment is still the line through *all* its points:
//! with thousands of rates, neighbouring rates are a small fraction of a segment apart and the
//! best knot moves by less than the spacing of the candidates. Each layer costs
//! `O(candidates^2)` line fits from prefix sums, computed as needed: memory is one row per
//! layer, never a table of every pair.

use super::line_costs::LineCosts;
use crate::calib::budget::{Budget, OutOfBudget};

/// Most points for which every point is a knot candidate; with more, the candidates are
/// thinned to [`THINNED_CANDIDATES`].
pub const EXACT_CANDIDATES: usize = 512;
/// Knot candidates beyond [`EXACT_CANDIDATES`] points: a quarter of the table's cost per layer,
/// with candidates still closer than 0.4% of the range apart.
pub const THINNED_CANDIDATES: usize = 256;

pub struct Breakpoints<'a> {
    line_costs: &'a LineCosts,
    /// Point indices a knot may sit at, ascending; the first is 0 and the last `n - 1`.
    candidates: Vec<usize>,
    /// Smallest index step between two knots: segments of `min_points` points.
    min_gap: usize,
    /// Layer `m - 1` holds `best[m][q]` (over candidate positions) and the previous candidate
    /// position it came from.
    layers: Vec<(Vec<f64>, Vec<usize>)>,
}

impl<'a> Breakpoints<'a> {
    pub fn new(line_costs: &'a LineCosts, n: usize, min_points: usize) -> Self {
        let min_gap = min_points.max(2) - 1;
        let candidates = if n <= EXACT_CANDIDATES {
            (0..n).collect()
        } else {
            let last = (n - 1) as f64;
            let spacing = last / (THINNED_CANDIDATES - 1) as f64;
            let mut c: Vec<usize> = (0..THINNED_CANDIDATES)
                .map(|i| (i as f64 * spacing).round() as usize)
                .collect();
            c.dedup();
            c
        };
        Breakpoints {
            line_costs,
            candidates,
            min_gap,
            layers: Vec::new(),
        }
    }

    fn last(&self) -> usize {
        *self.candidates.last().expect("at least one point")
    }

    /// Most segments the points can hold.
    pub fn max_segments(&self) -> usize {
        self.last() / self.min_gap
    }

    /// The best knot indices with `m` segments (`m + 1` knots), extending the table as needed;
    /// `None` when `m` segments do not fit.
    pub fn knots(&mut self, m: usize, budget: &Budget) -> Result<Option<Vec<usize>>, OutOfBudget> {
        if m == 0 || m > self.max_segments() {
            return Ok(None);
        }
        while self.layers.len() < m {
            self.extend(budget)?;
        }
        let end = self.candidates.len() - 1;
        if !self.layers[m - 1].0[end].is_finite() {
            return Ok(None);
        }
        let mut knots = vec![self.candidates[end]];
        let mut q = end;
        for layer in (0..m).rev() {
            q = self.layers[layer].1[q];
            knots.push(self.candidates[q]);
        }
        knots.reverse();
        Ok(Some(knots))
    }

    fn extend(&mut self, budget: &Budget) -> Result<(), OutOfBudget> {
        let c = &self.candidates;
        let k = c.len();
        let mut best = vec![f64::INFINITY; k];
        let mut from = vec![0usize; k];
        match self.layers.last() {
            None => {
                for q in 1..k {
                    if c[q] >= self.min_gap {
                        best[q] = self.line_costs.cost(0, c[q]);
                    }
                }
            }
            Some((previous, _)) => {
                for q in 1..k {
                    budget.check()?;
                    let mut best_q = f64::INFINITY;
                    let mut from_q = 0;
                    for p in 0..q {
                        if c[p] + self.min_gap > c[q] {
                            break;
                        }
                        let reach = previous[p];
                        // The cost is the expensive part; a reach already above the best
                        // cannot win, as costs are never negative.
                        if !(reach < best_q) {
                            continue;
                        }
                        let candidate = reach + self.line_costs.cost(c[p], c[q]);
                        if candidate < best_q {
                            best_q = candidate;
                            from_q = p;
                        }
                    }
                    best[q] = best_q;
                    from[q] = from_q;
                }
            }
        }
        self.layers.push((best, from));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::Point;
    use super::*;

    fn brute_force(costs: &LineCosts, n: usize, m: usize, min_gap: usize) -> f64 {
        fn rec(costs: &LineCosts, start: usize, n: usize, m: usize, min_gap: usize) -> f64 {
            if m == 1 {
                return if n > start + min_gap {
                    costs.cost(start, n - 1)
                } else {
                    f64::INFINITY
                };
            }
            (start + min_gap..n)
                .map(|q| costs.cost(start, q) + rec(costs, q, n, m - 1, min_gap))
                .fold(f64::INFINITY, f64::min)
        }
        rec(costs, 0, n, m, min_gap)
    }

    #[test]
    fn dynamic_programming_finds_the_brute_force_optimum() {
        let points: Vec<Point> = (0..14)
            .map(|i| {
                let x = i as f64 * 10.0;
                let error = if i < 6 {
                    0.01 * x
                } else {
                    0.06 - 0.004 * (x - 60.0)
                } + 0.003 * ((i * 37 % 11) as f64 - 5.0);
                Point {
                    x,
                    error,
                    variance: 1e-5,
                    rate_dps: x - error,
                }
            })
            .collect();
        let costs = LineCosts::new(&points);
        let budget = Budget::unlimited();
        let mut dp = Breakpoints::new(&costs, points.len(), 3);
        for m in 1..=4 {
            let knots = dp.knots(m, &budget).unwrap().unwrap();
            let total: f64 = knots.windows(2).map(|w| costs.cost(w[0], w[1])).sum();
            let expected = brute_force(&costs, points.len(), m, 2);
            assert!(
                (total - expected).abs() <= 1e-9 * expected.max(1.0),
                "m={m}"
            );
            assert!(knots.windows(2).all(|w| w[1] - w[0] >= 2));
        }
        assert_eq!(dp.max_segments(), 6);
        assert!(dp.knots(7, &budget).unwrap().is_none());
    }
}
