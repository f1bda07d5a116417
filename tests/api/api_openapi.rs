//! The committed OpenAPI document is the served one; Swagger UI is served.

use crate::support::spawn_app;

#[tokio::test]
async fn the_committed_spec_matches_the_served_one() {
    let app = spawn_app().await;
    let served: serde_json::Value = app.json("/openapi.json").await;
    let committed_text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json"))
            .expect("openapi/openapi.json is committed");
    let committed: serde_json::Value = serde_json::from_str(&committed_text).unwrap();
    assert!(
        served == committed,
        "openapi/openapi.json is out of date: regenerate it with `cargo run -- openapi > openapi/openapi.json`"
    );
    assert_eq!(
        committed_text,
        gyrocal::http::openapi_json(),
        "the committed file is the `gyrocal openapi` output"
    );
    app.stop().await;
}

#[test]
fn every_operation_has_a_summary_and_every_response_a_description() {
    let spec = serde_json::to_value(gyrocal::http::openapi()).unwrap();
    let paths = spec["paths"].as_object().unwrap();
    assert!(paths.len() >= 15, "{:?}", paths.keys());
    for (path, item) in paths {
        assert!(path.starts_with("/api/v1/"), "{path}");
        for (method, op) in item.as_object().unwrap() {
            assert!(
                op["summary"].as_str().is_some_and(|s| !s.is_empty()),
                "{method} {path} has a summary"
            );
            for (status, response) in op["responses"].as_object().unwrap() {
                assert!(
                    response["description"]
                        .as_str()
                        .is_some_and(|s| !s.is_empty()),
                    "{method} {path} {status} has a description"
                );
            }
        }
    }
}

#[tokio::test]
async fn swagger_ui_is_served_offline_at_docs() {
    let app = spawn_app().await;
    let r = app.client.get(app.url("/docs/")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.text().await.unwrap().contains("swagger"));
    app.stop().await;
}

/// The spec states the serial-number rule the server applies: every `serial` parameter (path
/// or query) carries the one pattern the parser matches against, and the server agrees with it
/// on both sides of each part of the rule.
#[test]
fn every_serial_parameter_carries_the_pattern_the_parser_applies() {
    use gyrocal::service::Serial;
    use gyrocal::service::values::SERIAL_PATTERN;
    let spec = serde_json::to_value(gyrocal::http::openapi()).unwrap();
    let mut seen = 0;
    for item in spec["paths"].as_object().unwrap().values() {
        for op in item.as_object().unwrap().values() {
            for p in op["parameters"].as_array().into_iter().flatten() {
                if p["name"] == "serial" {
                    assert_eq!(p["schema"]["pattern"], SERIAL_PATTERN, "{p}");
                    seen += 1;
                }
            }
        }
    }
    // Nine routes with a serial in the path; the QA history and summary as a filter.
    assert_eq!(seen, 11);
    let longest = "A".repeat(64);
    let too_long = "A".repeat(65);
    for (serial, valid) in [
        ("GYRO-0001", true),
        ("_a.b", true),
        (longest.as_str(), true),
        (too_long.as_str(), false),
        (".hidden", false),
        ("", false),
        ("a/b", false),
    ] {
        assert_eq!(Serial::parse(serial).is_ok(), valid, "{serial:?}");
    }
}
