//! QA queries: the RMS history of versions (paged) and per model and station summaries.

use super::Service;
use super::error::{ServiceError, ServiceResult};
use super::values::{Label, QaTime, Serial};
use crate::store::{AxisRms, HistoryFilter, HistoryRow, YieldCount};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use utoipa::ToSchema;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

/// What a QA query selects: versions by device, judged model, station, and creation time
/// (`from` inclusive, `to` exclusive).
#[derive(Clone, Debug, Default)]
pub struct QaQuery {
    pub serial: Option<Serial>,
    pub model: Option<Label>,
    pub station: Option<Label>,
    pub from: Option<QaTime>,
    pub to: Option<QaTime>,
}

/// A page of the history.
#[derive(Clone, Copy, Debug)]
pub struct Page {
    pub limit: i64,
    pub offset: i64,
}

impl Page {
    pub const DEFAULT_LIMIT: i64 = 100;
    pub const MAX_LIMIT: i64 = 1000;

    pub fn new(limit: Option<i64>, offset: Option<i64>) -> ServiceResult<Self> {
        let limit = limit.unwrap_or(Self::DEFAULT_LIMIT);
        let offset = offset.unwrap_or(0);
        if !(1..=Self::MAX_LIMIT).contains(&limit) {
            return Err(ServiceError::Invalid("limit must be from 1 to 1000".into()));
        }
        if offset < 0 {
            return Err(ServiceError::Invalid("offset must be 0 or more".into()));
        }
        Ok(Page { limit, offset })
    }
}

fn filter(q: &QaQuery, limit: i64, offset: i64) -> HistoryFilter {
    HistoryFilter {
        serial: q.serial.as_ref().map(|s| s.as_str().to_string()),
        model: q.model.as_ref().map(|l| l.as_str().to_string()),
        station: q.station.as_ref().map(|l| l.as_str().to_string()),
        from: q.from.map(QaTime::stored_form),
        to: q.to.map(QaTime::stored_form),
        limit,
        offset,
    }
}

/// The axes a query asks for (all three, or only `axis`): each one's index in `[x, y, z]` and
/// its name.
pub fn wanted_axes(axis: Option<Axis>) -> impl Iterator<Item = (usize, &'static str)> {
    [("x", Axis::X), ("y", Axis::Y), ("z", Axis::Z)]
        .into_iter()
        .enumerate()
        .filter(move |(_, (_, a))| axis.is_none_or(|want| want == *a))
        .map(|(i, (name, _))| (i, name))
}

/// Mean, median and 95th percentile (nearest rank) of a figure.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct Stats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
}

/// Statistics of one axis over a group's versions.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct AxisSummary {
    pub rms_stage1_dps: Stats,
    pub rms_stage2_dps: Stats,
    pub reduction_pct: Stats,
}

/// One model and station.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SummaryGroup {
    /// The model the group's versions were judged by.
    pub model: Option<String>,
    pub station: Option<String>,
    /// Coefficient-set versions in the group.
    pub versions: usize,
    /// Distinct devices in the group.
    pub devices: usize,
    /// Versions within the model's acceptance limits (yield = passed / (passed + failed)).
    pub passed: usize,
    /// Versions rejected by the acceptance limits.
    pub failed: usize,
    /// Versions of devices without a model: no limits judged them ("no model: not judged"),
    /// and they are never counted as passed.
    pub not_judged: usize,
    pub axes: BTreeMap<String, AxisSummary>,
}

fn stats(mut v: Vec<f64>) -> Stats {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return Stats {
            mean: 0.0,
            median: 0.0,
            p95: 0.0,
        };
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    };
    let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n);
    Stats {
        mean,
        median,
        p95: v[rank - 1],
    }
}

impl Service {
    /// A page of the versions matching `query`, oldest first, and how many match in all.
    pub async fn rms_history(
        &self,
        query: &QaQuery,
        page: Page,
    ) -> ServiceResult<(Vec<HistoryRow>, i64)> {
        Ok(self
            .repo
            .history(&filter(query, page.limit, page.offset))
            .await?)
    }

    /// The newest `latest` versions matching `query`, oldest first.
    pub async fn latest_history(
        &self,
        query: &QaQuery,
        latest: i64,
    ) -> ServiceResult<Vec<HistoryRow>> {
        Ok(self.repo.latest_history(&filter(query, latest, 0)).await?)
    }

    /// Per judged model and station: versions, devices, passed and failed, of the newest
    /// `latest` versions matching `query` (`None`: all of them), counted by the database. The
    /// yield of [`Service::qa_summary`] and of the dashboard's fleet page.
    pub async fn qa_yield(
        &self,
        query: &QaQuery,
        latest: Option<i64>,
    ) -> ServiceResult<Vec<YieldCount>> {
        Ok(self
            .repo
            .yield_counts(&filter(query, latest.unwrap_or(i64::MAX), 0))
            .await?)
    }

    /// The worst axis's stage-2 RMS (deg/s) of each of the newest `latest` versions matching
    /// `query` (`None`: all), in no particular order: the fleet's distribution.
    pub async fn qa_worst_stage2(
        &self,
        query: &QaQuery,
        latest: Option<i64>,
    ) -> ServiceResult<Vec<f64>> {
        Ok(self
            .repo
            .worst_stage2(&filter(query, latest.unwrap_or(i64::MAX), 0))
            .await?)
    }

    /// Per model and station: counts and yield ([`Service::qa_yield`]), and statistics of the
    /// RMS figures per axis.
    pub async fn qa_summary(
        &self,
        query: &QaQuery,
        axis: Option<Axis>,
    ) -> ServiceResult<Vec<SummaryGroup>> {
        let counts = self.qa_yield(query, None).await?;
        let (rows, _) = self.repo.history(&filter(query, i64::MAX, 0)).await?;
        let mut groups: BTreeMap<(Option<&str>, Option<&str>), Vec<&HistoryRow>> = BTreeMap::new();
        for row in &rows {
            groups
                .entry((row.model.as_deref(), row.station.as_deref()))
                .or_default()
                .push(row);
        }
        Ok(counts
            .into_iter()
            .map(|count| {
                let rows = groups
                    .get(&(count.model.as_deref(), count.station.as_deref()))
                    .map_or(&[][..], Vec::as_slice);
                let axes = wanted_axes(axis)
                    .map(|(i, name)| {
                        let col = |f: fn(&AxisRms) -> f64| {
                            stats(rows.iter().map(|r| f(&r.rms[i])).collect())
                        };
                        (
                            name.to_string(),
                            AxisSummary {
                                rms_stage1_dps: col(|r| r.rms_stage1_dps),
                                rms_stage2_dps: col(|r| r.rms_stage2_dps),
                                reduction_pct: col(|r| r.reduction_pct),
                            },
                        )
                    })
                    .collect();
                SummaryGroup {
                    versions: count_of(count.versions),
                    devices: count_of(count.devices),
                    passed: count_of(count.passed),
                    failed: count_of(count.failed),
                    not_judged: count_of(count.not_judged),
                    model: count.model,
                    station: count.station,
                    axes,
                }
            })
            .collect())
    }
}

/// A count from the database, which is never negative.
fn count_of(n: i64) -> usize {
    usize::try_from(n).unwrap_or(0)
}
