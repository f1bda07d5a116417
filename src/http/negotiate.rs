//! Content negotiation of the device fetch: JSON unless the client asks for the binary form.

use super::cache::{CachedActive, Rendered};
use crate::firmware::MEDIA_TYPE;
use axum::http::{HeaderMap, header};

/// The binary form when `Accept` names `application/octet-stream` (with q > 0) and ranks it
/// above `application/json`; JSON otherwise (also for a missing or `*/*` Accept).
pub fn wants_binary(headers: &HeaderMap) -> bool {
    let mut binary_q = 0.0f32;
    let mut json_q = 0.0f32;
    for value in headers.get_all(header::ACCEPT) {
        let Ok(text) = value.to_str() else { continue };
        for item in text.split(',') {
            let mut parts = item.split(';');
            let essence = parts.next().unwrap_or("").trim().to_ascii_lowercase();
            let q = parts
                .filter_map(|p| p.trim().strip_prefix("q="))
                .find_map(|q| q.trim().parse::<f32>().ok())
                .unwrap_or(1.0);
            match essence.as_str() {
                MEDIA_TYPE => binary_q = binary_q.max(q),
                "application/json" => json_q = json_q.max(q),
                _ => {}
            }
        }
    }
    binary_q > 0.0 && binary_q > json_q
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
}
