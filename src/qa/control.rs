//! Shewhart control charts for individual values, the Western Electric rules, and a drift test
//! of one station's recent devices against the other stations' devices. Pure arithmetic, no I/O.
//!
//! - Centre line and limits come from a baseline (the first points of the series): the mean, and
//!   sigma estimated from the mean moving range, `MR / d2` with `d2 = 1.128` for ranges of two
//!   points (the usual individuals chart). A moving-range sigma is not inflated by a slow drift
//!   inside the baseline, as the sample standard deviation would be.
//! - Western Electric rules, each judged on the points up to and including the flagged one:
//!   1. one point beyond 3 sigma;
//!   2. two of three consecutive points beyond 2 sigma on the same side;
//!   3. four of five consecutive points beyond 1 sigma on the same side;
//!   4. eight consecutive points on the same side of the centre line.
//! - Drift: the median of the station's last `window` points against the median of the other
//!   stations' points of the same model, in standard errors (from their median absolute
//!   deviation). A station is drifting when `|z|` exceeds [`DRIFT_Z`]: a rate table whose
//!   encoder is off shifts every device it calibrates, while a steady station's recent median
//!   stays within the standard error of the fleet's, even when another station drifts.

use serde::Serialize;

/// `d2` for moving ranges of two consecutive points.
const D2: f64 = 1.128;

/// `|z|` above which a station's recent mean is called drifting. With independent normal
/// points the chance of a steady station crossing it is about 6e-5 per check.
pub const DRIFT_Z: f64 = 4.0;

/// Fewest points a baseline, a recent window or the other stations need for a verdict.
pub const MIN_POINTS: usize = 5;

/// Centre line and control limits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct ControlLimits {
    pub mean: f64,
    /// Sigma of one point, from the baseline's mean moving range.
    pub sigma: f64,
    /// Upper control limit, `mean + 3 sigma`.
    pub ucl: f64,
    /// Lower control limit, `mean - 3 sigma`.
    pub lcl: f64,
    /// Points the limits were computed from.
    pub baseline_points: usize,
}

/// A Western Electric rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    /// One point beyond 3 sigma.
    Beyond3Sigma,
    /// Two of three consecutive points beyond 2 sigma on one side.
    TwoOfThreeBeyond2Sigma,
    /// Four of five consecutive points beyond 1 sigma on one side.
    FourOfFiveBeyond1Sigma,
    /// Eight consecutive points on one side of the centre line.
    EightOnOneSide,
}

/// The limits of a baseline; `None` with fewer than [`MIN_POINTS`] finite values.
pub fn limits(baseline: &[f64]) -> Option<ControlLimits> {
    let values: Vec<f64> = baseline.iter().copied().filter(|v| v.is_finite()).collect();
    if values.len() < MIN_POINTS {
        return None;
    }
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let ranges: Vec<f64> = values.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    let mean_range = ranges.iter().sum::<f64>() / ranges.len() as f64;
    let sigma = mean_range / D2;
    Some(ControlLimits {
        mean,
        sigma,
        ucl: mean + 3.0 * sigma,
        lcl: mean - 3.0 * sigma,
        baseline_points: values.len(),
    })
}

/// The point's distance from the centre line in sigmas (signed); with a zero sigma any
/// difference is infinitely far.
fn zone(value: f64, l: &ControlLimits) -> f64 {
    let d = value - l.mean;
    if l.sigma > 0.0 {
        d / l.sigma
    } else if d == 0.0 {
        0.0
    } else {
        d.signum() * f64::INFINITY
    }
}

