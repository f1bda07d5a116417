//! Limits that cannot be escaped, and labels that cannot deceive (issue 18), end to end over
//! HTTP against the real server, on SQLite and (`scripts/with-postgres.sh`) on PostgreSQL:
//! every look-alike of the issue is refused, for models and for token names; models are
//! registered; a device of no model is "not judged", never a pass; the QA CSV carries no
//! formula cell; labels stored before the rule stay readable.

use crate::support::{TestApp, session_csv, spawn_app, spawn_app_with};
use gyrocal::auth::Role;
use serde_json::{Value, json};

/// `?name=value&...` with every value percent-encoded.
fn query(pairs: &[(&str, &str)]) -> String {
    let mut url = reqwest::Url::parse("http://x/").unwrap();
    url.query_pairs_mut().extend_pairs(pairs);
    format!("?{}", url.query().unwrap_or_default())
}

/// `/api/v1/models/{model}/{tail...}`, the model percent-encoded.
fn model_url(app: &TestApp, model: &str, tail: &[&str]) -> reqwest::Url {
    let mut url = reqwest::Url::parse(&app.api("/models")).unwrap();
    url.path_segments_mut().unwrap().push(model).extend(tail);
    url
}

/// An upload straight to the server (no helper registering the model first).
async fn upload(
    app: &TestApp,
    serial: &str,
    seed: u64,
    pairs: &[(&str, &str)],
) -> reqwest::Response {
    app.client
        .post(app.api(&format!("/devices/{serial}/sessions{}", query(pairs))))
        .header("content-type", "text/csv")
        .body(session_csv(seed))
        .send()
        .await
        .unwrap()
}

async fn problem(r: reqwest::Response, status: u16) -> Value {
    assert_eq!(r.status(), status);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    r.json().await.unwrap()
}

fn detail(doc: &Value) -> &str {
    doc["detail"].as_str().unwrap_or_default()
}

async fn no_device(app: &TestApp, serial: &str) {
    assert_eq!(
        app.get(&format!("/devices/{serial}")).await.status(),
        404,
        "{serial}"
    );
}

