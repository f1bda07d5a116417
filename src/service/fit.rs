//! The CPU-bound part of an upload or refit, run on the fit pool: read the session, fit it,
//! judge it against the limits, and (uploads) keep its raw bytes compressed.

use super::error::{ServiceError, ServiceResult};
use super::fit_pool::out_of_budget;
use super::values::FitParams;
use crate::calib::acceptance::{Limits, evaluate};
use crate::calib::budget::Budget;
use crate::calib::coefficients::CoefficientSet;
use crate::calib::error::FitError;
use crate::calib::fit::fit_within;
use crate::ingest::{Bounded, BoundedError, IngestError, SessionFormat, ZSTD_MAGIC, read_session};
use crate::store::codec::CompressError;
use crate::store::{AxisRms, NewFit, StoredRaw};
use bytes::Bytes;

/// What a fit job produced.
pub struct Fitted {
    pub fit: NewFit,
    pub steps_json: String,
    /// The fit settings of the new set, stored with the session.
    pub settings_json: String,
    pub rows: u64,
}

/// The bounds of one job: the pool's budget, and the inflated-size limit of a gzip or zstd body.
pub struct JobBounds<'b> {
    pub budget: &'b Budget,
    pub inflated_limit: u64,
}

fn axis_rms(set: &CoefficientSet) -> [AxisRms; 3] {
    let a = &set.metrics.axes;
    [&a.x, &a.y, &a.z].map(|m| AxisRms {
        rms_raw_dps: m.errors.rms_raw_dps,
        rms_stage1_dps: m.errors.rms_stage1_dps,
        rms_stage2_dps: m.errors.rms_stage2_dps,
        reduction_pct: m.errors.reduction_pct,
    })
}

/// Reads `body` and fits it with `params`, judged by `limits`.
pub fn ingest_and_fit(
    body: &[u8],
    format: SessionFormat,
    params: &FitParams,
    limits: Option<&Limits>,
    bounds: JobBounds<'_>,
) -> ServiceResult<Fitted> {
    let reader = Bounded::new(body, bounds.inflated_limit, bounds.budget.clone())
        .map_err(|e| session_error(e, body))?;
    let parsed =
        read_session(reader, format, &params.ingest).map_err(|e| session_error(e, body))?;
    let started = std::time::Instant::now();
    let fitted = fit_within(&parsed.steps, &params.settings, bounds.budget);
    super::metrics::record_fit(started.elapsed(), fitted.is_ok());
    let set = fitted
        .map_err(|e| match e {
            FitError::OutOfBudget(out) => out_of_budget(out),
            other => ServiceError::Unfittable(other.to_string()),
        })?
        .coefficients;
    let rms = axis_rms(&set);
    let violations = limits.map(|l| evaluate(&set, l)).unwrap_or_default();
    let rejected_reasons = (!violations.is_empty())
        .then(|| violations.into_iter().map(|v| v.reason).collect::<Vec<_>>());
    if rejected_reasons.is_some() {
        super::metrics::record_fit_rejected();
    }
    let json = |what: &'static str, r: serde_json::Result<String>| {
        r.map_err(|e| ServiceError::internal(what, e))
    };
    Ok(Fitted {
        fit: NewFit {
            coefficients_json: json("the coefficient set", serde_json::to_string(&set))?,
            algorithm_version: set.algorithm_version.clone(),
            rms,
            rejected_reasons,
        },
        steps_json: json("the step table", serde_json::to_string(&parsed.steps))?,
        settings_json: json("the fit settings", serde_json::to_string(&set.settings))?,
        rows: parsed.rows,
    })
}

/// An ingest error as the caller sees it: a bound that a [`Bounded`] reader hit, or an invalid
/// session. `body` is the body as sent.
fn session_error(error: IngestError, body: &[u8]) -> ServiceError {
    match BoundedError::of(&error) {
        Some(BoundedError::InflatedTooLarge { limit }) => ServiceError::SessionTooLarge(format!(
            "the {} body of {} bytes inflates to more than {limit} bytes, the server's limit on \
             an inflated session (--inflated-limit; by default {} x the body limit)",
            if body.starts_with(&ZSTD_MAGIC) {
                "zstd"
            } else {
                "gzip"
            },
            body.len(),
            super::inflight::INFLATE_FACTOR
        )),
        Some(BoundedError::OutOfBudget(out)) => out_of_budget(*out),
        Some(bounded) => ServiceError::InvalidSession(bounded.to_string()),
        None => ServiceError::InvalidSession(error.to_string()),
    }
}

/// The raw bytes to store (`store::codec`): the client's gzip or zstd untouched (the parse has
/// just read it to its end, so it decodes), else the zstd of the exact bytes, compressed within
/// the job's budget.
pub fn keep_raw(body: Bytes, budget: &Budget) -> ServiceResult<StoredRaw> {
    StoredRaw::compress(body, || budget.check()).map_err(|e| match e {
        CompressError::Stopped(out) => out_of_budget(out),
        CompressError::Io(e) => ServiceError::internal("compressing the raw session", e),
    })
}
