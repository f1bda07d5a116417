//! One module per page.

pub mod certificate;
pub mod device;
pub mod downloads;
pub mod fleet;
pub mod signin;
pub mod station;
pub mod version;

use crate::http::ApiError;
use crate::http::extract::Serial;

/// A serial number from the path, checked as the API checks it.
pub fn serial(raw: &str) -> Result<Serial, ApiError> {
    crate::http::extract::serial(raw)
}

/// `/ui/devices/{serial}`, with the serial escaped for a URL path.
pub fn device_href(serial: &str) -> String {
    format!("/ui/devices/{}", escape_path(serial))
}

pub fn version_href(serial: &str, version: i64) -> String {
    format!("{}/versions/{version}", device_href(serial))
}

pub fn station_href(station: &str) -> String {
    format!("/ui/stations/{}", escape_path(station))
}

/// Percent-encodes everything but unreserved characters (RFC 3986).
pub fn escape_path(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}
