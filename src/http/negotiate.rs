//! Content negotiation, one `Accept` parser for every resource with more than one
//! representation: the device fetch (JSON or the signed binary form) and the QA history (JSON
//! or CSV); and one `Accept-Encoding` reading for the content codings of a session's raw bytes.

use crate::firmware::MEDIA_TYPE;
use crate::service::cache::{CachedActive, Rendered};
use axum::http::{HeaderMap, header};

/// The quality (`q`, 0 to 1) that `Accept` gives `media_type` by name; 0 when it is not named
/// (wildcards are not counted: each caller has its own default for them).
fn quality(headers: &HeaderMap, media_type: &str) -> f32 {
    let mut best = 0.0f32;
    for value in headers.get_all(header::ACCEPT) {
        let Ok(text) = value.to_str() else { continue };
        for item in text.split(',') {
            let mut parts = item.split(';');
            let essence = parts.next().unwrap_or("").trim();
            if !essence.eq_ignore_ascii_case(media_type) {
                continue;
            }
            let q = parts
                .filter_map(|p| p.trim().strip_prefix("q="))
                .find_map(|q| q.trim().parse::<f32>().ok())
                .unwrap_or(1.0);
            best = best.max(q);
        }
    }
    best
}

/// Whether `Accept-Encoding` (RFC 9110, section 12.5.3) takes the content coding `coding`:
/// named with q > 0, or not named and `*` with q > 0. Without the header any coding is
/// acceptable (as the RFC says, and as a client that sent gzip expects its gzip back); an empty
/// header takes none.
pub fn accepts_coding(headers: &HeaderMap, coding: &str) -> bool {
    let mut values = headers.get_all(header::ACCEPT_ENCODING).iter().peekable();
    if values.peek().is_none() {
        return true;
    }
    let (mut named, mut wildcard) = (None, None);
    for value in values {
        let Ok(text) = value.to_str() else { continue };
        for item in text.split(',') {
            let mut parts = item.split(';');
            let name = parts.next().unwrap_or("").trim();
            let q = parts
                .filter_map(|p| p.trim().strip_prefix("q="))
                .find_map(|q| q.trim().parse::<f32>().ok())
                .unwrap_or(1.0);
            let slot = if name.eq_ignore_ascii_case(coding) {
                &mut named
            } else if name == "*" {
                &mut wildcard
            } else {
                continue;
            };
            *slot = Some(slot.map_or(q, |best: f32| best.max(q)));
        }
    }
    named.or(wildcard).is_some_and(|q| q > 0.0)
}

/// The device fetch's binary form when `Accept` names `application/octet-stream` (with q > 0)
/// and ranks it above `application/json`; JSON otherwise (also for a missing or `*/*` Accept).
pub fn wants_binary(headers: &HeaderMap) -> bool {
    let binary = quality(headers, MEDIA_TYPE);
    binary > 0.0 && binary > quality(headers, "application/json")
}

/// CSV for the QA history when `Accept` names `text/csv` (with q > 0) and ranks it at least as
/// high as `application/json`; JSON otherwise.
pub fn wants_csv(headers: &HeaderMap) -> bool {
    let csv = quality(headers, "text/csv");
    csv > 0.0 && csv >= quality(headers, "application/json")
}

/// The representation to send and its content type.
pub fn representation<'a>(
    entry: &'a CachedActive,
    headers: &HeaderMap,
) -> (&'a Rendered, &'static str) {
    if wants_binary(headers) {
        (&entry.binary, MEDIA_TYPE)
    } else {
        (&entry.json, "application/json")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn accept(v: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::ACCEPT, v.parse().unwrap());
        h
    }

    #[test]
    fn binary_only_when_asked_for_and_preferred() {
        assert!(!wants_binary(&HeaderMap::new()));
        assert!(!wants_binary(&accept("*/*")));
        assert!(wants_binary(&accept("application/octet-stream")));
        assert!(wants_binary(&accept(
            "application/json;q=0.5, application/octet-stream"
        )));
        assert!(!wants_binary(&accept(
            "application/json, application/octet-stream;q=0.9"
        )));
        assert!(!wants_binary(&accept("application/octet-stream;q=0")));
    }

    fn accept_encoding(v: &str) -> HeaderMap {
        let mut h = HeaderMap::new();
        h.insert(header::ACCEPT_ENCODING, v.parse().unwrap());
        h
    }

    #[test]
    fn a_coding_when_named_or_wildcarded_or_no_header() {
        assert!(accepts_coding(&HeaderMap::new(), "zstd"));
        assert!(accepts_coding(&accept_encoding("gzip, zstd"), "zstd"));
        assert!(accepts_coding(&accept_encoding("ZSTD;q=0.5"), "zstd"));
        assert!(accepts_coding(&accept_encoding("*"), "zstd"));
        assert!(!accepts_coding(
            &accept_encoding("gzip, deflate, br"),
            "zstd"
        ));
        assert!(!accepts_coding(&accept_encoding("identity"), "gzip"));
        assert!(!accepts_coding(&accept_encoding(""), "gzip"));
        assert!(!accepts_coding(&accept_encoding("zstd;q=0"), "zstd"));
        // Named with q=0 is refused even when the wildcard would take it.
        assert!(!accepts_coding(&accept_encoding("*, zstd;q=0"), "zstd"));
        assert!(!accepts_coding(&accept_encoding("*;q=0"), "gzip"));
    }

    #[test]
    fn csv_when_named_and_not_ranked_below_json() {
        assert!(!wants_csv(&HeaderMap::new()));
        assert!(!wants_csv(&accept("*/*")));
        assert!(wants_csv(&accept("text/csv")));
        assert!(wants_csv(&accept("Text/CSV; charset=utf-8")));
        assert!(wants_csv(&accept("application/json, text/csv")));
        assert!(!wants_csv(&accept("application/json, text/csv;q=0.5")));
        assert!(!wants_csv(&accept("text/csv;q=0")));
    }
}
