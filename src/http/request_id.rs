//! Request ids: the caller's `x-request-id` when it is usable, else a new random UUID (v4).
//!
//! The UUIDs come from the `uuid` crate with `fast-rng` (a per-thread generator seeded from
//! the operating system, not a system call per request): a request id has to be unique, not
//! secret, and the device fetch answers tens of thousands of requests a second.

use axum::http::{HeaderName, HeaderValue};

pub const HEADER: HeaderName = HeaderName::from_static("x-request-id");

/// A caller's request id is kept if it is 1 to 128 of `A-Z a-z 0-9 - _ . : /`; anything else
/// (too long, spaces, quotes) is replaced so that logs and responses never carry it.
pub fn usable(value: &[u8]) -> bool {
    (1..=128).contains(&value.len())
        && value
            .iter()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.:/".contains(b))
}

/// A new random UUID (version 4, RFC 9562), hyphenated lowercase: 36 characters.
pub fn new_uuid() -> HeaderValue {
    let mut text = [0u8; uuid::fmt::Hyphenated::LENGTH];
    let text = uuid::Uuid::new_v4().hyphenated().encode_lower(&mut text);
    HeaderValue::from_str(text).unwrap_or_else(|_| HeaderValue::from_static("-"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn new_ids_are_version_4_uuids_and_do_not_repeat() {
        let mut seen = HashSet::new();
        for _ in 0..10_000 {
            let id = new_uuid().to_str().unwrap().to_string();
            let groups: Vec<&str> = id.split('-').collect();
            assert_eq!(
                groups.iter().map(|g| g.len()).collect::<Vec<_>>(),
                [8, 4, 4, 4, 12],
                "{id}"
            );
            assert!(id.bytes().all(|b| b == b'-' || b.is_ascii_hexdigit()));
            assert!(!id.bytes().any(|b| b.is_ascii_uppercase()));
            assert_eq!(&groups[2][..1], "4", "version nibble: {id}");
            assert!("89ab".contains(&groups[3][..1]), "variant bits: {id}");
            assert!(seen.insert(id), "a repeated id");
        }
    }

    #[test]
    fn ids_from_different_threads_differ() {
        let a = std::thread::spawn(new_uuid).join().unwrap();
        let b = std::thread::spawn(new_uuid).join().unwrap();
        assert_ne!(a, b);
    }

    #[test]
    fn only_short_plain_ids_are_usable() {
        assert!(usable(b"trace-me-42"));
        assert!(usable(b"a/b:c.d_e"));
        assert!(!usable(b""));
        assert!(!usable(&[b'a'; 129]));
        assert!(!usable(b"has space"));
        assert!(!usable(b"quote\""));
    }
}