/// The rules each point breaks (empty for most), in the order of `values`.
pub fn western_electric(values: &[f64], l: &ControlLimits) -> Vec<Vec<Rule>> {
    let z: Vec<f64> = values.iter().map(|&v| zone(v, l)).collect();
    // `count` of the last `of` points (ending at i) beyond `k` sigma on the side of `side`.
    let beyond = |i: usize, of: usize, k: f64, side: f64| {
        z[i + 1 - of..=i].iter().filter(|&&x| x * side > k).count()
    };
    (0..z.len())
        .map(|i| {
            let mut broken = Vec::new();
            if z[i].abs() > 3.0 {
                broken.push(Rule::Beyond3Sigma);
            }
            let side = z[i].signum();
            // Rules 2 and 3 flag a point that is itself beyond the zone (else it belongs to no
            // run of outlying points on its side).
            if i >= 2 && z[i] * side > 2.0 && beyond(i, 3, 2.0, side) >= 2 {
                broken.push(Rule::TwoOfThreeBeyond2Sigma);
            }
            if i >= 4 && z[i] * side > 1.0 && beyond(i, 5, 1.0, side) >= 4 {
                broken.push(Rule::FourOfFiveBeyond1Sigma);
            }
            if i >= 7 && z[i] != 0.0 && beyond(i, 8, 0.0, side) == 8 {
                broken.push(Rule::EightOnOneSide);
            }
            broken
        })
        .collect()
}

/// A station's recent points against the other stations'.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Drift {
    pub recent_points: usize,
    pub recent_median: f64,
    pub others_points: usize,
    pub others_median: f64,
    /// Spread of one point among the other stations': `1.4826 * MAD`.
    pub others_sigma: f64,
    /// `(recent_median - others_median) / (others_sigma * sqrt(pi/2) * sqrt(1/n_r + 1/n_o))`.
    pub z: f64,
    /// `|z| > DRIFT_Z`.
    pub drifting: bool,
}

fn median(sorted: &[f64]) -> f64 {
    let n = sorted.len();
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
    }
}

fn sorted_finite(values: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v
}