/// Every look-alike of the issue for `LIM-300` and `MG-300`, and the plain typo: none is judged
/// by no limits. The ones with a format character (U+200B, U+00AD) are not labels at all (400);
/// the ones that survive NFC and Cf (U+2010 for the hyphen, the typo) are unregistered models
/// (422) naming the model they look like; and none can be registered beside it.
#[tokio::test]
async fn no_look_alike_or_unregistered_model_escapes_the_limits() {
    let app = spawn_app().await;
    // LIM-300's limits reject every fit (the simulated device's stage-2 RMS is ~0.1 deg/s).
    let r = app
        .client
        .put(app.api("/models/LIM-300/limits"))
        .json(&json!({"max_rms_stage2_dps": 1e-9}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // MG-300 registered without limits; registering again changes nothing.
    let r = app.register_model("MG-300").await;
    assert_eq!(r.status(), 201);
    let first: Value = r.json().await.unwrap();
    assert_eq!(first["registered_by"], "test-admin");
    assert_eq!(first["has_limits"], false);
    let again = app.register_model("MG-300").await;
    assert_eq!(again.status(), 200);
    assert_eq!(again.json::<Value>().await.unwrap(), first);

    let models = app.json("/models").await;
    let names: Vec<(&str, bool)> = models
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["name"].as_str().unwrap(),
                m["has_limits"].as_bool().unwrap(),
            )
        })
        .collect();
    assert_eq!(names, [("LIM-300", true), ("MG-300", false)]);

    // Not labels: a format character anywhere.
    for (i, (model, hidden)) in [
        ("LIM-300\u{200B}", "U+200B"),
        ("LIM\u{AD}300", "U+00AD"),
        ("LIM\u{AD}-300", "U+00AD"),
        ("LIM-300\u{2060}", "U+2060"),
        ("\u{FEFF}LIM-300", "U+FEFF"),
    ]
    .into_iter()
    .enumerate()
    {
        let serial = format!("CF-{i}");
        let doc = problem(upload(&app, &serial, 1, &[("model", model)]).await, 400).await;
        assert!(
            detail(&doc).starts_with("model contains") && detail(&doc).contains(hidden),
            "{model:?}: {doc}"
        );
        no_device(&app, &serial).await;
        let r = app
            .client
            .put(model_url(&app, model, &[]))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400, "registering {model:?}");
    }

    // Labels, but unregistered models: 422 naming the one they look like, nothing stored.
    for (i, (model, meant)) in [
        ("LIM\u{2010}300", "LIM-300"),
        ("LIM\u{2011}300", "LIM-300"),
        ("LIM\u{2212}300", "LIM-300"),
        ("lim-300", "LIM-300"),
        ("MG300", "MG-300"),
    ]
    .into_iter()
    .enumerate()
    {
        let serial = format!("LA-{i}");
        let doc = problem(upload(&app, &serial, 2, &[("model", model)]).await, 422).await;
        assert_eq!(
            doc["type"], "urn:gyrocal:problem:unregistered-model",
            "{doc}"
        );
        assert!(
            detail(&doc).contains(&format!(
                "model {model:?} is not registered; the closest registered models: {meant:?}"
            )),
            "{model:?}: {doc}"
        );
        no_device(&app, &serial).await;
        // Nor may an admin give a device that model.
        let r = app
            .client
            .put(app.api(&format!("/devices/{serial}/model")))
            .json(&json!({ "model": model }))
            .send()
            .await
            .unwrap();
        let doc = problem(r, 422).await;
        assert!(detail(&doc).contains(meant), "{doc}");
        no_device(&app, &serial).await;
    }

    // Registering a look-alike beside the model is refused, naming it (both routes).
    for model in ["LIM\u{2010}300", "lim-300", "LIM-3OO", "L\u{406}M-300"] {
        let doc = problem(app.register_model(model).await, 409).await;
        assert!(
            detail(&doc).contains("looks like the existing model \"LIM-300\""),
            "{model:?}: {doc}"
        );
        let r = app
            .client
            .put(model_url(&app, model, &["limits"]))
            .json(&json!({"max_rms_stage2_dps": 10.0}))
            .send()
            .await
            .unwrap();
        let doc = problem(r, 409).await;
        assert!(detail(&doc).contains("\"LIM-300\""), "{model:?}: {doc}");
    }
    // The typo is another name, which an admin may register on purpose: then it is a model.
    assert_eq!(app.register_model("MG300").await.status(), 201);

    // The real model's limits judge the real model.
    let r = upload(&app, "REAL-1", 3, &[("model", "LIM-300")]).await;
    assert_eq!(r.status(), 201);
    let real: Value = r.json().await.unwrap();
    assert_eq!(real["status"], "rejected", "{real}");
    assert_eq!(real["acceptance"]["verdict"], "rejected");

    // What was refused left the registry as it was (plus MG300).
    let after: Vec<String> = app
        .json("/models")
        .await
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(after, ["LIM-300", "MG-300", "MG300"]);
    app.stop().await;
}

/// Token names: trailing white space, a zero-width space and a Cyrillic `а` are refused beside
/// `admin1`, over the API and by the CLI, so an audit actor cannot be faked.
#[tokio::test]
async fn a_token_name_cannot_look_like_another() {
    let app = spawn_app().await;
    let create = |name: &str| {
        app.client
            .post(app.api("/tokens"))
            .json(&json!({"role": "admin", "name": name}))
            .send()
    };
    assert_eq!(create("admin1").await.unwrap().status(), 201);
    for (name, status, says) in [
        ("admin1 ", 400, "white space"),
        (" admin1", 400, "white space"),
        ("admin1\u{200B}", 400, "U+200B"),
        ("adm\u{AD}in1", 400, "U+00AD"),
        (
            "\u{430}dmin1",
            409,
            "looks like the existing token \"admin1\"",
        ),
        ("Admin1", 409, "looks like the existing token \"admin1\""),
        (
            "admin\u{217C}",
            409,
            "looks like the existing token \"admin1\"",
        ),
        (".", 400, "path step"),
        ("..", 400, "path step"),
    ] {
        let doc = problem(create(name).await.unwrap(), status).await;
        assert!(detail(&doc).contains(says), "{name:?}: {doc}");
    }
    // The CLI, through the same use case.
    let out = crate::support::token_cli(
        &app.database,
        &["create", "--role", "admin", "--name", "\u{430}dmin1"],
    );
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("\"admin1\""), "{stderr}");
    // A name in another normalisation form is the same name.
    assert_eq!(create("Caf\u{e9}").await.unwrap().status(), 201);
    let doc = problem(create("Cafe\u{301}").await.unwrap(), 409).await;
    assert!(detail(&doc).contains("exists already"), "{doc}");

    let names: Vec<String> = app
        .json("/tokens")
        .await
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        names.iter().filter(|n| n.contains("dmin1")).count(),
        1,
        "{names:?}"
    );
    app.stop().await;
}

