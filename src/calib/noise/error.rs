/// Why a static record cannot be analysed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NoiseError {
    #[error("line {line}: no `t_s`: a static record needs the time stamp of every sample")]
    NoTime { line: u64 },
    #[error("line {line}: commanded rate {rate_dps} deg/s: a static record is at rate 0")]
    NotStatic { line: u64, rate_dps: f64 },
    #[error("line {line}: time stamp {t_s} s does not increase (previous {previous_t_s} s)")]
    NotIncreasing {
        line: u64,
        t_s: f64,
        previous_t_s: f64,
    },
    #[error(
        "line {line}: irregular time stamps: interval {interval_s} s where the record's is {nominal_s} s (tolerance {}%); irregular records are refused, not resampled",
        tolerance * 100.0
    )]
    Irregular {
        line: u64,
        interval_s: f64,
        nominal_s: f64,
        tolerance: f64,
    },
    #[error("{}more than {max} samples: a static record is at most {max} samples", line.map_or(String::new(), |l| format!("line {l}: ")))]
    TooLong { line: Option<u64>, max: usize },
    #[error("the record is too short: {samples} sample(s), at least {min} required")]
    TooShort { samples: usize, min: usize },
    #[error("sample interval {0} s: must be a positive number of seconds")]
    Interval(f64),
    #[error("the axes of the record have different lengths")]
    AxisLengths,
    #[error("rate {0}: not a finite number")]
    NotFinite(f64),
    #[error("confidence level {0}: must lie strictly between 0 and 1")]
    Confidence(f64),
}
