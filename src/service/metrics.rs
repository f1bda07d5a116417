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

/// The signed-set cache did not answer a lookup because its change feed could not vouch for it
/// (lost, not yet listening, or overdue): the fetch read the database.
pub fn record_cache_unvouched() {
    metrics::counter!("gyrocal_active_cache_unvouched_lookups_total").increment(1);
}

/// The change feed listens (1) or was lost (0); each loss is counted.
pub fn record_change_feed(listening: bool) {
    metrics::gauge!("gyrocal_change_feed_listening").set(if listening { 1.0 } else { 0.0 });
    if !listening {
        metrics::counter!("gyrocal_change_feed_losses_total").increment(1);
    }
}
