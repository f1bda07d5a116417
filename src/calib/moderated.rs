//! Moderated step variances: each step's noise estimate borrows strength from the other steps of
//! its axis, as much as their agreement warrants (empirical Bayes, after Smyth 2004, "Linear
//! models and empirical Bayes methods for assessing differential expression in microarray
//! experiments", Section 6: the method behind limma's `squeezeVar`).
//!
//! Stage 2 weights a step by `1 / variance` of its mean. A step's own sample variance has
//! `d = n - 1` degrees of freedom: with 500 samples it is good to 6%, with 3 samples it is a
//! chi-square of 2 degrees of freedom, below a tenth of the truth one time in ten. Those steps got
//! tens of times their due weight, and the fit chased them (held out, 2-3x the error of pooled
//! weights at 3 samples a step; docs/stage2.md, "Steps with few samples").
//!
//! The model: the true variances `sigma_i^2` of an axis's steps are drawn from a scaled inverse
//! chi-square with `d0` degrees of freedom about `s0^2`; given `s_i^2` on `d_i`, the posterior mean
//! is `(d0 s0^2 + d_i s_i^2) / (d0 + d_i)`. `d0` and `s0^2` are estimated from the spread of
//! `log s_i^2` beyond what chi-square noise explains: where the steps agree (white noise of one
//! size, the usual case) the estimate of `d0` is infinite; where they truly differ (quantised
//! outputs, whose spread depends on where a mean sits between two codes) it is small and each
//! step keeps mostly its own. `d0` is then bounded by [`MAX_PRIOR_DEGREES_OF_FREEDOM`], so that
//! the prior weighs like a few samples: decisive for a step of 3, a few percent for one of 500.

/// The most degrees of freedom the prior may carry: a prior worth at most 10 samples of a step.
/// That tames the steps of 2-10 samples whose own variance is a chi-square of few degrees of
/// freedom (measured: at 3 samples a step, 0.36x the stage-2 error against the device's truth),
/// while a default session's steps (99-499 degrees of freedom) keep 91-98% of their own
/// estimate: over the 96 axes of the device classes every figure moved by at most 0.001. A
/// prior of 50 or unbounded (the estimate itself, infinite for white noise of one size) flips
/// marginal selections there (the `paper` class, device seeds 1-4, held-out median 1.129 ->
/// 1.150 and 1.162), docs/stage2.md, "Steps with few samples".
pub const MAX_PRIOR_DEGREES_OF_FREEDOM: f64 = 10.0;

/// An axis's prior for its steps' variances: `d0` degrees of freedom about `s0^2`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prior {
    /// Prior degrees of freedom: the estimate, at most [`MAX_PRIOR_DEGREES_OF_FREEDOM`] (the
    /// estimate is infinite where the steps' variances differ no more than chi-square noise
    /// makes them).
    pub degrees_of_freedom: f64,
    pub variance: f64,
}

impl Prior {
    /// The prior estimated from the variances `s_i^2` of an axis's steps and their degrees of
    /// freedom `d_i`. Steps with a zero variance (all their samples equal: a stuck or noise-free
    /// output) or fewer than 1 degree of freedom say nothing about the spread of `log s^2`
    /// and are left out of it; `None` when fewer than two steps remain.
    pub fn estimate(steps: impl Iterator<Item = (f64, f64)>) -> Option<Prior> {
        // e_i = log s_i^2 - E[log chi2_d / d]: an unbiased estimate of log sigma_i^2.
        let mut e = Vec::new();
        let mut excess_sum = 0.0;
        for (variance, dof) in steps {
            if variance > 0.0 && variance.is_finite() && dof >= 1.0 {
                e.push(variance.ln() - digamma(dof / 2.0) + (dof / 2.0).ln());
                excess_sum += trigamma(dof / 2.0);
            }
        }
        let g = e.len();
        if g < 2 {
            return None;
        }
        let mean = e.iter().sum::<f64>() / g as f64;
        let spread = e.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (g - 1) as f64;
        // What the spread of the e_i has beyond the chi-square noise of each: the variance of
        // log sigma^2 under the prior, which is trigamma(d0 / 2).
        let prior_spread = spread - excess_sum / g as f64;
        // The centre `s0^2` is the estimate's own (the mean of log sigma^2 under a prior of
        // `d0` degrees of freedom); only the weight it gets is bounded.
        let (d0, variance) = if prior_spread > 0.0 {
            let d0 = 2.0 * trigamma_inverse(prior_spread);
            (d0, (mean + digamma(d0 / 2.0) - (d0 / 2.0).ln()).exp())
        } else {
            (f64::INFINITY, mean.exp())
        };
        Some(Prior {
            degrees_of_freedom: d0.min(MAX_PRIOR_DEGREES_OF_FREEDOM),
            variance,
        })
    }

