//! Nothing is signed that a device must not accept: every route that returns a version, walked
//! for every status (active, inactive, rejected), against the real server.
//!
//! - The API routes come from the served OpenAPI document: every operation whose success
//!   response carries a version (a schema reaching `VersionStatus`, `CoefficientSetDoc` or
//!   `SignatureDoc`, or a binary body) must be in [`WALKED_API`] and say in its description
//!   whether it signs ("Signing: ..."), or this test fails naming it.
//! - The dashboard's routes come from the version page's own links: every link under the
//!   version (and the raw session) must be one this test walks.
//! - The CLI's one command that emits a set (`gyrocal fit`) prints it unsigned.
//!
//! Accepted versions (active or inactive) are signed where a route signs, and the signature
//! verifies against `/api/v1/signing-key`; a rejected one is never: its JSON has no `signature`
//! member, its binary form's signature is all zeros and does not verify, and its names say so.

use crate::support::{BIN, TestApp, session_csv, signing_key, spawn_app};
use gyrocal::auth::Role;
use gyrocal::firmware;
use gyrocal::signing::{self, VerifyError};
use reqwest::StatusCode;
use reqwest::header::{CACHE_CONTROL, CONTENT_DISPOSITION, CONTENT_TYPE, COOKIE, SET_COOKIE};
use serde_json::{Value, json};
use std::collections::BTreeSet;

const MODEL: &str = "MG-WALK";
const SERIAL: &str = "WALK-A";
/// A device whose only version is rejected: nothing to fetch.
const ONLY_REJECTED: &str = "WALK-R";

/// The API operations this test walks (by operationId).
const WALKED_API: &[&str] = &[
    "active",
    "list_versions",
    "get_version",
    "activate",
    "upload",
    "refit",
    "rms_history",
];

/// The dashboard files and pages of a version this test walks (the last path segment).
const WALKED_VERSION_LINKS: &[&str] = &["certificate", "coefficients.json", "coefficients.bin"];
/// What else the dashboard links under a version: the activation (its confirmation page and
/// form, no set) and the comparison (figures, no set).
const OTHER_VERSION_LINKS: &[&str] = &["activate", "compare"];

/// Schemas whose presence in a response means it carries a version (or part of one).
const VERSION_SCHEMAS: &[&str] = &["VersionStatus", "CoefficientSetDoc", "SignatureDoc"];

fn schema_reaches(spec: &Value, schema: &Value, seen: &mut BTreeSet<String>) -> bool {
    match schema {
        Value::Object(map) => {
            if let Some(Value::String(r)) = map.get("$ref") {
                let name = r.rsplit('/').next().unwrap_or("").to_string();
                if VERSION_SCHEMAS.contains(&name.as_str()) {
                    return true;
                }
                if !seen.insert(name.clone()) {
                    return false;
                }
                return schema_reaches(spec, &spec["components"]["schemas"][&name], seen);
            }
            map.values().any(|v| schema_reaches(spec, v, seen))
        }
        Value::Array(items) => items.iter().any(|v| schema_reaches(spec, v, seen)),
        _ => false,
    }
}

/// `(operationId, description)` of every operation whose 2xx responses carry a version.
fn operations_carrying_versions(spec: &Value) -> Vec<(String, String)> {
    let mut found = Vec::new();
    for (_, item) in spec["paths"].as_object().expect("paths") {
        for (_, op) in item.as_object().expect("a path item") {
            let Some(responses) = op["responses"].as_object() else {
                continue;
            };
            let carries = responses
                .iter()
                .filter(|(code, _)| code.starts_with('2'))
                .filter_map(|(_, r)| r["content"].as_object())
                .flat_map(|content| content.iter())
                .any(|(media, c)| {
                    media == "application/octet-stream"
                        || schema_reaches(spec, &c["schema"], &mut BTreeSet::new())
                });
            if carries {
                found.push((
                    op["operationId"]
                        .as_str()
                        .expect("an operationId")
                        .to_string(),
                    op["description"].as_str().unwrap_or("").to_string(),
                ));
            }
        }
    }
    found
}

/// No member named `signature` anywhere in `v`.
fn has_no_signature(v: &Value) -> bool {
    match v {
        Value::Object(map) => !map.contains_key("signature") && map.values().all(has_no_signature),
        Value::Array(items) => items.iter().all(has_no_signature),
        _ => true,
    }
}

