//! The fleet page: recent uploads, yield per model and station over a period, the distribution
//! of stage-2 RMS, and a serial-number search.

use super::{FLEET_ROWS, RECENT_UPLOADS, SEARCH_RESULTS, last_rows};
use crate::service::Service;
use crate::service::error::ServiceError;
use crate::store::{Device, HistoryFilter, HistoryRow};
use serde::Serialize;
use std::collections::BTreeMap;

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
    /// `100 * passed / versions`.
    pub yield_pct: f64,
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
    /// Versions counted: the period's latest, at most [`FLEET_ROWS`].
    pub versions: usize,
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

pub fn yields(rows: &[HistoryRow]) -> Vec<YieldRow> {
    // (model, station) -> (passed, failed)
    type Group<'a> = (Option<&'a str>, Option<&'a str>);
    let mut groups: BTreeMap<Group, (usize, usize)> = BTreeMap::new();
    for r in rows {
        let g = groups
            .entry((r.model.as_deref(), r.station.as_deref()))
            .or_default();
        if r.rejected {
            g.1 += 1;
        } else {
            g.0 += 1;
        }
    }
    groups
        .into_iter()
        .map(|((model, station), (passed, failed))| YieldRow {
            model: model.map(str::to_string),
            station: station.map(str::to_string),
            versions: passed + failed,
            passed,
            failed,
            yield_pct: 100.0 * passed as f64 / (passed + failed).max(1) as f64,
        })
        .collect()
}

pub async fn fleet(service: &Service, q: &FleetQuery) -> Result<FleetView, ServiceError> {
    let repo = service.repository().as_ref();
    let period = HistoryFilter {
        from: q.from.clone(),
        to: q.to.clone(),
        ..HistoryFilter::default()
    };
    let rows = last_rows(repo, period, FLEET_ROWS).await?;
    let recent = rows
        .iter()
        .rev()
        .take(RECENT_UPLOADS as usize)
        .cloned()
        .collect();
    let worst: Vec<f64> = rows
        .iter()
        .map(|r| r.rms.iter().map(|a| a.rms_stage2_dps).fold(0.0, f64::max))
        .collect();
    let (matches, exact) = match q.search.as_deref().map(str::trim) {
        Some(s) if !s.is_empty() => {
            let devices = repo.list_devices().await?;
            let exact = devices.iter().any(|d| d.serial == s).then(|| s.to_string());
            let found = devices
                .into_iter()
                .filter(|d| d.serial.starts_with(s))
                .take(SEARCH_RESULTS)
                .collect();
            (Some(found), exact)
        }
        _ => (None, None),
    };
    Ok(FleetView {
        recent,
        versions: rows.len(),
        yields: yields(&rows),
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