/// With `--auto-register-models` an upload registers a new model, but a look-alike of a
/// registered one is refused all the same.
#[tokio::test]
async fn auto_registration_registers_new_models_but_no_look_alike() {
    let dir = tempfile::TempDir::new().unwrap();
    let app = spawn_app_with(dir, |c| c.auto_register_models = true).await;
    let r = upload(&app, "AUTO-1", 1, &[("model", "NEW-7")]).await;
    assert_eq!(r.status(), 201);
    let models = app.json("/models").await;
    assert_eq!(models[0]["name"], "NEW-7");
    assert_eq!(models[0]["registered_by"], "test-admin");
    assert_eq!(app.json("/devices/AUTO-1").await["model"], "NEW-7");
    for (i, model) in ["new-7", "NEW\u{2010}7", "\u{39D}EW-7"]
        .into_iter()
        .enumerate()
    {
        let serial = format!("AUTO-L{i}");
        let doc = problem(upload(&app, &serial, 2, &[("model", model)]).await, 409).await;
        assert!(
            detail(&doc).contains("looks like the existing model \"NEW-7\""),
            "{model:?}: {doc}"
        );
        no_device(&app, &serial).await;
    }
    assert_eq!(app.json("/models").await.as_array().unwrap().len(), 1);
    app.stop().await;
}

/// A device of no model is "no model: not judged" wherever its verdict shows: the upload's
/// answer, the QA history and summary, the dashboard. Never a pass.
#[tokio::test]
async fn a_device_without_a_model_is_not_judged_never_passed() {
    let app = spawn_app().await;
    let r = upload(&app, "NOMODEL-1", 1, &[("station", "st-n")]).await;
    assert_eq!(r.status(), 201);
    let up: Value = r.json().await.unwrap();
    assert_eq!(up["status"], "active");
    assert_eq!(
        up["acceptance"],
        json!({"passed": false, "verdict": "not_judged", "reasons": []})
    );
    let history = app.json("/qa/rms-history?serial=NOMODEL-1").await;
    assert_eq!(history["items"][0]["verdict"], "not_judged");
    let summary = app.json("/qa/summary?station=st-n").await;
    assert_eq!(summary[0]["passed"], 0, "{summary}");
    assert_eq!(summary[0]["not_judged"], 1, "{summary}");
    assert_eq!(summary[0]["failed"], 0, "{summary}");

    // The dashboard, as a QA user sees it.
    let session = crate::support::ui_session(&app, Role::Qa, "qa-viewer").await;
    for path in [
        "/ui/devices/NOMODEL-1",
        "/ui/devices/NOMODEL-1/versions/1",
        "/ui/",
    ] {
        let html = session.page(&app, path).await;
        assert!(html.contains("no model: not judged"), "{path}: {html}");
        assert!(!html.contains("within limits"), "{path}");
        assert!(!html.contains(">PASS<"), "{path}");
    }
    app.stop().await;
}