fn headers_say_not_stored(r: &reqwest::Response, what: &str) {
    assert_eq!(
        r.headers()
            .get("x-content-type-options")
            .and_then(|v| v.to_str().ok()),
        Some("nosniff"),
        "{what}: nosniff"
    );
    assert_eq!(
        r.headers().get(CACHE_CONTROL).and_then(|v| v.to_str().ok()),
        Some("no-store"),
        "{what}: no-store"
    );
}

async fn put_limits(app: &TestApp, limits: Value) {
    let r = app
        .client
        .put(app.api(&format!("/models/{MODEL}/limits")))
        .json(&limits)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200, "limits of {MODEL}");
}

async fn upload(app: &TestApp, serial: &str, seed: u64) -> Value {
    let r = app
        .upload_csv(serial, session_csv(seed), &format!("?model={MODEL}"))
        .await;
    assert_eq!(r.status(), 201, "upload for {serial}");
    r.json().await.unwrap()
}

async fn refit(app: &TestApp, upload: &Value) -> Value {
    let r = app
        .client
        .post(app.refit_url(upload))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "refit");
    r.json().await.unwrap()
}

/// An upload's or refit's result: it names the version and its status, and carries no set.
fn result_unsigned(result: &Value, status: &str) {
    assert_eq!(result["status"], status, "{result}");
    assert!(result.get("coefficients").is_none(), "{result}");
    assert!(has_no_signature(result), "{result}");
}