/// The drift of `recent` from `others`, by medians: `others` may hold another station that
/// drifts (a third of its points far off moves a mean by a third of the offset, a median only
/// by a fraction of the spread), so the reference and its spread are the median and the median
/// absolute deviation. The standard error of a median is `sqrt(pi/2)` times that of a mean.
/// `None` when either has fewer than [`MIN_POINTS`] finite values.
pub fn drift(recent: &[f64], others: &[f64]) -> Option<Drift> {
    let recent = sorted_finite(recent);
    let others = sorted_finite(others);
    if recent.len() < MIN_POINTS || others.len() < MIN_POINTS {
        return None;
    }
    let mr = median(&recent);
    let mo = median(&others);
    let deviations = sorted_finite(&others.iter().map(|v| (v - mo).abs()).collect::<Vec<_>>());
    let sigma = 1.4826 * median(&deviations);
    let se = sigma
        * std::f64::consts::FRAC_PI_2.sqrt()
        * (1.0 / recent.len() as f64 + 1.0 / others.len() as f64).sqrt();
    let d = mr - mo;
    let z = if se > 0.0 {
        d / se
    } else if d == 0.0 {
        0.0
    } else {
        d.signum() * f64::INFINITY
    };
    Some(Drift {
        recent_points: recent.len(),
        recent_median: mr,
        others_points: others.len(),
        others_median: mo,
        others_sigma: sigma,
        z,
        drifting: z.abs() > DRIFT_Z,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic standard normal values (Box-Muller on a small LCG): reproducible noise
    /// without a dependency.
    fn normals(seed: u64, n: usize) -> Vec<f64> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut uniform = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                let (u, v) = (uniform(), uniform());
                (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
            })
            .collect()
    }

    #[test]
    fn limits_are_mean_and_moving_range_sigma() {
        let l = limits(&[1.0, 3.0, 1.0, 3.0, 1.0]).unwrap();
        assert_eq!(l.mean, 1.8);
        // Every moving range is 2: sigma = 2 / 1.128.
        assert!((l.sigma - 2.0 / 1.128).abs() < 1e-12);
        assert!((l.ucl - (1.8 + 6.0 / 1.128)).abs() < 1e-12);
        assert_eq!(limits(&[1.0, 2.0, 3.0, 4.0]), None);
        assert_eq!(limits(&[1.0, f64::NAN, 2.0, 3.0, 4.0]), None);
    }

    #[test]
    fn moving_range_sigma_estimates_the_noise() {
        // 2000 normal points of sigma 1: the moving-range estimate has a relative standard
        // error of about 0.83/sqrt(2000) = 1.9%; 8% is over four of those.
        let l = limits(&normals(7, 2000)).unwrap();
        assert!((l.sigma - 1.0).abs() < 0.08, "{}", l.sigma);
        assert!(l.mean.abs() < 0.1, "{}", l.mean);
    }

    #[test]
    fn each_rule_flags_its_pattern() {
        let l = ControlLimits {
            mean: 0.0,
            sigma: 1.0,
            ucl: 3.0,
            lcl: -3.0,
            baseline_points: 20,
        };
        let rules = western_electric(&[0.1, -0.2, 3.5, 0.0], &l);
        assert_eq!(rules[2], vec![Rule::Beyond3Sigma]);
        assert!(rules[0].is_empty() && rules[3].is_empty());

        let rules = western_electric(&[0.0, 2.5, 0.3, 2.2], &l);
        assert_eq!(rules[3], vec![Rule::TwoOfThreeBeyond2Sigma]);
        assert!(rules[1].is_empty());
        // Two beyond 2 sigma but on opposite sides: no rule.
        let rules = western_electric(&[0.0, 2.5, 0.3, -2.2], &l);
        assert!(rules[3].is_empty());

        let rules = western_electric(&[0.0, 1.5, 1.2, 0.2, 1.1, 1.3], &l);
        assert_eq!(rules[5], vec![Rule::FourOfFiveBeyond1Sigma]);

        let mut run = vec![-0.5];
        run.extend([0.2; 8]);
        let rules = western_electric(&run, &l);
        assert_eq!(rules[8], vec![Rule::EightOnOneSide]);
        assert!(rules[7].is_empty());
    }

    #[test]
    fn a_zero_sigma_flags_any_difference() {
        let l = limits(&[2.0; 6]).unwrap();
        assert_eq!(l.sigma, 0.0);
        let rules = western_electric(&[2.0, 2.0 + 1e-9], &l);
        assert!(rules[0].is_empty());
        assert_eq!(rules[1], vec![Rule::Beyond3Sigma]);
    }

    /// Scale factors of a fleet: nominal 1.0, device-to-device and fit spread 2e-5 (what the
    /// simulator's paper device gives over seeds); a drifting station's last 30 devices are
    /// 0.1% high, 50 sigma of one device and 270 standard errors of the mean of 30.
    #[test]
    fn a_station_off_by_a_tenth_of_a_percent_drifts_and_a_steady_one_does_not() {
        let spread = 2e-5;
        let fleet = |seed, n| -> Vec<f64> {
            normals(seed, n)
                .into_iter()
                .map(|e| 1.0 + spread * e)
                .collect()
        };
        let others = fleet(1, 200);
        let steady = fleet(2, 30);
        let drifting: Vec<f64> = fleet(3, 30).into_iter().map(|v| v * 1.001).collect();
        let d = drift(&drifting, &others).unwrap();
        assert!(d.drifting && d.z > 100.0, "{d:?}");
        let s = drift(&steady, &others).unwrap();
        assert!(!s.drifting, "{s:?}");
        // The steady station judged against a fleet holding the drifting one (30 of 230
        // points 50 sigma off): the median moves by about 0.17 sigma, far from 4 standard
        // errors (0.23 sigma each).
        let mut with_drifting = others.clone();
        with_drifting.extend(&drifting);
        let s = drift(&steady, &with_drifting).unwrap();
        assert!(!s.drifting && s.z.abs() < 2.0, "{s:?}");
        // Fewer than MIN_POINTS recent points: no verdict.
        assert_eq!(drift(&steady[..4], &others), None);
    }

    #[test]
    fn steady_stations_rarely_cross_the_drift_threshold() {
        // 500 steady stations of 30 points against 200 others: at |z| > 4 the expected number
        // of false alarms is 500 * 6e-5 = 0.03 (the MAD's own error fattens the tails a little;
        // one alarm would still be within the order of that).
        let others: Vec<f64> = normals(11, 200);
        let alarms = (0..500)
            .filter(|seed| drift(&normals(1000 + seed, 30), &others).unwrap().drifting)
            .count();
        assert!(alarms <= 1, "{alarms}");
    }
}
