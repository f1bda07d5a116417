//! Signed coefficient sets: the JSON fetch and the binary form both verify with the public key
//! from `/api/v1/signing-key` alone, and one altered byte makes them fail.

use crate::support::{TestApp, session_csv, spawn_app, spawn_app_in};
use gyrocal::calib::coefficients::CoefficientSet;
use gyrocal::firmware::{self, FirmwareSet};
use gyrocal::signing::{self, VerifyError};

async fn public_key(app: &TestApp) -> [u8; 32] {
    let doc = app.json("/signing-key").await;
    assert_eq!(doc["algorithm"], "ed25519");
    assert_eq!(doc["canonical_form"], "gyrocal-binary/1");
    gyrocal::hex::decode(doc["public_key"].as_str().unwrap())
        .unwrap()
        .try_into()
        .unwrap()
}

async fn fetch(app: &TestApp, serial: &str, accept: Option<&str>) -> reqwest::Response {
    let mut req = app
        .client
        .get(app.api(&format!("/devices/{serial}/coefficients")));
    if let Some(accept) = accept {
        req = req.header("accept", accept);
    }
    req.send().await.unwrap()
}

/// What firmware that takes JSON does: rebuild the canonical bytes from the fields.
fn fields_of(doc: &serde_json::Value) -> (FirmwareSet, [u8; 64]) {
    let set: CoefficientSet = serde_json::from_value(doc["coefficients"].clone()).unwrap();
    let fields = FirmwareSet::from_set(
        doc["serial"].as_str().unwrap(),
        doc["version"].as_u64().unwrap() as u32,
        &set,
    );
    let signature = gyrocal::hex::decode(doc["signature"]["value"].as_str().unwrap())
        .unwrap()
        .try_into()
        .unwrap();
    (fields, signature)
}

#[tokio::test]
async fn a_signed_set_verifies_and_a_tampered_one_does_not() {
    let app = spawn_app().await;
    assert_eq!(
        app.upload_csv("SIG-1", session_csv(1), "").await.status(),
        201
    );
    let key = public_key(&app).await;

    // JSON: rebuild the canonical bytes from the fields and check the signature.
    let r = fetch(&app, "SIG-1", None).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/json");
    assert_eq!(r.headers()["vary"], "accept");
    let json_etag = r.headers()["etag"].to_str().unwrap().to_string();
    let doc: serde_json::Value = r.json().await.unwrap();
    assert_eq!(doc["signature"]["algorithm"], "ed25519");
    let (fields, signature) = fields_of(&doc);
    assert_eq!(signing::verify_fields(&key, &fields, &signature), Ok(()));
    // One altered value (the last bit of bias[0]) or one altered signature byte fails.
    let mut altered = fields.clone();
    altered.bias[0] = f64::from_bits(altered.bias[0].to_bits() ^ 1);
    assert_eq!(
        signing::verify_fields(&key, &altered, &signature),
        Err(VerifyError::BadSignature)
    );
    let mut bad_signature = signature;
    bad_signature[10] ^= 0x01;
    assert_eq!(
        signing::verify_fields(&key, &fields, &bad_signature),
        Err(VerifyError::BadSignature)
    );

    // Binary: the same canonical bytes, the signature at the end.
    let r = fetch(&app, "SIG-1", Some("application/octet-stream")).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/octet-stream");
    assert_eq!(r.headers()["vary"], "accept");
    let bin_etag = r.headers()["etag"].to_str().unwrap().to_string();
    assert_ne!(bin_etag, json_etag, "each representation has its own ETag");
    let bytes = r.bytes().await.unwrap().to_vec();
    let decoded = signing::verify_binary(&key, &bytes).expect("the binary form verifies");
    assert_eq!(decoded, fields, "binary and JSON carry the same set");
    let (canonical, binary_signature) = firmware::split_signature(&bytes).unwrap();
    assert_eq!(canonical, firmware::encode_unsigned(&fields).unwrap());
    assert_eq!(binary_signature, &signature, "one signature for both forms");

    // Every single-byte alteration is caught: by the decoder (magic, version, length, CRC) or
    // by the signature.
    for at in 0..bytes.len() {
        let mut tampered = bytes.clone();
        tampered[at] ^= 0x01;
        assert!(
            signing::verify_binary(&key, &tampered).is_err(),
            "flipping a bit of byte {at} is detected"
        );
    }
    // A CRC recomputed by the attacker does not help: the signature still fails.
    let mut tampered = bytes.clone();
    tampered[120] ^= 0x01;
    let crc_at = tampered.len() - 68;
    let crc = crc32fast::hash(&tampered[..crc_at]);
    tampered[crc_at..crc_at + 4].copy_from_slice(&crc.to_le_bytes());
    assert!(firmware::decode(&tampered).is_ok());
    assert_eq!(
        signing::verify_binary(&key, &tampered),
        Err(VerifyError::BadSignature)
    );
    app.stop().await;
}

