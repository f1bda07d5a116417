//! What may be signed: only a version that passed its acceptance limits.
//!
//! [`Accepted`] is parsed from a stored version's status, and the one signing function
//! ([`Service::sign`]) takes nothing else, so no route can sign a rejected version: the device
//! fetch ([`super::cache::CachedActive::render`]) and the dashboard's binary download alike go
//! through it. An *inactive* version that passed its limits is accepted too: a device is given
//! the active one, but an accepted set is one a device may hold (a roll-back makes it active
//! again), so its signed download is legitimate.
//!
//! A rejected version has only [`unsigned_binary`]: the binary form with its signature field
//! all zeros, which no device accepts ([`crate::signing::verify`] refuses an all-zero signature
//! before any arithmetic, and docs/firmware-format.md tells firmware to do the same). Which
//! route signs and which does not is listed in docs/firmware-format.md ("Which routes sign").

use super::Service;
use super::error::ServiceError;
use crate::calib::coefficients::CoefficientSet;
use crate::firmware::{self, FirmwareSet, SIGNATURE_LEN};
use crate::store::{StoreError, Version};

/// A version that passed its acceptance limits (active or inactive): the only thing
/// [`Service::sign`] signs. Built only by [`Accepted::of`], from the version's own status.
#[derive(Clone, Copy, Debug)]
pub struct Accepted<'a>(&'a Version);

/// The version given to [`Accepted::of`] was rejected by its limits.
#[derive(Debug)]
pub struct Rejected<'a>(pub &'a Version);

impl<'a> Accepted<'a> {
    /// `v` if it passed its limits; its rejection otherwise.
    pub fn of(v: &'a Version) -> Result<Self, Rejected<'a>> {
        match v.rejected_reasons {
            None => Ok(Accepted(v)),
            Some(_) => Err(Rejected(v)),
        }
    }

    pub fn version(&self) -> &'a Version {
        self.0
    }
}

impl Rejected<'_> {
    /// As a store error: a route that signs only what a device fetches (the active version)
    /// met a rejected one, which the store never makes active; the row is corrupt.
    pub fn as_corrupt(&self) -> ServiceError {
        StoreError::Corrupt {
            table: "coefficient_sets",
            column: "rejected_reasons",
            key: format!("serial {:?} version {}", self.0.serial, self.0.version),
            reason: "the active version is rejected by its limits; it is never signed".into(),
        }
        .into()
    }
}

/// The coefficient set of a stored version, parsed from its JSON; a set that does not parse is
/// corrupt data, named by its row.
pub fn stored_set(v: &Version) -> Result<CoefficientSet, ServiceError> {
    serde_json::from_str(&v.coefficients_json).map_err(|e| {
        StoreError::Corrupt {
            table: "coefficient_sets",
            column: "coefficients_json",
            key: format!("serial {:?} version {}", v.serial, v.version),
            reason: format!("not a coefficient set: {e}"),
        }
        .into()
    })
}

/// The canonical bytes (docs/firmware-format.md) of a stored version: its binary form without
/// the signature.
fn canonical(v: &Version) -> Result<Vec<u8>, ServiceError> {
    let set = stored_set(v)?;
    let number = u32::try_from(v.version).map_err(|_| StoreError::Corrupt {
        table: "coefficient_sets",
        column: "version",
        key: format!("serial {:?} version {}", v.serial, v.version),
        reason: "exceeds u32".into(),
    })?;
    firmware::encode_unsigned(&FirmwareSet::from_set(&v.serial, number, &set))
        .map_err(|e| ServiceError::internal("the binary form of a coefficient set", e))
}

/// The binary form of any version with its signature field all zeros: for QA to read a
/// rejected set, in a form that no device accepts.
pub fn unsigned_binary(v: &Version) -> Result<Vec<u8>, ServiceError> {
    let mut bytes = canonical(v)?;
    bytes.extend_from_slice(&[0u8; SIGNATURE_LEN]);
    Ok(bytes)
}

