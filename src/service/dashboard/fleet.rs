//! The fleet page: recent uploads, yield per model and station over a period, the distribution
//! of stage-2 RMS, and a serial-number search.

use super::{FLEET_DISTRIBUTION_ROWS, RECENT_UPLOADS, SEARCH_RESULTS};
use crate::service::Service;
use crate::service::error::ServiceError;
use crate::service::qa::QaQuery;
use crate::service::values::QaTime;
use crate::store::{Device, HistoryRow, YieldCount};
use serde::Serialize;

/// Bins of the stage-2 RMS histogram.
pub const RMS_BINS: usize = 24;

/// The period and search of the fleet page (already checked: dates as the QA API takes them).
#[derive(Clone, Debug, Default)]
pub struct FleetQuery {
    pub from: Option<String>,
    pub to: Option<String>,
    /// A serial number or its prefix.
    pub search: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct YieldRow {
    pub model: Option<String>,
    pub station: Option<String>,
    pub versions: usize,
    pub passed: usize,
    pub failed: usize,
    /// Versions of no model, which no limits judged.
    pub not_judged: usize,
    /// `100 * passed / (passed + failed)`; `None` where no version was judged (no model).
    pub yield_pct: Option<f64>,
}

/// Histogram of the worst axis's stage-2 RMS of each version in the period.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RmsHistogram {
    /// Lower edge of each bin, deg/s (the bins are `width` wide).
    pub lower_dps: Vec<f64>,
    pub width_dps: f64,
    pub counts: Vec<u64>,
}

pub struct FleetView {
    pub recent: Vec<HistoryRow>,
    /// Versions of the period, every one counted in the yield.
    pub versions: usize,
    /// Versions in the histogram: the period's latest, at most [`FLEET_DISTRIBUTION_ROWS`].
    pub distributed: usize,
    pub yields: Vec<YieldRow>,
    pub rms: RmsHistogram,
    /// Devices whose serial starts with the search (at most [`SEARCH_RESULTS`]).
    pub matches: Option<Vec<Device>>,
    /// The device whose serial is exactly the search.
    pub exact: Option<String>,
}

pub fn histogram(values: &[f64], bins: usize) -> RmsHistogram {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let Some(max) = finite.iter().copied().reduce(f64::max) else {
        return RmsHistogram::default();
    };
    let width = if max > 0.0 { max / bins as f64 } else { 1.0 };
    let mut counts = vec![0u64; bins];
    for v in finite {
        let i = ((v / width) as usize).min(bins - 1);
        counts[i] += 1;
    }
    RmsHistogram {
        lower_dps: (0..bins).map(|i| i as f64 * width).collect(),
        width_dps: width,
        counts,
    }
}

/// The yield rows of the counts per model and station.
fn yields(counts: &[YieldCount]) -> Vec<YieldRow> {
    let size = |n: i64| usize::try_from(n).unwrap_or(0);
    counts
        .iter()
        .map(|c| YieldRow {
            model: c.model.clone(),
            station: c.station.clone(),
            versions: size(c.versions),
            passed: size(c.passed),
            failed: size(c.failed),
            not_judged: size(c.not_judged),
            yield_pct: (c.passed + c.failed > 0)
                .then(|| 100.0 * c.passed as f64 / (c.passed + c.failed) as f64),
        })
        .collect()
}

/// A bound of the period, as the QA API reads one.
fn bound(name: &str, value: &Option<String>) -> Result<Option<QaTime>, ServiceError> {
    value.as_deref().map(|v| QaTime::parse(name, v)).transpose()
}

pub async fn fleet(service: &Service, q: &FleetQuery) -> Result<FleetView, ServiceError> {
    let repo = service.repository().as_ref();
    let period = QaQuery {
        from: bound("from", &q.from)?,
        to: bound("to", &q.to)?,
        ..QaQuery::default()
    };
    // The yield of every version of the period, counted by the QA use case (the same as GET
    // /api/v1/qa/summary), and the distribution of its latest FLEET_DISTRIBUTION_ROWS.
    let counts = service.qa_yield(&period, None).await?;
    let worst = service
        .qa_worst_stage2(&period, Some(FLEET_DISTRIBUTION_ROWS))
        .await?;
    let mut recent = service.latest_history(&period, RECENT_UPLOADS).await?;
    recent.reverse();
    let (matches, exact) = match q.search.as_deref().map(str::trim) {
        Some(s) if !s.is_empty() => {
            let found = repo.devices_by_prefix(s, SEARCH_RESULTS as i64).await?;
            // The serial itself sorts first of those it is a prefix of.
            let exact = found
                .first()
                .filter(|d| d.serial == s)
                .map(|d| d.serial.clone());
            (Some(found), exact)
        }
        _ => (None, None),
    };
    Ok(FleetView {
        recent,
        versions: usize::try_from(counts.iter().map(|c| c.versions).sum::<i64>()).unwrap_or(0),
        yields: yields(&counts),
        distributed: worst.len(),
        rms: histogram(&worst, RMS_BINS),
        matches,
        exact,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_puts_the_largest_value_in_the_last_bin() {
        let h = histogram(&[0.0, 0.5, 1.0, f64::NAN], 4);
        assert_eq!(h.counts, vec![1, 0, 1, 1]);
        assert_eq!(h.width_dps, 0.25);
        assert!(histogram(&[], 4).counts.is_empty());
    }
}
