use super::NoiseError;
use crate::calib::sample::Sample;

/// The most samples a static record may hold: 2^25 = 33,554,432 (9.3 h at 1 kHz, 93 h at
/// 100 Hz), 768 MiB of f64s for three axes, held once.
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

/// Collects a static record sample by sample, checking each row as it comes: every problem is
/// named by its line.
#[derive(Debug, Default)]
pub struct StaticRecordBuilder {
    axes: [Vec<f64>; 3],
    first_t_s: f64,
    last_t_s: f64,
    nominal_interval_s: f64,
}

impl StaticRecordBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds the sample read at `line`.
    pub fn push(&mut self, line: u64, sample: &Sample) -> Result<(), NoiseError> {
        let Some(t_s) = sample.t_s else {
            return Err(NoiseError::NoTime { line });
        };
        if sample.rate_dps != 0.0 {
            return Err(NoiseError::NotStatic {
                line,
                rate_dps: sample.rate_dps,
            });
        }
        let count = self.axes[0].len();
        if count == MAX_SAMPLES {
            return Err(NoiseError::TooLong {
                line: Some(line),
                max: MAX_SAMPLES,
            });
        }
        match count {
            0 => self.first_t_s = t_s,
            _ => {
                let interval = t_s - self.last_t_s;
                if !(interval > 0.0) {
                    return Err(NoiseError::NotIncreasing {
                        line,
                        t_s,
                        previous_t_s: self.last_t_s,
                    });
                }
                if count == 1 {
                    self.nominal_interval_s = interval;
                } else if (interval - self.nominal_interval_s).abs()
                    > INTERVAL_TOLERANCE * self.nominal_interval_s
                {
                    return Err(NoiseError::Irregular {
                        line,
                        interval_s: interval,
                        nominal_s: self.nominal_interval_s,
                        tolerance: INTERVAL_TOLERANCE,
                    });
                }
            }
        }
        self.last_t_s = t_s;
        for (axis, value) in self.axes.iter_mut().zip(sample.gyro) {
            axis.push(value);
        }
        Ok(())
    }

    /// The record, when it is long enough.
    pub fn finish(self) -> Result<StaticRecord, NoiseError> {
        let samples = self.axes[0].len();
        if samples < MIN_SAMPLES {
            return Err(NoiseError::TooShort {
                samples,
                min: MIN_SAMPLES,
            });
        }
        let tau0_s = (self.last_t_s - self.first_t_s) / (samples - 1) as f64;
        StaticRecord::from_rates(tau0_s, self.axes)
    }
}