#[tokio::test]
async fn each_representation_revalidates_with_its_own_etag() {
    let app = spawn_app().await;
    assert_eq!(
        app.upload_csv("SIG-2", session_csv(2), "").await.status(),
        201
    );
    let bin = fetch(&app, "SIG-2", Some("application/octet-stream")).await;
    let bin_etag = bin.headers()["etag"].to_str().unwrap().to_string();
    let json = fetch(&app, "SIG-2", None).await;
    let json_etag = json.headers()["etag"].to_str().unwrap().to_string();
    let get = |accept: &'static str, etag: String| {
        app.client
            .get(app.api("/devices/SIG-2/coefficients"))
            .header("accept", accept)
            .header("if-none-match", etag)
            .send()
    };
    let r = get("application/octet-stream", bin_etag.clone())
        .await
        .unwrap();
    assert_eq!(r.status(), 304);
    assert_eq!(r.headers()["vary"], "accept");
    // The binary ETag does not validate the JSON body, nor the other way round.
    assert_eq!(
        get("application/json", bin_etag).await.unwrap().status(),
        200
    );
    assert_eq!(
        get("application/octet-stream", json_etag.clone())
            .await
            .unwrap()
            .status(),
        200
    );
    assert_eq!(
        get("application/json", json_etag).await.unwrap().status(),
        304
    );
    app.stop().await;
}

#[tokio::test]
async fn the_signing_key_is_kept_across_restarts() {
    let app = spawn_app().await;
    assert_eq!(
        app.upload_csv("SIG-3", session_csv(3), "").await.status(),
        201
    );
    let key = public_key(&app).await;
    let before = fetch(&app, "SIG-3", Some("application/octet-stream"))
        .await
        .bytes()
        .await
        .unwrap();
    let dir = app.stop().await;
    let key_file = dir.path().join("gyrocal-signing.key");
    assert!(key_file.exists(), "the key is created beside the database");
    let app = spawn_app_in(dir, gyrocal::http::DEFAULT_BODY_LIMIT).await;
    assert_eq!(public_key(&app).await, key);
    let after = fetch(&app, "SIG-3", Some("application/octet-stream"))
        .await
        .bytes()
        .await
        .unwrap();
    assert_eq!(before, after, "Ed25519 is deterministic: the same bytes");
    app.stop().await;
}

#[tokio::test]
async fn a_corrupt_signing_key_file_stops_startup_with_a_clear_error() {
    let dir = tempfile::TempDir::new().unwrap();
    std::fs::write(dir.path().join("gyrocal-signing.key"), "not a key\n").unwrap();
    let database = format!("sqlite://{}", dir.path().join("gyrocal.db").display());
    let config = gyrocal::server::ServerConfig::new("127.0.0.1:0".parse().unwrap(), database);
    let Err(e) = gyrocal::server::Server::bind(&config).await else {
        panic!("a corrupt key must not start the server");
    };
    let message = e.to_string();
    assert!(
        message.contains("gyrocal-signing.key") && message.contains("corrupt"),
        "{message}"
    );
}