    /// The moderated variance of a step whose own variance is `variance` on `dof` degrees of
    /// freedom.
    pub fn posterior(&self, variance: f64, dof: f64) -> f64 {
        (self.degrees_of_freedom * self.variance + dof * variance) / (self.degrees_of_freedom + dof)
    }
}

/// The digamma function `psi(x) = d/dx ln Gamma(x)`, for `x > 0`: the recurrence
/// `psi(x) = psi(x + 1) - 1/x` up to `x >= 12`, then the asymptotic series (error below 1e-13 there).
fn digamma(mut x: f64) -> f64 {
    let mut shift = 0.0;
    while x < 12.0 {
        shift -= 1.0 / x;
        x += 1.0;
    }
    let r = 1.0 / (x * x);
    shift + x.ln()
        - 0.5 / x
        - r * (1.0 / 12.0 - r * (1.0 / 120.0 - r * (1.0 / 252.0 - r * (1.0 / 240.0 - r / 132.0))))
}

/// The trigamma function `psi'(x)`, for `x > 0`: the recurrence `psi'(x) = psi'(x + 1) + 1/x^2`
/// up to `x >= 12`, then the asymptotic series (error below 1e-13 there).
fn trigamma(mut x: f64) -> f64 {
    let mut shift = 0.0;
    while x < 12.0 {
        shift += 1.0 / (x * x);
        x += 1.0;
    }
    let r = 1.0 / (x * x);
    shift
        + 1.0 / x
        + r / 2.0
        + r / x * (1.0 / 6.0 - r * (1.0 / 30.0 - r * (1.0 / 42.0 - r * (1.0 / 30.0))))
}

/// The `x > 0` with `trigamma(x) = y`, for `y > 0`: Newton's method on `1 / trigamma`, which is
/// nearly linear (Smyth 2004, limma's `trigammaInverse`).
fn trigamma_inverse(y: f64) -> f64 {
    if y > 1e7 {
        return 1.0 / y.sqrt();
    }
    if y < 1e-6 {
        return 1.0 / y;
    }
    let mut x = 0.5 + 1.0 / y;
    for _ in 0..50 {
        let t = trigamma(x);
        let step = t * (1.0 - t / y) / tetragamma(x);
        x += step;
        if -step / x < 1e-10 {
            break;
        }
    }
    x
}

