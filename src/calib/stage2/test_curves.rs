//! What the stage-2 tests share: a seeded Gaussian source and a known piecewise-linear curve.

/// A small Gaussian source for the tests (the simulator has the real one).
pub(super) struct Normal(pub(super) u64);

impl Normal {
    pub(super) fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    pub(super) fn sample(&mut self) -> f64 {
        let (u, v) = (1.0 - self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

pub(super) const KNOTS: [f64; 6] = [-300.0, -150.0, -40.0, 60.0, 200.0, 300.0];
pub(super) const VALUES: [f64; 6] = [-0.45, -0.10, -0.12, 0.10, 0.20, 0.45];

/// A piecewise-linear error curve of five segments with weak kinks, through `VALUES` at `KNOTS`.
pub(super) fn curve(x: f64) -> f64 {
    let j = KNOTS[1..KNOTS.len() - 1].partition_point(|&k| k < x);
    let t = (x - KNOTS[j]) / (KNOTS[j + 1] - KNOTS[j]);
    VALUES[j] * (1.0 - t) + VALUES[j + 1] * t
}