/// The QA CSV neutralises cells a spreadsheet would run as formulas (OWASP): a leading `'`,
/// and a negative number stays a number.
#[tokio::test]
async fn the_qa_csv_has_no_formula_cells() {
    let app = spawn_app().await;
    let stations = [
        "=cmd|' /C calc'!A0",
        "@x",
        "+x",
        "-x",
        "-5",
        "+1.5",
        "plain",
    ];
    for (i, station) in stations.iter().enumerate() {
        let r = upload(
            &app,
            &format!("CSV-{i}"),
            i as u64 + 1,
            &[("station", station), ("operator", "=1+2")],
        )
        .await;
        assert_eq!(r.status(), 201, "{station}");
    }
    let r = app
        .client
        .get(app.api("/qa/rms-history?axis=x"))
        .header("accept", "text/csv")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let text = r.text().await.unwrap();
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header = reader.headers().unwrap().clone();
    let column = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (station, operator, reduction) = (
        column("station"),
        column("operator"),
        column("reduction_pct"),
    );
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    let got: Vec<&str> = rows.iter().map(|r| &r[station]).collect();
    assert_eq!(
        got,
        [
            "'=cmd|' /C calc'!A0",
            "'@x",
            "'+x",
            "'-x",
            "-5",
            "+1.5",
            "plain"
        ]
    );
    for row in &rows {
        assert_eq!(&row[operator], "'=1+2");
        // The figures are numbers as they were, a negative one included.
        row[reduction].parse::<f64>().unwrap();
    }
    // No raw cell starts with a formula character unless it is a number.
    for line in text.lines().skip(1) {
        for cell in line.split(',') {
            let cell = cell.trim_start_matches('"');
            if cell.starts_with(['=', '+', '-', '@']) {
                assert!(cell.parse::<f64>().is_ok(), "{cell:?} in {line}");
            }
        }
    }
    app.stop().await;
}