impl Service {
    /// The signed binary form of an accepted version (docs/firmware-format.md): the one place a
    /// set is signed, for the device fetch and the dashboard's download alike.
    pub fn sign(&self, accepted: Accepted<'_>) -> Result<Vec<u8>, ServiceError> {
        signed_binary(accepted, &self.signing_key)
    }

    /// The public half of the signing key (what `/api/v1/signing-key` serves).
    pub fn public_key(&self) -> [u8; 32] {
        self.signing_key.public_key()
    }
}

/// [`Service::sign`] with the key at hand (the cache renders with the service's key).
pub(super) fn signed_binary(
    accepted: Accepted<'_>,
    key: &crate::signing::Keypair,
) -> Result<Vec<u8>, ServiceError> {
    let mut bytes = canonical(accepted.0)?;
    let signature = key.sign(&bytes);
    bytes.extend_from_slice(&signature);
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::fit::fit;
    use crate::calib::settings::FitSettings;
    use crate::calib::simulator::{DeviceModel, SessionPlan, simulate};
    use crate::calib::steps::from_samples;
    use crate::service::cache::CachedActive;
    use crate::signing::{Keypair, VerifyError, verify_binary};
    use crate::store::{ActiveVersion, AxisRms};

    fn version(rejected: bool) -> Version {
        let plan = SessionPlan {
            samples_per_step: 50,
            ..SessionPlan::default()
        };
        let steps = from_samples(simulate(&DeviceModel::paper(), &plan));
        let set = fit(&steps, &FitSettings::default()).unwrap().coefficients;
        let rms = AxisRms {
            rms_raw_dps: 1.0,
            rms_stage1_dps: 0.1,
            rms_stage2_dps: 0.05,
            reduction_pct: 50.0,
        };
        Version {
            serial: "SIGN-1".into(),
            version: 3,
            session_id: 1,
            created_at: "2026-12-24T00:00:00.000Z".into(),
            created_by: "test".into(),
            active: !rejected,
            algorithm_version: set.algorithm_version.clone(),
            coefficients_json: serde_json::to_string(&set).unwrap(),
            rms: [rms; 3],
            rejected_reasons: rejected.then(|| vec!["axis x: stage-2 RMS too large".into()]),
            judged_model: Some("MG-300".into()),
        }
    }

    #[test]
    fn only_an_accepted_version_is_signed_and_a_rejected_one_only_zeroed() {
        let key = Keypair::generate().unwrap();
        let accepted = version(false);
        let signed = signed_binary(Accepted::of(&accepted).unwrap(), &key).unwrap();
        assert_eq!(
            verify_binary(&key.public_key(), &signed).unwrap().version,
            3
        );

        let rejected = version(true);
        let Err(refused) = Accepted::of(&rejected) else {
            panic!("a rejected version is not Accepted");
        };
        let unsigned = unsigned_binary(refused.0).unwrap();
        // The same canonical bytes, the signature all zeros: decodable, never accepted.
        assert_eq!(unsigned[..unsigned.len() - 64], signed[..signed.len() - 64]);
        assert!(unsigned[unsigned.len() - 64..].iter().all(|&b| b == 0));
        assert_eq!(
            verify_binary(&key.public_key(), &unsigned),
            Err(VerifyError::Unsigned)
        );
        assert!(crate::firmware::decode(&unsigned).is_ok());
    }

    #[test]
    fn the_device_fetch_refuses_to_render_a_rejected_active_version() {
        let key = Keypair::generate().unwrap();
        // What only corrupt data could hold (the store never activates a rejected version).
        let mut v = version(true);
        v.active = true;
        let e = CachedActive::render(
            &ActiveVersion {
                version: v,
                generation: 1,
            },
            &key,
        )
        .err()
        .expect("refused");
        assert!(e.to_string().contains("never signed"), "{e}");
        let ok = CachedActive::render(
            &ActiveVersion {
                version: version(false),
                generation: 1,
            },
            &key,
        );
        assert!(ok.is_ok());
    }
}
