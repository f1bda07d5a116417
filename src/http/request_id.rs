//! Request ids: the caller's `x-request-id` when it is usable, else a new random UUID (v4).
//!
//! The UUIDs come from a per-thread generator seeded once from the operating system, not from
//! a system call per request: a request id has to be unique, not secret, and the device fetch
//! answers tens of thousands of requests a second.

use axum::http::{HeaderName, HeaderValue};
use std::cell::Cell;

pub const HEADER: HeaderName = HeaderName::from_static("x-request-id");

/// A caller's request id is kept if it is 1 to 128 of `A-Z a-z 0-9 - _ . : /`; anything else
/// (too long, spaces, quotes) is replaced so that logs and responses never carry it.
pub fn usable(value: &[u8]) -> bool {
    (1..=128).contains(&value.len())
        && value
            .iter()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.:/".contains(b))
}

thread_local! {
    static STATE: Cell<u64> = Cell::new(seed());
}

fn seed() -> u64 {
    let mut bytes = [0u8; 8];
    if getrandom::fill(&mut bytes).is_ok() {
        return u64::from_le_bytes(bytes);
    }
    // No OS randomness: std's per-thread hasher keys and the clock still make ids unique enough
    // to correlate logs, which is all they are for.
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    std::hash::BuildHasher::hash_one(&std::hash::RandomState::new(), nanos)
}

/// wyrand: 64 random bits per step, passes BigCrush, one multiply.
fn next_u64() -> u64 {
    STATE.with(|state| {
        let s = state.get().wrapping_add(0xa076_1d64_78bd_642f);
        state.set(s);
        let t = u128::from(s) * u128::from(s ^ 0xe703_7ed1_a0b4_28db);
        ((t >> 64) as u64) ^ (t as u64)
    })
}

/// A new random UUID (version 4, RFC 9562), hyphenated lowercase: 36 characters.
pub fn new_uuid() -> HeaderValue {
    let mut bytes = [0u8; 16];
    bytes[..8].copy_from_slice(&next_u64().to_le_bytes());
    bytes[8..].copy_from_slice(&next_u64().to_le_bytes());
    bytes[6] = (bytes[6] & 0x0f) | 0x40;
    bytes[8] = (bytes[8] & 0x3f) | 0x80;
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut text = [0u8; 36];
    let mut at = 0;
    for (i, byte) in bytes.iter().enumerate() {
        if matches!(i, 4 | 6 | 8 | 10) {
            text[at] = b'-';
            at += 1;
        }
        text[at] = DIGITS[usize::from(byte >> 4)];
        text[at + 1] = DIGITS[usize::from(byte & 0x0f)];
        at += 2;
    }
    HeaderValue::from_bytes(&text).unwrap_or_else(|_| HeaderValue::from_static("-"))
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
