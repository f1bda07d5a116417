//! Optimal breakpoints by dynamic programming over the sorted points.
//!
//! A segmentation into `m` segments is a run of knot indices `0 = t0 < t1 < ... < tm = n-1`; the
//! segment between two knots holds the points `t(j-1)..=tj`, so neighbours share their knot point,
//! as the paper's ranges share their ends. With a line fitted to each segment, the total
//! chi-square is a sum of per-segment costs, and the best knots for every `m` follow from one
//! table: `best[m][q] = min over p of best[m-1][p] + cost(p, q)`.

use super::line_costs::LineCosts;
use crate::calib::budget::{Budget, OutOfBudget};

pub struct Breakpoints {
    n: usize,
    /// Smallest index step between two knots: segments of `min_points` points.
    min_gap: usize,
    costs: Vec<f64>,
    /// Layer `m - 1` holds `best[m][q]` and the previous knot it came from.
    layers: Vec<(Vec<f64>, Vec<usize>)>,
}

impl Breakpoints {
    pub fn new(
        line_costs: &LineCosts,
        n: usize,
        min_points: usize,
        budget: &Budget,
    ) -> Result<Self, OutOfBudget> {
        let min_gap = min_points.max(2) - 1;
        let mut costs = vec![f64::INFINITY; n * n];
        for p in 0..n {
            budget.check()?;
            for q in (p + min_gap)..n {
                costs[p * n + q] = line_costs.cost(p, q);
            }
        }
        Ok(Breakpoints {
            n,
            min_gap,
            costs,
            layers: Vec::new(),
        })
    }

    /// Most segments the points can hold.
    pub fn max_segments(&self) -> usize {
        self.n.saturating_sub(1) / self.min_gap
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
        let last = self.n - 1;
        if !self.layers[m - 1].0[last].is_finite() {
            return Ok(None);
        }
        let mut knots = vec![last];
        let mut q = last;
        for layer in (0..m).rev() {
            q = self.layers[layer].1[q];
            knots.push(q);
        }
        knots.reverse();
        Ok(Some(knots))
    }

    fn extend(&mut self, budget: &Budget) -> Result<(), OutOfBudget> {
        let n = self.n;
        let mut best = vec![f64::INFINITY; n];
        let mut from = vec![0usize; n];
        match self.layers.last() {
            None => {
                best[self.min_gap..n].copy_from_slice(&self.costs[self.min_gap..n]);
            }
            Some((previous, _)) => {
                for q in 0..n {
                    budget.check()?;
                    let last_start = q.saturating_sub(self.min_gap - 1);
                    for (p, reach) in previous[..last_start].iter().enumerate() {
                        let candidate = reach + self.costs[p * n + q];
                        if candidate < best[q] {
                            best[q] = candidate;
                            from[q] = p;
                        }
                    }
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
        let mut dp = Breakpoints::new(&costs, points.len(), 3, &budget).unwrap();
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
