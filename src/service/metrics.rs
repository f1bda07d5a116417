//! The metrics the use cases record (rendered at `/metrics` by the HTTP layer).

use std::time::Duration;

/// A fit ran (upload or refit): its outcome and duration.
pub fn record_fit(elapsed: Duration, ok: bool) {
    let outcome = if ok { "ok" } else { "failed" };
    metrics::counter!("gyrocal_fits_total", "outcome" => outcome).increment(1);
    metrics::histogram!("gyrocal_fit_duration_seconds").record(elapsed.as_secs_f64());
}

/// A fit was rejected by the acceptance limits (call where the upload outcome is known).
pub fn record_fit_rejected() {
    metrics::counter!("gyrocal_fits_rejected_total").increment(1);
}
