use serde::Serialize;

/// Which averaging times are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TauSpacing {
    /// `m` = 1, 2, 4, 8, ... samples.
    Octave,
    /// `k` points per octave (2 to 16): `m` = round(2^(i/k)), repeats dropped.
    PerOctave(u32),
}

/// One point of an Allan deviation plot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AdevPoint {
    /// Averaging time, s.
    pub tau_s: f64,
    /// Averaging factor: `tau_s` = `m` * tau0.
    pub m: usize,
    /// Overlapping Allan deviation, deg/s.
    pub adev_dps: f64,
    /// Its confidence interval `[low, high]`, deg/s (set by the noise fit).
    pub adev_ci: [f64; 2],
    /// The equivalent degrees of freedom the interval is computed with.
    pub edf: f64,
    /// The second differences averaged (`N + 1 - 2m` for `N` samples).
    pub terms: usize,
}

/// The averaging factors `m` for a record of `samples` samples: every `m` up to the largest that
/// leaves at least two second differences (`2m <= samples - 1`).
pub fn taus(samples: usize, spacing: TauSpacing) -> Vec<usize> {
    let max_m = samples.saturating_sub(1) / 2;
    let per_octave = match spacing {
        TauSpacing::Octave => 1,
        TauSpacing::PerOctave(k) => k.clamp(2, 16),
    };
    let mut ms: Vec<usize> = Vec::new();
    for i in 0.. {
        let m = 2f64.powf(f64::from(i) / f64::from(per_octave)).round() as usize;
        if m > max_m {
            break;
        }
        if ms.last() != Some(&m) {
            ms.push(m);
        }
    }
    ms
}

/// The overlapping Allan deviation of the rates `y` (deg/s, interval `tau0_s`) at each
/// averaging factor of `ms` (ascending, each at most `(y.len() - 1) / 2`), as allantools'
/// `oadev` defines it for frequency data: the phase `x` is the cumulative sum of the centred
/// rates (times tau0) with a leading 0, and
/// `sigma^2(m tau0) = sum_i (x[i+2m] - 2 x[i+m] + x[i])^2 / (2 (N + 1 - 2m) (m tau0)^2)`.
///
/// Precision: a million samples summed naively lose about 1e-10 of the phase; the rates are
/// centred on their mean (which leaves the second differences unchanged, since a constant rate
/// is a line in the phase) and summed with compensation (cascaded TwoSum), so the phase is the correctly
/// rounded sum to within an ulp or two. `y` becomes the phase in place: memory stays one f64
/// per sample. O(n) per averaging time.
pub fn overlapping_adev(mut y: Vec<f64>, tau0_s: f64, ms: &[usize]) -> Vec<AdevPoint> {
    let n = y.len();
    let mean = kahan_sum(&y) / n as f64;
    // y[j] becomes S[j + 1] = sum_{i <= j} (y[i] - mean); S[0] = 0 stays implicit. The sum is
    // cascaded (Neumaier's variant of Kahan's): each addition's rounding error, found exactly
    // by TwoSum, is summed on its own and added back in each output. Unlike Kahan's, the error
    // is not fed into the next addition, so the two running sums are independent chains of one
    // add each instead of Kahan's four-deep one (with the AVX2 second differences, 1 h at 1 kHz
    // went from 236-247 to 225 ms whole process: BENCHMARKS.md, "Noise").
    let (mut sum, mut error) = (0.0f64, 0.0f64);
    for value in y.iter_mut() {
        let term = *value - mean;
        let next = sum + term;
        let rounded_off = next - sum;
        error += (sum - (next - rounded_off)) + (term - rounded_off);
        sum = next;
        *value = sum + error;
    }
    let phase = &y;
    ms.iter()
        .filter(|&&m| m >= 1 && 2 * m < n)
        .map(|&m| {
            // The i = 0 term, whose S[0] is the implicit 0.
            let first = phase[2 * m - 1] - 2.0 * phase[m - 1];
            // The others: S[k + 2m] - 2 S[k + m] + S[k] for k = 1..=n-2m is
            // phase[k' + 2m] - 2 phase[k' + m] + phase[k'] with k' = k - 1.
            let squares = first * first + second_difference_squares(phase, m);
            let terms = n + 1 - 2 * m;
            let adev = (squares / (2.0 * terms as f64)).sqrt() / m as f64;
            AdevPoint {
                tau_s: m as f64 * tau0_s,
                m,
                adev_dps: adev,
                adev_ci: [f64::NAN; 2],
                edf: f64::NAN,
                terms,
            }
        })
        .collect()
}

/// `sum_k (p[k + 2m] - 2 p[k + m] + p[k])^2` over k = 0..n-2m, in four lanes so that the
/// compiler can keep them in one vector register: AVX2's where the CPU has it (the same
/// operations in the same order, so the same bits; no FMA, which would round differently).
fn second_difference_squares(p: &[f64], m: usize) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, the one feature the copy is compiled for.
        return unsafe { second_difference_squares_avx2(p, m) };
    }
    second_difference_squares_lanes(p, m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn second_difference_squares_avx2(p: &[f64], m: usize) -> f64 {
    second_difference_squares_lanes(p, m)
}

#[inline(always)]
fn second_difference_squares_lanes(p: &[f64], m: usize) -> f64 {
    let len = p.len() - 2 * m;
    let (a, b, c) = (&p[2 * m..], &p[m..m + len], &p[..len]);
    let mut lanes = [0.0f64; 4];
    let chunks = len / 4;
    for ((a, b), c) in a
        .chunks_exact(4)
        .zip(b.chunks_exact(4))
        .zip(c.chunks_exact(4))
    {
        for lane in 0..4 {
            let v = a[lane] - 2.0 * b[lane] + c[lane];
            lanes[lane] += v * v;
        }
    }
    let mut rest = 0.0;
    for k in chunks * 4..len {
        let v = a[k] - 2.0 * b[k] + c[k];
        rest += v * v;
    }
    (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + rest
}

fn kahan_sum(values: &[f64]) -> f64 {
    let (mut sum, mut carry) = (0.0f64, 0.0f64);
    for &value in values {
        let term = value - carry;
        let next = sum + term;
        carry = (next - sum) - term;
        sum = next;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_avx2_copy_gives_the_bits_of_the_portable_one() {
        let mut rng = crate::calib::simulator::rng::Xoshiro256StarStar::seed_from_u64(9);
        let p: Vec<f64> = (0..10_007).map(|_| rng.gaussian()).collect();
        for m in [1, 2, 3, 64, 1000, 5000] {
            assert_eq!(
                second_difference_squares(&p, m).to_bits(),
                second_difference_squares_lanes(&p, m).to_bits(),
                "m {m}"
            );
        }
    }
}
