//! The domain values a use case takes, each parsed once at the edge (HTTP, CLI) and trusted
//! after: a [`Serial`], a [`Label`], an [`IdempotencyKey`], the [`FitParams`] of a fit, a
//! [`QaTime`] bound of a query.

use super::error::ServiceError;
use crate::calib::settings::{FitSettings, Joins, Segmentation};
use crate::ingest::IngestOptions;
use serde::{Deserialize, Serialize};
use std::sync::LazyLock;

/// The longest serial number accepted.
pub const SERIAL_MAX_LEN: usize = 64;

/// The rule of a serial number, as the API spec states it and as [`Serial::parse`] applies it:
/// 1 to 64 of `A-Z a-z 0-9 - _ .`, not starting with `.`.
pub const SERIAL_PATTERN: &str = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$";

static SERIAL_RULE: LazyLock<regex::Regex> =
    LazyLock::new(|| regex::Regex::new(SERIAL_PATTERN).expect("SERIAL_PATTERN is a regex"));

/// A device serial number ([`SERIAL_PATTERN`]).
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Serial(String);

impl Serial {
    /// The serial number `s`, or which part of the rule it breaks.
    pub fn parse(s: &str) -> Result<Self, String> {
        if SERIAL_RULE.is_match(s) {
            return Ok(Serial(s.to_string()));
        }
        Err(serial_rule_broken(s))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Says which part of [`SERIAL_PATTERN`] `s` breaks.
fn serial_rule_broken(s: &str) -> String {
    if s.is_empty() {
        return "serial number is empty; it needs 1 to 64 characters".into();
    }
    if s.len() > SERIAL_MAX_LEN {
        return format!(
            "serial number is {} bytes long; at most {SERIAL_MAX_LEN} are allowed",
            s.len()
        );
    }
    if s.starts_with('.') {
        return "serial number must not start with '.'".into();
    }
    match s
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        Some(c) => format!(
            "serial number contains {c:?}; only A-Z, a-z, 0-9, '-', '_' and '.' are allowed"
        ),
        None => format!("serial number does not match {SERIAL_PATTERN}"),
    }
}

impl std::fmt::Display for Serial {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for Serial {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        Serial::parse(&s)
    }
}

impl From<Serial> for String {
    fn from(s: Serial) -> String {
        s.0
    }
}

impl std::str::FromStr for Serial {
    type Err = ServiceError;
    fn from_str(s: &str) -> Result<Self, ServiceError> {
        Serial::parse(s).map_err(ServiceError::Invalid)
    }
}

mod label;

pub use label::normalise as normalise_label;
pub use label::{
    CLOSEST_SHOWN, LABEL_MAX_CHARS, LABEL_RULE, Label, LookAlike, clash_with, closest,
    label_pattern, quoted_list,
};

/// The longest idempotency key, bytes.
pub const IDEMPOTENCY_KEY_MAX_LEN: usize = 200;

/// A caller's idempotency key: 1 to 200 visible ASCII characters (surrounding blanks trimmed).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IdempotencyKey(String);

impl IdempotencyKey {
    pub fn parse(raw: &str) -> Result<Self, ServiceError> {
        let key = raw.trim();
        if key.is_empty()
            || raw.len() > IDEMPOTENCY_KEY_MAX_LEN
            || !key.bytes().all(|b| b == b'\t' || (0x20..0x7f).contains(&b))
        {
            return Err(ServiceError::Invalid(
                "Idempotency-Key must be 1 to 200 visible ASCII characters".into(),
            ));
        }
        Ok(IdempotencyKey(key.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// The fit options as a caller gives them, each optional (the defaults fill in).
#[derive(Clone, Debug, Default)]
pub struct FitRequest {
    pub linear_range_dps: Option<f64>,
    pub segmentation: Segmentation,
    pub joins: Option<Joins>,
    pub min_samples: Option<u64>,
    pub max_segments: Option<usize>,
    pub min_steps_per_segment: Option<usize>,
}

/// The checked options of one fit: how the session is read and how it is fitted.
#[derive(Clone, Debug)]
pub struct FitParams {
    pub settings: FitSettings,
    pub ingest: IngestOptions,
}

impl TryFrom<FitRequest> for FitParams {
    type Error = ServiceError;

    fn try_from(r: FitRequest) -> Result<Self, ServiceError> {
        let defaults = FitSettings::default();
        let settings = FitSettings {
            linear_range_dps: check_range("linear_range_dps", r.linear_range_dps)?,
            segmentation: r.segmentation,
            joins: r.joins.unwrap_or(defaults.joins),
            min_steps_per_segment: check_int(
                "min_steps_per_segment",
                r.min_steps_per_segment,
                2,
                1000,
            )?
            .unwrap_or(defaults.min_steps_per_segment),
            max_segments: check_int("max_segments", r.max_segments, 1, 64)?,
        };
        let ingest = IngestOptions {
            min_samples: check_int("min_samples", r.min_samples, 2, 10_000_000)?
                .unwrap_or(IngestOptions::default().min_samples),
        };
        Ok(FitParams { settings, ingest })
    }
}

fn check_range(name: &str, v: Option<f64>) -> Result<Option<f64>, ServiceError> {
    match v {
        Some(x) if !(x.is_finite() && (0.001..=100_000.0).contains(&x)) => {
            Err(ServiceError::Invalid(format!(
                "{name} must be a number from 0.001 to 100000 deg/s"
            )))
        }
        other => Ok(other),
    }
}

fn check_int<T: PartialOrd + Copy + std::fmt::Display>(
    name: &str,
    v: Option<T>,
    lo: T,
    hi: T,
) -> Result<Option<T>, ServiceError> {
    match v {
        Some(x) if x < lo || x > hi => Err(ServiceError::Invalid(format!(
            "{name} must be from {lo} to {hi}"
        ))),
        other => Ok(other),
    }
}

/// A bound of a QA query: an instant (RFC 3339, e.g. `2026-12-12T00:00:00Z`, any offset) or a
/// date (`2026-12-12`, its midnight UTC).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct QaTime(pub jiff::Timestamp);

impl QaTime {
    /// The time `value` of the parameter `name`, which the error names.
    pub fn parse(name: &str, value: &str) -> Result<Self, ServiceError> {
        let value = value.trim();
        let parsed = if value.len() == 10 {
            value
                .parse::<jiff::civil::Date>()
                .ok()
                .and_then(|d| d.to_zoned_datetime(jiff::tz::TimeZone::UTC).ok())
                .map(|z| z.timestamp())
        } else {
            value.parse::<jiff::Timestamp>().ok()
        };
        parsed.map(QaTime).ok_or_else(|| {
            ServiceError::Invalid(format!(
                "{name} must be an RFC 3339 UTC time like 2026-12-12T00:00:00Z or a date like \
                 2026-12-12; {value:?} is neither"
            ))
        })
    }

    /// The stored form of creation times (`2026-12-12T15:17:16.123Z`), which sorts as the times
    /// do: the form the repository compares with.
    pub fn stored_form(self) -> String {
        self.0.strftime("%Y-%m-%dT%H:%M:%S%.3fZ").to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serials_follow_the_one_pattern_and_say_which_rule_breaks() {
        for ok in ["GYRO-0001", "a", "_x.y-z", &"9".repeat(64)] {
            assert!(Serial::parse(ok).is_ok(), "{ok}");
        }
        for (bad, says) in [
            ("", "empty"),
            (&"a".repeat(65), "65 bytes"),
            (".x", "start with '.'"),
            ("a b", "contains ' '"),
            ("ü", "contains 'ü'"),
            ("a\n", "contains '\\n'"),
        ] {
            let e = Serial::parse(bad).unwrap_err();
            assert!(e.contains(says), "{bad:?}: {e}");
        }
    }

    #[test]
    fn qa_times_are_real_instants_or_dates() {
        assert_eq!(
            QaTime::parse("from", "2026-12-12").unwrap().stored_form(),
            "2026-12-12T00:00:00.000Z"
        );
        assert_eq!(
            QaTime::parse("from", "2026-12-12T10:11:12.5Z")
                .unwrap()
                .stored_form(),
            "2026-12-12T10:11:12.500Z"
        );
        assert_eq!(
            QaTime::parse("to", "2026-12-12T10:00:00+02:00")
                .unwrap()
                .stored_form(),
            "2026-12-12T08:00:00.000Z"
        );
        for bad in [
            "2026-99-99T::Z",
            "2026-02-30",
            "yesterday",
            "2026-12-12T25:00:00Z",
            "",
        ] {
            let e = QaTime::parse("to", bad).unwrap_err().to_string();
            assert!(e.starts_with("to must be"), "{bad}: {e}");
        }
    }

    #[test]
    fn idempotency_keys_are_visible_ascii() {
        assert_eq!(IdempotencyKey::parse(" k-1 ").unwrap().as_str(), "k-1");
        for bad in ["", "   ", "é", &"k".repeat(201)] {
            assert!(IdempotencyKey::parse(bad).is_err(), "{bad:?}");
        }
    }
}
