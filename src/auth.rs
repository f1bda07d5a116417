//! API tokens and roles: generation, hashing, and what each role may do. No I/O besides the
//! operating system's random number generator.
//!
//! A token is `gyc_` followed by 64 hex digits (32 random bytes from the OS). The server keeps
//! only its SHA-256 (hex) and looks tokens up by that hash, so there is no secret to compare.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;
use std::str::FromStr;

/// The prefix of every token (helps secret scanners and humans recognise one).
pub const TOKEN_PREFIX: &str = "gyc_";

/// What a token may do.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// A test station: uploads sessions, reads the sessions it uploaded.
    Station,
    /// A device (or its provisioning line): reads active coefficients, optionally only of
    /// serial numbers starting with the token's prefix.
    Device,
    /// Quality assurance: reads everything, writes nothing.
    Qa,
    /// Activates versions, manages limits and tokens; may do everything.
    Admin,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Station, Role::Device, Role::Qa, Role::Admin];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Station => "station",
            Role::Device => "device",
            Role::Qa => "qa",
            Role::Admin => "admin",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Role::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| format!("unknown role {s:?}; expected station, device, qa or admin"))
    }
}

/// A new random token (`gyc_` + 64 hex digits).
pub fn generate_token() -> Result<String, getrandom::Error> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes)?;
    Ok(format!("{TOKEN_PREFIX}{}", hex(&bytes)))
}

/// The stored form of a token: SHA-256 of its text, hex.
pub fn token_hash(token: &str) -> String {
    hex(&token_digest(token))
}

/// The SHA-256 of a token, as bytes (what [`token_hash`] writes in hex).
pub fn token_digest(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

use crate::hex::encode as hex;

/// A token name (the audit trail's actor) by the rule of every label
/// ([`crate::service::values::Label`]), NFC-normalised: the name to store and compare.
pub fn check_name(name: &str) -> Result<String, String> {
    crate::service::values::normalise_label("the token name", name)
}

/// Which serial numbers a device token may read.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SerialScope {
    /// Only those starting with this prefix, itself a valid start of a serial number.
    Prefix(String),
    /// Every serial number: what an admin asks for explicitly (`--any-serial`).
    Any,
}

impl SerialScope {
    /// A prefix by the serial-number rule ([`crate::service::values::Serial::parse`]): every
    /// non-empty start of a valid serial number is itself one, so the rule is the same. An empty
    /// prefix would match every device, so it is refused: say [`SerialScope::Any`] instead.
    pub fn prefix(prefix: &str) -> Result<Self, String> {
        if prefix.is_empty() {
            return Err(
                "the serial prefix is empty, which would let the token read every device; \
                 give a prefix such as GYRO- or, for no restriction, --any-serial \
                 (\"any_serial\": true in the API)"
                    .into(),
            );
        }
        crate::service::values::Serial::parse(prefix)
            .map(|_| SerialScope::Prefix(prefix.to_string()))
            .map_err(|rule| {
                format!(
                    "the serial prefix {prefix:?} is not the start of a valid serial number: {rule}"
                )
            })
    }

    /// The prefix to store (`None`: every serial number).
    pub fn stored(&self) -> Option<&str> {
        match self {
            SerialScope::Prefix(p) => Some(p),
            SerialScope::Any => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_prefixed_hex_and_differ() {
        let a = generate_token().unwrap();
        let b = generate_token().unwrap();
        assert_ne!(a, b);
        assert_eq!(a.len(), TOKEN_PREFIX.len() + 64);
        assert!(
            a[TOKEN_PREFIX.len()..]
                .bytes()
                .all(|c| c.is_ascii_hexdigit())
        );
    }

    #[test]
    fn the_hash_is_sha256_hex_of_the_token_text() {
        // SHA-256("abc"), FIPS 180-2 appendix B.1.
        assert_eq!(
            token_hash("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn roles_round_trip_through_their_names() {
        for r in Role::ALL {
            assert_eq!(r.as_str().parse::<Role>().unwrap(), r);
        }
        assert!("root".parse::<Role>().is_err());
    }
}
