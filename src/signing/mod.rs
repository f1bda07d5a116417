//! Ed25519 signing of coefficient sets: the server's key (created on first start, kept in a
//! file), signatures over the canonical bytes of [`crate::firmware`], and verification with the
//! public key alone (what firmware does).

use crate::firmware::{self, DecodeError, FirmwareSet, SIGNATURE_LEN};
use ed25519_dalek::{Signature, Signer, SigningKey, Verifier, VerifyingKey};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The algorithm name served with the public key.
pub const ALGORITHM: &str = "ed25519";
/// The key file: `gyrocal-ed25519-secret-key-v1` on the first line, then the 32-byte seed as
/// 64 lowercase hex digits.
const KEY_FILE_HEADER: &str = "gyrocal-ed25519-secret-key-v1";

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("signing key {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "signing key {path} is corrupt: {reason} (expected the line {KEY_FILE_HEADER} then 64 hex digits; move the file away to create a new key, which invalidates signatures devices have)"
    )]
    Corrupt { path: PathBuf, reason: String },
    #[error("no operating-system randomness for a new signing key: {0}")]
    Random(String),
}

/// Why a signed coefficient set is not accepted.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum VerifyError {
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error("the public key is not a valid Ed25519 key")]
    BadKey,
    #[error("the signature does not match: the set was altered or signed by another key")]
    BadSignature,
    /// The signature field is all zeros: the unsigned form of a set (a rejected version's QA
    /// download), which no device may accept.
    #[error("the signature is all zeros: an unsigned set, which no device accepts")]
    Unsigned,
}

/// The server's signing key.
pub struct Keypair {
    key: SigningKey,
}

impl std::fmt::Debug for Keypair {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Keypair")
            .field("public_key", &self.public_key_hex())
            .finish_non_exhaustive()
    }
}

use crate::hex::{decode as unhex, encode as hex};

impl Keypair {
    /// A new key from operating-system randomness.
    pub fn generate() -> Result<Self, KeyError> {
        let mut seed = [0u8; 32];
        getrandom::fill(&mut seed).map_err(|e| KeyError::Random(e.to_string()))?;
        Ok(Self::from_seed(seed))
    }

    pub fn from_seed(seed: [u8; 32]) -> Self {
        Keypair {
            key: SigningKey::from_bytes(&seed),
        }
    }

    /// Loads the key at `path`, or creates it (mode 0600, parent directories too) if missing.
    /// An existing key file that group or others may read or write is used, with a warning
    /// ([`warn_if_shared`]): refusing it would stop a running service at its next restart over
    /// a mode that `chmod 600` fixes, and the warning says so.
    pub fn load_or_create(path: &Path) -> Result<Self, KeyError> {
        let io = |source| KeyError::Io {
            path: path.to_path_buf(),
            source,
        };
        match std::fs::read_to_string(path) {
            Ok(text) => {
                warn_if_shared(path, "signing key");
                Self::parse(&text).map_err(|reason| KeyError::Corrupt {
                    path: path.to_path_buf(),
                    reason,
                })
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let key = Self::generate()?;
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).map_err(io)?;
                }
                let mut options = std::fs::OpenOptions::new();
                options.write(true).create_new(true);
                #[cfg(unix)]
                std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
                let mut file = match options.open(path) {
                    Ok(file) => file,
                    // Another process created it meanwhile: use that one.
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                        return Self::load_or_create(path);
                    }
                    Err(e) => return Err(io(e)),
                };
                writeln!(file, "{KEY_FILE_HEADER}\n{}", hex(&key.key.to_bytes()))
                    .and_then(|()| file.sync_all())
                    .map_err(io)?;
                tracing::info!(path = %path.display(), public_key = %key.public_key_hex(), "created a new signing key");
                Ok(key)
            }
            Err(e) => Err(io(e)),
        }
    }

    fn parse(text: &str) -> Result<Self, String> {
        let mut lines = text.lines();
        if lines.next().map(str::trim) != Some(KEY_FILE_HEADER) {
            return Err("the first line is not the key header".into());
        }
        let seed = lines
            .next()
            .and_then(unhex)
            .ok_or("the second line is not hex")?;
        if lines.any(|l| !l.trim().is_empty()) {
            return Err("extra lines after the key".into());
        }
        let seed: [u8; 32] = seed
            .try_into()
            .map_err(|v: Vec<u8>| format!("the key is {} bytes, not 32", v.len()))?;
        Ok(Self::from_seed(seed))
    }

    pub fn public_key(&self) -> [u8; 32] {
        self.key.verifying_key().to_bytes()
    }

    pub fn public_key_hex(&self) -> String {
        hex(&self.public_key())
    }

    pub fn sign(&self, message: &[u8]) -> [u8; SIGNATURE_LEN] {
        self.key.sign(message).to_bytes()
    }
}

