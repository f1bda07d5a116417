//! Scale factors from straight-line fits of output against rate.

/// Slope of the least-squares line through `(rate, output)`, `None` for fewer than two distinct
/// rates.
pub fn slope(points: impl Iterator<Item = (f64, f64)> + Clone) -> Option<f64> {
    let n = points.clone().count() as f64;
    if n < 2.0 {
        return None;
    }
    let mean_r = points.clone().map(|(r, _)| r).sum::<f64>() / n;
    let mean_y = points.clone().map(|(_, y)| y).sum::<f64>() / n;
    let srr: f64 = points.clone().map(|(r, _)| (r - mean_r).powi(2)).sum();
    let sry: f64 = points.map(|(r, y)| (r - mean_r) * (y - mean_y)).sum();
    (srr > 0.0).then(|| sry / srr)
}

/// `|K+ - K-| / mean(K+, K-)` in ppm from separate fits of the positive and negative rates.
pub fn asymmetry_ppm(points: &[(f64, f64)]) -> Option<f64> {
    let positive = slope(points.iter().copied().filter(|(r, _)| *r > 0.0))?;
    let negative = slope(points.iter().copied().filter(|(r, _)| *r < 0.0))?;
    let mean = 0.5 * (positive + negative);
    (mean != 0.0).then(|| ((positive - negative) / mean).abs() * 1e6)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symmetric_line_has_no_asymmetry() {
        let points: Vec<(f64, f64)> = (-5..=5)
            .map(|i| (i as f64, 1.02 * i as f64 + 0.3))
            .collect();
        assert!(asymmetry_ppm(&points).unwrap() < 1e-6);
    }

    #[test]
    fn different_slopes_by_sign_give_their_relative_difference() {
        let points: Vec<(f64, f64)> = (-5..=5)
            .map(|i| {
                let r = i as f64 * 10.0;
                (r, if r > 0.0 { 1.001 * r } else { 0.999 * r })
            })
            .collect();
        // |1.001 - 0.999| / 1.0 = 2000 ppm.
        assert!((asymmetry_ppm(&points).unwrap() - 2000.0).abs() < 1e-6);
    }

    #[test]
    fn one_rate_of_a_sign_gives_no_figure() {
        assert_eq!(asymmetry_ppm(&[(-1.0, -1.0), (1.0, 1.0), (2.0, 2.0)]), None);
    }
}
