//! Independent segments: one line per interval between knots, fitted to the points inside it
//! (both ends included, so neighbours share the step at their common end, as in the paper).

use super::Point;
use super::moments::Moments;
use crate::calib::segment::Segment;

/// The segments, or the index of an interval that holds fewer than two distinct points.
pub fn fit(points: &[Point], knots: &[f64]) -> Result<Vec<Segment>, usize> {
    let last = knots.len() - 2;
    (0..=last)
        .map(|j| {
            let lo = (j > 0).then_some(knots[j]);
            let hi = (j < last).then_some(knots[j + 1]);
            let inside: Vec<&Point> = points
                .iter()
                .filter(|p| lo.is_none_or(|lo| lo <= p.x) && hi.is_none_or(|hi| p.x <= hi))
                .collect();
            let (k, b) = weighted_line(&inside).ok_or(j)?;
            Ok(Segment { lo, hi, k, b })
        })
        .collect()
}

fn weighted_line(points: &[&Point]) -> Option<(f64, f64)> {
    if points.len() < 2 {
        return None;
    }
    let m = Moments::of(points.iter().copied());
    let k = m.slope()?;
    Some((k, m.my - k * m.mx))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_interval_gets_its_own_line_and_neighbours_share_the_end_step() {
        let points: Vec<Point> = (0..=8)
            .map(|i| {
                let x = i as f64 * 10.0;
                let error = if x <= 40.0 {
                    0.001 * x
                } else {
                    0.1 - 0.001 * x
                };
                Point {
                    x,
                    error,
                    variance: 1.0,
                    rate_dps: x - error,
                }
            })
            .collect();
        let segments = fit(&points, &[0.0, 40.0, 80.0]).unwrap();
        assert_eq!(segments.len(), 2);
        assert!((segments[0].k - 0.001).abs() < 1e-12 && segments[0].b.abs() < 1e-12);
        // The second interval includes the step at 40, which is off its line, so its fit is that
        // of the five steps 40..=80 and not the line 0.1 - 0.001 x.
        let shared: Vec<&Point> = points[4..].iter().collect();
        assert_eq!(weighted_line(&shared), Some((segments[1].k, segments[1].b)));
        assert!((segments[1].k + 0.001).abs() > 1e-4);
        assert_eq!(segments[0].hi, Some(40.0));
        assert_eq!(segments[1].lo, Some(40.0));
        assert_eq!((segments[0].lo, segments[1].hi), (None, None));
    }

    #[test]
    fn an_interval_with_one_step_is_reported() {
        let points: Vec<Point> = [0.0, 10.0, 20.0, 35.0]
            .map(|x| Point {
                x,
                error: 0.0,
                variance: 1.0,
                rate_dps: x,
            })
            .to_vec();
        assert_eq!(fit(&points, &[0.0, 20.0, 30.0, 40.0]), Err(1));
    }
}