/// `psi''(x)`, for Newton's step in [`trigamma_inverse`].
fn tetragamma(mut x: f64) -> f64 {
    let mut shift = 0.0;
    while x < 12.0 {
        shift -= 2.0 / (x * x * x);
        x += 1.0;
    }
    let r = 1.0 / (x * x);
    shift - r - r / x - r * r * (0.5 - r * (1.0 / 6.0 - r * (1.0 / 6.0 - r * (3.0 / 10.0))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_special_functions_match_known_values() {
        // psi(1) = -gamma, psi(1/2) = -gamma - 2 ln 2, psi'(1) = pi^2/6, psi'(1/2) = pi^2/2,
        // psi''(1) = -2 zeta(3).
        let gamma = 0.577_215_664_901_532_9;
        let pi2 = std::f64::consts::PI.powi(2);
        assert!((digamma(1.0) + gamma).abs() < 1e-12);
        assert!((digamma(0.5) + gamma + 2.0 * 2f64.ln()).abs() < 1e-12);
        assert!((trigamma(1.0) - pi2 / 6.0).abs() < 1e-12);
        assert!((trigamma(0.5) - pi2 / 2.0).abs() < 1e-12);
        assert!((tetragamma(1.0) + 2.0 * 1.202_056_903_159_594_3).abs() < 1e-11);
        for x in [0.01, 0.3, 1.0, 2.5, 7.0, 40.0, 1e3, 1e5] {
            let y = trigamma(x);
            assert!((trigamma_inverse(y) - x).abs() < 1e-8 * x, "{x}");
        }
    }

    /// Variances of `steps` steps of `n` samples of unit-variance normal noise (the
    /// simulator's Gaussian stream `stream`), scaled by `scale(i)`.
    fn sample_variances(
        stream: u64,
        steps: usize,
        n: usize,
        scale: impl Fn(usize) -> f64,
    ) -> Vec<(f64, f64)> {
        let mut rng = crate::calib::simulator::rng::Xoshiro256StarStar::for_stream(stream, 1);
        (0..steps)
            .map(|i| {
                let xs: Vec<f64> = (0..n).map(|_| rng.gaussian() * scale(i).sqrt()).collect();
                let mean = xs.iter().sum::<f64>() / n as f64;
                let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
                (var, (n - 1) as f64)
            })
            .collect()
    }

    #[test]
    fn steps_of_one_noise_of_three_samples_each_get_weights_near_the_pooled_one() {
        // 61 steps of 3 samples, 20 sessions: each step's own variance is chi2(2)/2 of the
        // truth, so the largest of a session is 75 to 9,400 times its smallest. Moderated, the
        // prior carries 10 degrees of freedom against a step's 2 in most sessions (an infinite
        // estimate, bounded), so a step's variance is at least 10/12 and at most about
        // (10 + 2 * 9) / 12 of the prior's: a spread of about 3; in the others one very small
        // variance (the heavy left tail of log chi2(2)) makes d0 3-10, and the spread stays
        // below 10.
        let mut pooled = Vec::new();
        for stream in 1..=20 {
            let steps = sample_variances(stream, 61, 3, |_| 1.0);
            let prior = Prior::estimate(steps.iter().copied()).unwrap();
            let moderated: Vec<f64> = steps.iter().map(|&(v, d)| prior.posterior(v, d)).collect();
            let spread = moderated.iter().copied().fold(0.0, f64::max)
                / moderated.iter().copied().fold(f64::INFINITY, f64::min);
            assert!(spread < 10.0, "stream {stream}: {prior:?}, spread {spread}");
            pooled.push(prior.variance);
        }
        // A fully pooled estimate has 122 degrees of freedom, 1 +- 0.13; the median of 20 is
        // within +-0.05 of its centre, and the partly pooled sessions pull it down a little.
        pooled.sort_by(f64::total_cmp);
        let median = (pooled[9] + pooled[10]) / 2.0;
        assert!((0.8..1.25).contains(&median), "{pooled:?}");
    }

    #[test]
    fn steps_of_truly_different_noise_keep_most_of_their_own() {
        // Half the steps at variance 1, half at 100, 500 samples each: each estimate is good to
        // 6%, the true spread of log sigma^2 is (ln 100 / 2)^2 = 5.3, so d0 is about 0.4 and a
        // step's own 499 degrees of freedom dominate: within 1% of its own value.
        let steps = sample_variances(7, 60, 500, |i| if i % 2 == 0 { 1.0 } else { 100.0 });
        let prior = Prior::estimate(steps.iter().copied()).unwrap();
        assert!(prior.degrees_of_freedom < 5.0, "{prior:?}");
        for (variance, dof) in steps {
            let moderated = prior.posterior(variance, dof);
            assert!(
                (moderated / variance - 1.0).abs() < 0.01,
                "{variance} -> {moderated}"
            );
        }
    }

    #[test]
    fn zero_variances_are_left_out_of_the_estimate_and_then_moderated() {
        let mut steps = sample_variances(7, 20, 50, |_| 4.0);
        steps.extend([(0.0, 49.0); 3]);
        let prior = Prior::estimate(steps.iter().copied()).unwrap();
        assert!(
            prior.variance.is_finite() && prior.variance > 0.0,
            "{prior:?}"
        );
        assert!(prior.posterior(0.0, 49.0) > 0.0);
        assert_eq!(Prior::estimate([(0.0, 9.0), (1.0, 9.0)].into_iter()), None);
        assert_eq!(Prior::estimate(std::iter::empty()), None);
    }
}
