//! Confidence intervals of overlapping Allan deviations.
//!
//! Method: the Allan variance estimate is taken as `sigma^2 * chi^2(edf) / edf`, with the
//! equivalent degrees of freedom `edf` of the overlapping estimator from Howe, Allan and
//! Barnes' empirical formulas (NIST SP 1065, Riley 2008, Table 5; allantools' `edf_simple`),
//! for the power-law noise that dominates at that averaging time. Chosen over the N/m
//! approximation, which ignores the overlap (for white rate noise it overstates the edf 1.5x at
//! m = 1 and understates it 1.5x from m of a few on) and the noise type (for rate random walk it
//! overstates it 2x at the longest taus). Greenhall's algorithm (allantools' `edf_greenhall`)
//! needs the noise type as much; measured against it on 4097 phase points, these formulas agree
//! within 15% from m = 4 on for all three types, within 15-31% at m = 1
//! for white and random-walk FM, but not for flicker FM at m = 1 (0.87 against 3670): there
//! the formula is out of its range and gives the floor of 1 below, a wide interval. At m = 1 a
//! gyro's output is white-noise dominated, so that point is not read as flicker.
//!
//! In a gyro's terms (rate data): white rate noise (angle random walk) is white FM, alpha = 0;
//! bias instability is flicker FM, alpha = -1; rate random walk is random-walk FM, alpha = -2.

use statrs::distribution::{ChiSquared, ContinuousCDF};

/// The power-law noise that dominates an averaging time, by the exponent `alpha` of its
/// frequency-noise spectrum `S_y(f) ~ f^alpha`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseType {
    /// alpha = +2.
    WhitePm,
    /// alpha = +1.
    FlickerPm,
    /// alpha = 0: white rate noise, angle random walk.
    WhiteFm,
    /// alpha = -1: bias instability.
    FlickerFm,
    /// alpha = -2: rate random walk.
    RandomWalkFm,
}

/// The equivalent degrees of freedom of the overlapping Allan variance at averaging factor `m`
/// from `phase_points` phase points (samples + 1), NIST SP 1065 Table 5. Below 1 (only at the
/// last averaging times, where the formulas leave their range) it is taken as 1: a chi-squared
/// of fewer degrees than one estimate has would claim less than a single difference tells.
pub fn edf_simple(phase_points: usize, m: usize, noise: NoiseType) -> f64 {
    let n = phase_points as f64;
    let m_f = m as f64;
    let edf = match noise {
        NoiseType::WhitePm => (n + 1.0) * (n - 2.0 * m_f) / (2.0 * (n - m_f)),
        NoiseType::FlickerPm => {
            let a = (n - 1.0) / (2.0 * m_f);
            let b = (2.0 * m_f + 1.0) * (n - 1.0) / 4.0;
            (a.ln() * b.ln()).sqrt().exp()
        }
        NoiseType::WhiteFm => {
            (3.0 * (n - 1.0) / (2.0 * m_f) - 2.0 * (n - 2.0) / n) * (4.0 * m_f * m_f)
                / (4.0 * m_f * m_f + 5.0)
        }
        NoiseType::FlickerFm if m == 1 => 2.0 * (n - 2.0) / (2.3 * n - 4.9),
        NoiseType::FlickerFm => 5.0 * n * n / (4.0 * m_f * (n + 3.0 * m_f)),
        NoiseType::RandomWalkFm => {
            (n - 2.0) / (m_f * (n - 3.0).powi(2))
                * ((n - 1.0).powi(2) - 3.0 * m_f * (n - 1.0) + 4.0 * m_f * m_f)
        }
    };
    if edf.is_finite() && edf >= 1.0 {
        edf
    } else {
        1.0
    }
}

/// The two-sided interval at `confidence` of a deviation `dev` estimated with `edf` degrees of
/// freedom: `[dev sqrt(edf / chi2_{(1+c)/2}), dev sqrt(edf / chi2_{(1-c)/2})]`, as allantools'
/// `confidence_interval`. Chi-squared quantiles from statrs.
pub fn chi_squared_interval(dev: f64, edf: f64, confidence: f64) -> [f64; 2] {
    let chi2 = ChiSquared::new(edf).expect("edf_simple gives at least 1");
    let low_p = (1.0 - confidence) / 2.0;
    let high = chi2.inverse_cdf(1.0 - low_p);
    let low = chi2.inverse_cdf(low_p);
    [dev * (edf / high).sqrt(), dev * (edf / low).sqrt()]
}