/// A dashboard session's cookie (a qa token, signed in through the form).
async fn signed_in(app: &TestApp) -> (reqwest::Client, String) {
    let token = app.token(Role::Qa, "walk-qa", None).await;
    let client = reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap();
    let r = client
        .post(app.url("/ui/login"))
        .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
        .body(format!("token={token}"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::SEE_OTHER);
    let cookie = r.headers()[SET_COOKIE]
        .to_str()
        .unwrap()
        .split(';')
        .next()
        .unwrap()
        .to_string();
    (client, cookie)
}

/// The `href`s of a page (maud writes them double-quoted, `&` as `&amp;`).
fn hrefs(html: &str) -> Vec<String> {
    html.split("href=\"")
        .skip(1)
        .filter_map(|rest| rest.split('"').next())
        .map(|h| h.replace("&amp;", "&"))
        .collect()
}

#[tokio::test]
async fn every_route_that_returns_a_set_signs_it_only_when_it_passed_its_limits() {
    let app = spawn_app().await;
    let key = signing_key(&app.url("")).await;

    // The list of API routes is the spec's: a route that carries a version and is not walked
    // here, or does not say whether it signs, fails.
    let spec = app.json("/openapi.json").await;
    let carrying = operations_carrying_versions(&spec);
    let walked: BTreeSet<&str> = WALKED_API.iter().copied().collect();
    let listed: BTreeSet<&str> = carrying.iter().map(|(id, _)| id.as_str()).collect();
    assert_eq!(
        listed, walked,
        "the routes whose responses carry a version (left) are the ones walked here (right)"
    );
    for (id, description) in &carrying {
        assert!(
            description.contains("Signing: "),
            "{id} does not state whether it signs: {description:?}"
        );
    }
    let statement = |id: &str| {
        carrying
            .iter()
            .find(|(i, _)| i == id)
            .map(|(_, d)| d.clone())
            .unwrap()
    };
    assert!(statement("active").contains("Signing: signed"));
    for id in WALKED_API.iter().filter(|id| **id != "active") {
        assert!(statement(id).contains("Signing: not signed"), "{id}");
    }

    // Every status, by every route that makes one: v1 and v2 uploaded, v3 a refit (all within
    // the limits), then the limits tightened so that v4 (an upload) and v5 (a refit) are
    // rejected, and v2 activated again: v2 active, v1 and v3 inactive, v4 and v5 rejected.
    put_limits(&app, json!({"max_rms_stage2_dps": 10.0})).await;
    let first = upload(&app, SERIAL, 1).await;
    result_unsigned(&first, "active");
    result_unsigned(&upload(&app, SERIAL, 2).await, "active");
    result_unsigned(&refit(&app, &first).await, "active");
    put_limits(&app, json!({"max_rms_stage2_dps": 1e-9})).await;
    let rejected = upload(&app, SERIAL, 3).await;
    result_unsigned(&rejected, "rejected");
    assert_eq!(rejected["version"], 4);
    result_unsigned(&refit(&app, &rejected).await, "rejected");
    let r = app
        .client
        .post(app.api(&format!(
            "/devices/{SERIAL}/coefficients/versions/2/activate"
        )))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let activated: Value = r.json().await.unwrap();
    result_unsigned(&activated, "active");
    let r = app
        .client
        .post(app.api(&format!(
            "/devices/{SERIAL}/coefficients/versions/4/activate"
        )))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 409, "a rejected version is never activated");
    result_unsigned(&upload(&app, ONLY_REJECTED, 4).await, "rejected");
    let statuses = [
        (1, "inactive"),
        (2, "active"),
        (3, "inactive"),
        (4, "rejected"),
        (5, "rejected"),
    ];

    // The device fetch: the active version, signed in both forms; a device with only a
    // rejected version has nothing to fetch.
    let r = app.get(&format!("/devices/{SERIAL}/coefficients")).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()[CACHE_CONTROL], "private, no-cache");
    assert_eq!(r.headers()["x-content-type-options"], "nosniff");
    let fetched: Value = r.json().await.unwrap();
    assert_eq!(fetched["version"], 2);
    assert_eq!(fetched["status"], "active");
    crate::support::verify_fetched(&key, &fetched);
    let r = app
        .client
        .get(app.api(&format!("/devices/{SERIAL}/coefficients")))
        .header("accept", "application/octet-stream")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let fetched_bin = r.bytes().await.unwrap().to_vec();
    assert_eq!(
        signing::verify_binary(&key, &fetched_bin).unwrap().version,
        2
    );
    for accept in ["application/json", "application/octet-stream"] {
        let r = app
            .client
            .get(app.api(&format!("/devices/{ONLY_REJECTED}/coefficients")))
            .header("accept", accept)
            .send()
            .await
            .unwrap();
        assert_eq!(
            r.status(),
            404,
            "{ONLY_REJECTED} ({accept}) has nothing to fetch"
        );
    }

    // The versions list and each version: never signed, whatever the status.
    let r = app
        .get(&format!("/devices/{SERIAL}/coefficients/versions"))
        .await;
    headers_say_not_stored(&r, "the versions list");
    let list: Value = r.json().await.unwrap();
    assert!(has_no_signature(&list));
    let listed: Vec<(i64, String)> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            (
                v["version"].as_i64().unwrap(),
                v["status"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(listed, statuses.map(|(n, s)| (n, s.to_string())).to_vec());
    for (n, status) in statuses {
        let r = app
            .get(&format!("/devices/{SERIAL}/coefficients/versions/{n}"))
            .await;
        assert_eq!(r.status(), 200);
        headers_say_not_stored(&r, "a version");
        let doc: Value = r.json().await.unwrap();
        assert_eq!(doc["status"], status);
        assert!(doc["coefficients"].is_object());
        assert!(has_no_signature(&doc), "version {n}: {doc}");
    }

    // The QA history, JSON and CSV: figures of every status, no set, no signature.
    let r = app.get(&format!("/qa/rms-history?serial={SERIAL}")).await;
    headers_say_not_stored(&r, "the QA history");
    let history: Value = r.json().await.unwrap();
    assert_eq!(history["total"], 5);
    assert!(has_no_signature(&history));
    let r = app
        .client
        .get(app.api(&format!("/qa/rms-history?serial={SERIAL}")))
        .header("accept", "text/csv")
        .send()
        .await
        .unwrap();
    headers_say_not_stored(&r, "the QA CSV");
    let csv = r.text().await.unwrap();
    assert!(
        csv.contains(",rejected,") && !csv.contains("signature"),
        "{csv}"
    );

    // The dashboard: the version page of each status and every file it links.
    let (client, cookie) = signed_in(&app).await;
    let get = |path: String| {
        let client = client.clone();
        let cookie = cookie.clone();
        let url = app.url(&path);
        async move { client.get(url).header(COOKIE, cookie).send().await.unwrap() }
    };
    // Every link the device page has under a version is one walked here or one without a set.
    let r = get(format!("/ui/devices/{SERIAL}")).await;
    assert_eq!(r.status(), 200);
    let device_page = r.text().await.unwrap();
    for href in hrefs(&device_page) {
        let Some(rest) = href.strip_prefix(&format!("/ui/devices/{SERIAL}/versions/")) else {
            continue;
        };
        let tail = rest.split_once('/').map_or("", |(_, t)| t);
        let tail = tail.split('?').next().unwrap_or("");
        assert!(
            tail.is_empty()
                || WALKED_VERSION_LINKS.contains(&tail)
                || OTHER_VERSION_LINKS.contains(&tail),
            "the device page links {href}, which this test does not walk"
        );
    }
    for (n, status) in statuses {
        let base = format!("/ui/devices/{SERIAL}/versions/{n}");
        let r = get(base.clone()).await;
        assert_eq!(r.status(), 200);
        let html = r.text().await.unwrap();
        let rejected = status == "rejected";
        assert_eq!(
            html.contains("REJECTED by the acceptance limits"),
            rejected,
            "v{n}"
        );
        assert_eq!(html.contains(">signed binary<"), !rejected, "v{n}");
        // Every download or page the version page links is one walked here.
        let mut linked = BTreeSet::new();
        for href in hrefs(&html) {
            if let Some(rest) = href.strip_prefix(&format!("{base}/")) {
                assert!(
                    WALKED_VERSION_LINKS.contains(&rest),
                    "v{n}'s page links {href}, which this test does not walk"
                );
                linked.insert(rest.to_string());
            }
        }
        assert_eq!(
            linked,
            WALKED_VERSION_LINKS.iter().map(|s| s.to_string()).collect(),
            "v{n}'s page links every walked file"
        );
        let name = |ext: &str| {
            let tag = if rejected { "-REJECTED-unsigned" } else { "" };
            format!("attachment; filename=\"{SERIAL}-v{n}{tag}.{ext}\"")
        };

        // JSON: never signed.
        let r = get(format!("{base}/coefficients.json")).await;
        assert_eq!(r.status(), 200);
        headers_say_not_stored(&r, "coefficients.json");
        assert_eq!(r.headers()[CONTENT_DISPOSITION], name("json").as_str());
        let doc: Value = r.json().await.unwrap();
        assert_eq!(doc["status"], status);
        assert!(has_no_signature(&doc), "v{n}");

        // Binary: signed when accepted (active or inactive), zeroed when rejected.
        let r = get(format!("{base}/coefficients.bin")).await;
        assert_eq!(r.status(), 200);
        headers_say_not_stored(&r, "coefficients.bin");
        assert_eq!(r.headers()[CONTENT_DISPOSITION], name("bin").as_str());
        let bytes = r.bytes().await.unwrap().to_vec();
        let decoded = firmware::decode(&bytes).expect("the binary form decodes");
        assert_eq!(decoded.version, n as u32);
        let (_, signature) = firmware::split_signature(&bytes).unwrap();
        if rejected {
            assert_eq!(signature, &[0u8; 64], "v{n}'s signature is zeroed");
            assert_eq!(
                signing::verify_binary(&key, &bytes),
                Err(VerifyError::Unsigned),
                "v{n} does not verify"
            );
        } else {
            assert_eq!(
                signing::verify_binary(&key, &bytes).expect("an accepted set verifies"),
                decoded
            );
        }
        if n == 2 {
            assert_eq!(
                bytes, fetched_bin,
                "the download is what the device fetches"
            );
        }

        // The certificate, or the rejection report.
        let r = get(format!("{base}/certificate")).await;
        assert_eq!(r.status(), 200);
        let html = r.text().await.unwrap();
        if rejected {
            assert!(html.contains("<h1>Rejection report</h1>"), "v{n}");
            assert!(
                html.contains(r#"class="watermark" data-text="REJECTED""#),
                "v{n}"
            );
            assert!(!html.contains("Calibration certificate"));
            assert!(!html.contains("Devices receive"));
            assert!(!html.contains("fingerprint"));
            let reasons = html.find(r#"id="reasons""#).expect("the reasons");
            assert!(
                reasons < html.find(r#"id="cert-serial""#).unwrap(),
                "reasons first"
            );
            assert!(
                html[reasons..].contains("stage-2 RMS"),
                "the stored reason is shown"
            );
        } else {
            assert!(html.contains("<h1>Calibration certificate</h1>"), "v{n}");
            assert!(!html.contains("REJECTED"));
            assert!(html.contains(r#"id="fingerprint""#));
            assert_eq!(
                html.contains("Devices receive this set signed"),
                status == "active"
            );
        }
    }

    // The CLI: `gyrocal fit` prints a set it fitted, never signed (the CLI holds no key).
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("s.csv");
    std::fs::write(&file, session_csv(1)).unwrap();
    let out = std::process::Command::new(BIN)
        .args(["fit", file.to_str().unwrap(), "--format", "json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let set: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(set["bias"].is_array() && has_no_signature(&set));
    app.stop().await;
}
