use super::NoiseError;

/// The most samples a static record may hold: 2^25 = 33,554,432 (9.3 h at 1 kHz, 93 h at
/// 100 Hz): 768 MiB of f64s for three axes, held once, 1 GiB while the time stamps are checked.
pub const MAX_SAMPLES: usize = 1 << 25;

/// The fewest samples analysed: 32 give averaging times of 1 to 8 samples (4 octaves).
pub const MIN_SAMPLES: usize = 32;

/// How far each interval between consecutive time stamps may stray from the first one, as a
/// fraction of it: 5%. A logger that writes `t_s` with 5 decimals at 3 kHz is off by up to 3%
/// of the interval; a dropped sample doubles it (+100%), a repeated one makes it 0. Irregular
/// records are refused, never resampled.
pub const INTERVAL_TOLERANCE: f64 = 0.05;

/// A static record: the unit at rest, samples at one regular interval. The rates of each axis
/// in deg/s, in time order.
#[derive(Clone, Debug, PartialEq)]
pub struct StaticRecord {
    tau0_s: f64,
    axes: [Vec<f64>; 3],
}

impl StaticRecord {
    /// The sample interval: the span of the time stamps over the number of intervals.
    pub fn tau0_s(&self) -> f64 {
        self.tau0_s
    }

    pub fn samples(&self) -> usize {
        self.axes[0].len()
    }

    pub fn axis(&self, index: usize) -> &[f64] {
        &self.axes[index]
    }

    pub fn into_axes(self) -> [Vec<f64>; 3] {
        self.axes
    }

    /// A record of rates already known to be regular at `tau0_s` (the simulator's, tests').
    pub fn from_rates(tau0_s: f64, axes: [Vec<f64>; 3]) -> Result<StaticRecord, NoiseError> {
        let samples = axes[0].len();
        if !(tau0_s.is_finite() && tau0_s > 0.0) {
            return Err(NoiseError::Interval(tau0_s));
        }
        if axes.iter().any(|a| a.len() != samples) {
            return Err(NoiseError::AxisLengths);
        }
        if samples > MAX_SAMPLES {
            return Err(NoiseError::TooLong {
                line: None,
                max: MAX_SAMPLES,
            });
        }
        if samples < MIN_SAMPLES {
            return Err(NoiseError::TooShort {
                samples,
                min: MIN_SAMPLES,
            });
        }
        if let Some(bad) = axes.iter().flatten().find(|v| !v.is_finite()) {
            return Err(NoiseError::NotFinite(*bad));
        }
        Ok(StaticRecord { tau0_s, axes })
    }
}

/// The interval from `previous_t_s` to `t_s` (at `line`), checked: it increases, and strays
/// from `nominal` (the record's first interval, once known) by at most [`INTERVAL_TOLERANCE`].
fn check_interval(
    line: impl FnOnce() -> u64,
    t_s: f64,
    previous_t_s: f64,
    nominal: Option<f64>,
) -> Result<f64, NoiseError> {
    let interval = t_s - previous_t_s;
    if !(interval > 0.0) {
        return Err(NoiseError::NotIncreasing {
            line: line(),
            t_s,
            previous_t_s,
        });
    }
    if let Some(nominal_s) = nominal
        && (interval - nominal_s).abs() > INTERVAL_TOLERANCE * nominal_s
    {
        return Err(NoiseError::Irregular {
            line: line(),
            interval_s: interval,
            nominal_s,
            tolerance: INTERVAL_TOLERANCE,
        });
    }
    Ok(interval)
}

impl StaticRecord {
    /// A record from the columns of its rows, checked row by row in file order,
    /// naming the first bad row's line: `t_s` of every row (`None`: the input
    /// has no such column), the first row at a non-zero commanded rate, and each row's line.
    pub fn from_columns(
        t_s: Option<&[f64]>,
        gyro: [Vec<f64>; 3],
        first_moving: Option<(usize, f64)>,
        line_of: &dyn Fn(usize) -> u64,
    ) -> Result<StaticRecord, NoiseError> {
        let samples = gyro[0].len();
        let Some(t_s) = t_s else {
            return Err(match samples {
                0 => NoiseError::TooShort {
                    samples,
                    min: MIN_SAMPLES,
                },
                _ => NoiseError::NoTime { line: line_of(0) },
            });
        };
        // The first bad row of either kind is the one named.
        let moving_row = first_moving.map_or(samples, |(row, _)| row);
        let mut nominal = None;
        for row in 1..samples.min(moving_row) {
            let interval = check_interval(|| line_of(row), t_s[row], t_s[row - 1], nominal)?;
            nominal.get_or_insert(interval);
        }
        if let Some((row, rate_dps)) = first_moving {
            return Err(NoiseError::NotStatic {
                line: line_of(row),
                rate_dps,
            });
        }
        if samples < MIN_SAMPLES {
            return Err(NoiseError::TooShort {
                samples,
                min: MIN_SAMPLES,
            });
        }
        let tau0_s = (t_s[samples - 1] - t_s[0]) / (samples - 1) as f64;
        StaticRecord::from_rates(tau0_s, gyro)
    }
}
