//! The weighted moments of a set of points (weight 1/variance of a step mean): the one place
//! the weighted least-squares line through them is worked out.

use super::Point;

/// Sum of weights, weighted means of `x` and `error`, and the centred weighted sums.
pub struct Moments {
    pub sw: f64,
    pub mx: f64,
    pub my: f64,
    pub sxx: f64,
    pub sxy: f64,
}

impl Moments {
    pub fn of<'a>(points: impl Iterator<Item = &'a Point> + Clone) -> Self {
        let sw: f64 = points.clone().map(|p| p.weight()).sum();
        let mx = points.clone().map(|p| p.weight() * p.x).sum::<f64>() / sw;
        let my = points.clone().map(|p| p.weight() * p.error).sum::<f64>() / sw;
        let sxx: f64 = points
            .clone()
            .map(|p| p.weight() * (p.x - mx).powi(2))
            .sum();
        let sxy: f64 = points
            .map(|p| p.weight() * (p.x - mx) * (p.error - my))
            .sum();
        Moments {
            sw,
            mx,
            my,
            sxx,
            sxy,
        }
    }

    /// The line's slope `k` (it passes through `(mx, my)`); `None` when the points do not
    /// determine one.
    pub fn slope(&self) -> Option<f64> {
        (self.sw > 0.0 && self.sxx > 0.0).then(|| self.sxy / self.sxx)
    }
}