/// Labels stored before the rule (a model with a zero-width space, a station with trailing
/// white space) stay readable and listable, and the model is registered by the migration as it
/// was stored; no new upload can name it.
#[tokio::test]
async fn labels_stored_before_the_rule_stay_readable() {
    let dir = tempfile::TempDir::new().unwrap();
    let url = crate::support::test_database(dir.path()).await;
    let rows = "INSERT INTO devices (serial, model, revision, first_seen) VALUES \
        ('OLD-1', 'OLD\u{200B}-9', NULL, '2026-12-01T00:00:00.000Z'), \
        ('OLD-2', 'PLAIN-9', NULL, '2026-12-02T00:00:00.000Z');
        INSERT INTO model_limits (model, limits_json, updated_at, updated_by) VALUES \
        ('LIMITED-9', '{\"max_rms_stage2_dps\":0.3}', '2026-12-03T00:00:00.000Z', 'ops');";
    // The schema just before the models registry, with those rows.
    crate::support::database_before(&url, 20261216000003, 20261221000001, |_| rows.to_string())
        .await;
    let app = spawn_app_with(dir, |_| {}).await;
    let models: Vec<(String, String, String)> = app
        .json("/models")
        .await
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m["name"].as_str().unwrap().to_string(),
                m["registered_at"].as_str().unwrap().to_string(),
                m["registered_by"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(
        models,
        [
            (
                "LIMITED-9".into(),
                "2026-12-03T00:00:00.000Z".into(),
                "migration".into()
            ),
            (
                "OLD\u{200B}-9".into(),
                "2026-12-01T00:00:00.000Z".into(),
                "migration".into()
            ),
            (
                "PLAIN-9".into(),
                "2026-12-02T00:00:00.000Z".into(),
                "migration".into()
            ),
        ]
    );
    assert_eq!(app.json("/devices/OLD-1").await["model"], "OLD\u{200B}-9");
    assert_eq!(app.json("/devices").await.as_array().unwrap().len(), 2);
    // The old device uploads without naming a model and is judged by its own, as before.
    let r = upload(&app, "OLD-1", 1, &[]).await;
    assert_eq!(r.status(), 201);
    // Existing models keep working for new devices.
    let r = upload(&app, "NEW-OF-PLAIN", 2, &[("model", "PLAIN-9")]).await;
    assert_eq!(r.status(), 201);
    app.stop().await;
}

/// `.` and `..` are not labels: the dashboard's links would resolve elsewhere.
#[tokio::test]
async fn dot_and_dot_dot_are_not_labels() {
    let app = spawn_app().await;
    for label in [".", ".."] {
        for name in ["station", "operator", "model", "revision"] {
            let doc = problem(upload(&app, "DOT-1", 1, &[(name, label)]).await, 400).await;
            assert!(detail(&doc).contains("path step"), "{name}={label}: {doc}");
        }
    }
    no_device(&app, "DOT-1").await;
    let r = upload(&app, "DOT-1", 1, &[("station", "...")]).await;
    assert_eq!(r.status(), 201);
    app.stop().await;
}

/// The server warns at start-up of each registered model and token name stored before the
/// label rule that it refuses, naming the rule, and serves them all the same.
#[tokio::test]
async fn the_server_warns_of_stored_names_that_break_the_rule() {
    let dir = tempfile::TempDir::new().unwrap();
    let url = crate::support::test_database(dir.path()).await;
    let rows = "INSERT INTO devices (serial, model, revision, first_seen) VALUES \
        ('OLD-1', 'OLD\u{200B}-9', NULL, '2026-12-01T00:00:00.000Z'), \
        ('OLD-2', 'Cafe\u{301}', NULL, '2026-12-01T00:00:00.000Z');
        INSERT INTO api_tokens (name, role, serial_prefix, token_sha256, created_at) VALUES \
        ('old-admin ', 'admin', NULL, 'aa', '2026-12-01T00:00:00.000Z'), \
        ('fine', 'qa', NULL, 'bb', '2026-12-01T00:00:00.000Z');";
    crate::support::database_before(&url, 20261216000003, 20261221000001, |_| rows.to_string())
        .await;
    let served = crate::support::Served::start_in(dir.path(), &url, &[]).await;
    let warned: Vec<(String, String, String)> = served
        .logs()
        .iter()
        .filter(|l| {
            l["fields"]["message"]
                .as_str()
                .is_some_and(|m| m.contains("label rule"))
                || l["message"]
                    .as_str()
                    .is_some_and(|m| m.contains("label rule"))
        })
        .map(|l| {
            let field = |k: &str| {
                l[k].as_str()
                    .or(l["fields"][k].as_str())
                    .unwrap_or_default()
                    .to_string()
            };
            (field("what"), field("name"), field("reason"))
        })
        .collect();
    assert_eq!(warned.len(), 3, "{warned:?}");
    assert_eq!(warned[0].0, "model");
    assert_eq!(warned[0].1, "Cafe\u{301}");
    assert!(warned[0].2.contains("NFC"), "{warned:?}");
    assert_eq!(warned[1].1, "OLD\u{200B}-9");
    assert!(warned[1].2.contains("U+200B"), "{warned:?}");
    assert_eq!(
        warned[2],
        ("token".into(), "old-admin ".into(), warned[2].2.clone())
    );
    assert!(warned[2].2.contains("white space"), "{warned:?}");
}

/// Look-alikes registered at the same moment: exactly one wins, the others are refused naming
/// it (the check and the insert are one locked transaction on both backends). The same for
/// token names.
#[tokio::test]
async fn look_alikes_racing_to_register_leave_exactly_one() {
    let app = spawn_app().await;
    let models = [
        "RACE-1",
        "race-1",
        "RACE\u{2010}1",
        "RA\u{421}E-1",
        "RACE-l",
        "Race-1",
    ];
    let answers = futures_join(
        models
            .iter()
            .map(|m| app.client.put(model_url(&app, m, &[])).send()),
    )
    .await;
    let created: Vec<&str> = models
        .iter()
        .zip(&answers)
        .filter(|(_, s)| **s == 201)
        .map(|(m, _)| *m)
        .collect();
    assert_eq!(created.len(), 1, "{answers:?}");
    assert_eq!(
        answers.iter().filter(|s| **s == 409).count(),
        models.len() - 1,
        "{answers:?}"
    );
    assert_eq!(app.json("/models").await.as_array().unwrap().len(), 1);

    let names = ["ops1", "OPS1", "\u{43E}ps1", "ops\u{217C}", "Ops1"];
    let answers = futures_join(names.iter().map(|n| {
        app.client
            .post(app.api("/tokens"))
            .json(&json!({"role": "qa", "name": n}))
            .send()
    }))
    .await;
    assert_eq!(
        answers.iter().filter(|s| **s == 201).count(),
        1,
        "{answers:?}"
    );
    assert_eq!(
        answers.iter().filter(|s| **s == 409).count(),
        names.len() - 1,
        "{answers:?}"
    );
    app.stop().await;
}

/// The statuses of `requests`, sent at once.
async fn futures_join<F>(requests: impl Iterator<Item = F>) -> Vec<u16>
where
    F: std::future::Future<Output = reqwest::Result<reqwest::Response>> + Send + 'static,
{
    let tasks: Vec<_> = requests.map(tokio::spawn).collect();
    let mut statuses = Vec::new();
    for task in tasks {
        statuses.push(task.await.unwrap().unwrap().status().as_u16());
    }
    statuses
}

/// The spec states the label rule on the request members that are labels too (a device's model,
/// a refit's operator, a token's name), with the pattern the parser's predicates make; and that
/// pattern refuses what the server refuses.
#[test]
fn the_spec_states_the_label_rule_on_every_label_member() {
    let spec = serde_json::to_value(gyrocal::http::openapi()).unwrap();
    let pattern = gyrocal::http::extract::label_pattern();
    let schemas = &spec["components"]["schemas"];
    assert_eq!(
        schemas["ModelDoc"]["properties"]["model"]["pattern"],
        pattern
    );
    assert_eq!(
        schemas["FitOptions"]["properties"]["operator"]["pattern"],
        pattern
    );
    for shape in schemas["NewTokenDoc"]["oneOf"].as_array().unwrap() {
        assert_eq!(shape["properties"]["name"]["pattern"], pattern);
    }
    let description = schemas["ModelDoc"]["properties"]["model"]["description"]
        .as_str()
        .unwrap();
    assert!(description.contains("format (Cf"), "{description}");
    let rule = regex::Regex::new(pattern).unwrap();
    for refused in [
        "LIM-300\u{200B}",
        "LIM\u{AD}300",
        "admin1 ",
        ".",
        "..",
        "a\u{202E}b",
    ] {
        assert!(!rule.is_match(refused), "{refused:?}");
    }
    for accepted in [
        "LIM-300",
        "LIM\u{2010}300",
        "\u{430}dmin1",
        "M\u{fc}nchen",
        "...",
    ] {
        assert!(rule.is_match(accepted), "{accepted:?}");
    }
}

/// `gyrocal serve`: registration of a new model by an upload is off unless
/// `--auto-register-models` (or `GYROCAL_AUTO_REGISTER_MODELS=true`) turns it on.
#[tokio::test]
async fn the_serve_flag_and_its_variable_turn_auto_registration_on() {
    for (extra, variable, registers) in [
        (&[][..], None, false),
        (&["--auto-register-models"][..], None, true),
        (&[][..], Some("true"), true),
    ] {
        let dir = tempfile::TempDir::new().unwrap();
        let url = crate::support::test_database(dir.path()).await;
        let token = crate::support::create_token_cli(&url, "station", "st-flag");
        let env: Vec<(&str, &str)> = variable
            .map(|v| ("GYROCAL_AUTO_REGISTER_MODELS", v))
            .into_iter()
            .collect();
        let served = crate::support::Served::start_in_with_env(dir.path(), &url, extra, &env).await;
        let r = crate::support::client_with(&token)
            .post(served.api("/devices/FLAG-1/sessions?model=FLAG-M"))
            .header("content-type", "text/csv")
            .body(session_csv(1))
            .send()
            .await
            .unwrap();
        let expected = if registers { 201 } else { 422 };
        assert_eq!(r.status(), expected, "{extra:?} {variable:?}");
    }
}