/// Warns (tracing `warn`, naming the path and the mode) when a file holding secrets or the
/// root of trust is readable or writable by group or others.
pub fn warn_if_shared(path: &Path, what: &str) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if let Ok(meta) = std::fs::metadata(path) {
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                tracing::warn!(
                    path = %path.display(),
                    mode = %format!("{mode:04o}"),
                    "the {what} file {} is mode {mode:04o}: group or others may read or write \
                     it; chmod 600 it",
                    path.display()
                );
            }
        }
    }
    #[cfg(not(unix))]
    let _ = (path, what);
}

fn verifying_key(public_key: &[u8; 32]) -> Result<VerifyingKey, VerifyError> {
    VerifyingKey::from_bytes(public_key).map_err(|_| VerifyError::BadKey)
}

/// Checks a signature over `message` with a public key. An all-zero signature (the unsigned form
/// of a set) is refused before any arithmetic: it could not verify anyway (its `s = 0` and
/// small-order `R` would need `[k]A = -R`, which a key of prime order never gives), and firmware
/// is told to make the same check first (docs/firmware-format.md).
pub fn verify(
    public_key: &[u8; 32],
    message: &[u8],
    signature: &[u8; SIGNATURE_LEN],
) -> Result<(), VerifyError> {
    if signature.iter().all(|&b| b == 0) {
        return Err(VerifyError::Unsigned);
    }
    verifying_key(public_key)?
        .verify(message, &Signature::from_bytes(signature))
        .map_err(|_| VerifyError::BadSignature)
}

/// Decodes a signed binary set and checks its signature: what firmware does with the bytes.
pub fn verify_binary(public_key: &[u8; 32], bytes: &[u8]) -> Result<FirmwareSet, VerifyError> {
    let set = firmware::decode(bytes)?;
    let (canonical, signature) =
        firmware::split_signature(bytes).ok_or(DecodeError::TooShort(bytes.len()))?;
    verify(public_key, canonical, signature)?;
    Ok(set)
}

/// Rebuilds the canonical bytes from a set's fields (e.g. parsed from the JSON fetch) and checks
/// the signature the JSON carries.
pub fn verify_fields(
    public_key: &[u8; 32],
    set: &FirmwareSet,
    signature: &[u8; SIGNATURE_LEN],
) -> Result<(), VerifyError> {
    let canonical = firmware::encode_unsigned(set).map_err(|_| VerifyError::BadSignature)?;
    verify(public_key, &canonical, signature)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_file_is_created_with_mode_0600_and_loaded_back_the_same() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/key");
        let a = Keypair::load_or_create(&path).unwrap();
        let b = Keypair::load_or_create(&path).unwrap();
        assert_eq!(a.public_key(), b.public_key());
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
    }

    #[test]
    fn a_corrupt_key_file_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("key");
        std::fs::write(&path, "gyrocal-ed25519-secret-key-v1\nzz\n").unwrap();
        let e = Keypair::load_or_create(&path).unwrap_err();
        assert!(matches!(e, KeyError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("corrupt"), "{e}");
        std::fs::write(&path, "hello").unwrap();
        assert!(matches!(
            Keypair::load_or_create(&path),
            Err(KeyError::Corrupt { .. })
        ));
    }

    #[test]
    fn an_all_zero_signature_never_verifies_even_unchecked() {
        let zero = [0u8; SIGNATURE_LEN];
        for _ in 0..64 {
            let key = Keypair::generate().unwrap();
            for message in [&b""[..], b"abc", &[0u8; 300][..]] {
                assert_eq!(
                    verify(&key.public_key(), message, &zero),
                    Err(VerifyError::Unsigned)
                );
                // Without the early check, the curve arithmetic refuses it too (lenient and
                // strict verification alike).
                let vk = VerifyingKey::from_bytes(&key.public_key()).unwrap();
                let sig = Signature::from_bytes(&zero);
                assert!(vk.verify(message, &sig).is_err());
                assert!(vk.verify_strict(message, &sig).is_err());
            }
        }
    }

    #[test]
    fn signatures_verify_with_the_public_key_and_fail_for_another_message() {
        let key = Keypair::generate().unwrap();
        let sig = key.sign(b"abc");
        assert_eq!(verify(&key.public_key(), b"abc", &sig), Ok(()));
        assert_eq!(
            verify(&key.public_key(), b"abd", &sig),
            Err(VerifyError::BadSignature)
        );
        let other = Keypair::generate().unwrap();
        assert_eq!(
            verify(&other.public_key(), b"abc", &sig),
            Err(VerifyError::BadSignature)
        );
    }
}
