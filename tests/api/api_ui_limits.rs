//! The dashboard's limits page (`/ui/models/{model}/limits`, src/ui/pages/limits.rs) over HTTP,
//! as a browser without scripts uses it: who sees the form, who may post it, the CSRF token and
//! the origin check, field errors that write nothing, and a confirmed post that sets what
//! `GET /api/v1/models/{model}/limits` then returns (and what the next upload is judged by).
//! tests/browser/dashboard.test.mjs drives the same page in chromium.

use crate::support::{TestApp, session_csv, spawn_app};
use gyrocal::auth::Role;
use reqwest::StatusCode;
use reqwest::header::{CONTENT_TYPE, COOKIE, LOCATION, ORIGIN, SET_COOKIE};

const MODEL: &str = "MG-UI";

/// A signed-in dashboard session: its cookie and its CSRF token.
struct Session {
    client: reqwest::Client,
    cookie: String,
    csrf: String,
}

/// `application/x-www-form-urlencoded`, every byte but letters and digits escaped.
fn form(fields: &[(&str, &str)]) -> String {
    let escape = |s: &str| {
        s.bytes()
            .map(|b| {
                if b.is_ascii_alphanumeric() {
                    (b as char).to_string()
                } else {
                    format!("%{b:02X}")
                }
            })
            .collect::<String>()
    };
    fields
        .iter()
        .map(|(k, v)| format!("{}={}", escape(k), escape(v)))
        .collect::<Vec<_>>()
        .join("&")
}

fn page_path() -> String {
    format!("/ui/models/{MODEL}/limits")
}

async fn sign_in(app: &TestApp, role: Role, name: &str) -> Session {
    let token = app.token(role, name, None).await;
    let client = reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .expect("client");
    let r = client
        .post(app.url("/ui/login"))
        .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
        .body(form(&[("token", &token)]))
        .send()
        .await
        .expect("sign-in");
    assert_eq!(r.status(), StatusCode::SEE_OTHER, "{role} signs in");
    let cookie = r.headers()[SET_COOKIE]
        .to_str()
        .expect("cookie")
        .split(';')
        .next()
        .expect("name=value")
        .to_string();
    let mut session = Session {
        client,
        cookie,
        csrf: String::new(),
    };
    let (status, html) = session.get(app, &page_path()).await;
    assert_eq!(status, StatusCode::OK);
    // Every page carries the session's token (the sign-out form has it).
    let at = html.find(r#"name="csrf" value=""#).expect("a CSRF field") + 19;
    session.csrf = html[at..at + 64].to_string();
    assert!(session.csrf.bytes().all(|b| b.is_ascii_hexdigit()));
    session
}

impl Session {
    async fn get(&self, app: &TestApp, path: &str) -> (StatusCode, String) {
        let r = self
            .client
            .get(app.url(path))
            .header(COOKIE, &self.cookie)
            .send()
            .await
            .expect("GET");
        (r.status(), r.text().await.expect("body"))
    }

    async fn post(
        &self,
        app: &TestApp,
        fields: &[(&str, &str)],
        origin: Option<&str>,
    ) -> reqwest::Response {
        let mut request = self
            .client
            .post(app.url(&page_path()))
            .header(COOKIE, &self.cookie)
            .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
            .body(form(fields));
        if let Some(o) = origin {
            request = request.header(ORIGIN, o);
        }
        request.send().await.expect("POST")
    }
}

async fn limits_status(app: &TestApp) -> StatusCode {
    app.get(&format!("/models/{MODEL}/limits")).await.status()
}

#[tokio::test]
async fn a_qa_session_sees_the_limits_without_a_form_and_its_post_is_refused() {
    let app = spawn_app().await;
    let qa = sign_in(&app, Role::Qa, "quinn-qa").await;
    let (status, html) = qa.get(&app, &page_path()).await;
    assert_eq!(status, StatusCode::OK);
    assert!(html.contains("No acceptance limits are set for model MG-UI"));
    assert!(!html.contains(r#"class="limits""#), "no form for qa");
    assert!(!html.contains("Review the new limits"));
    // Its own CSRF token, confirmed: refused for the role, nothing written.
    let csrf = qa.csrf.clone();
    let r = qa
        .post(
            &app,
            &[
                ("csrf", &csrf),
                ("confirm", "yes"),
                ("max_rms_stage2_dps", "0.5"),
            ],
            None,
        )
        .await;
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    assert!(
        r.text()
            .await
            .expect("body")
            .contains("needs the role admin")
    );
    assert_eq!(limits_status(&app).await, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test]
async fn an_admin_post_needs_the_csrf_token_and_our_origin() {
    let app = spawn_app().await;
    let admin = sign_in(&app, Role::Admin, "ada-admin").await;
    let csrf = admin.csrf.clone();
    let zeros = "0".repeat(64);
    let cases = [
        ("no token", vec![], None),
        ("another token", vec![("csrf", zeros.as_str())], None),
        (
            "another origin",
            vec![("csrf", csrf.as_str())],
            Some("http://evil.example"),
        ),
    ];
    for (case, mut fields, origin) in cases {
        fields.extend([("confirm", "yes"), ("max_rms_stage2_dps", "0.5")]);
        let r = admin.post(&app, &fields, origin).await;
        assert_eq!(r.status(), StatusCode::FORBIDDEN, "{case}");
    }
    // Without a session the post goes to the sign-in page.
    let r = admin
        .client
        .post(app.url(&page_path()))
        .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
        .body(form(&[("confirm", "yes"), ("max_rms_stage2_dps", "0.5")]))
        .send()
        .await
        .expect("POST");
    assert_eq!(r.headers()[LOCATION], "/ui/login");
    assert_eq!(limits_status(&app).await, StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test]
async fn an_admin_sets_limits_after_the_confirmation_and_wrong_fields_write_nothing() {
    let app = spawn_app().await;
    let admin = sign_in(&app, Role::Admin, "ada-admin").await;
    let csrf = admin.csrf.clone();
    // Each wrong form: 400, the page names the field, nothing is written (even confirmed).
    for (fields, named) in [
        (
            vec![("max_rms_stage2_dps", "fast")],
            r#"Max stage-2 RMS, deg/s (max_rms_stage2_dps) &quot;fast&quot; is not a number"#,
        ),
        (
            vec![("max_abs_bias_dps", "-1")],
            "Max |bias|, deg/s: max_abs_bias_dps must not be negative",
        ),
        (
            vec![("min_scale_factor", "1.1"), ("max_scale_factor", "0.9")],
            "min_scale_factor 1.1 is larger than max_scale_factor 0.9",
        ),
        (
            vec![("max_nonlinearity_ppm", "inf")],
            "max_nonlinearity_ppm must be a finite number",
        ),
        (
            vec![("max_rms_stage2_dps", "1"), ("max_rms_stage2_dps", "2")],
            "(max_rms_stage2_dps) is given twice",
        ),
        (
            vec![("max_speed", "1")],
            r#"the form has no field &quot;max_speed&quot;"#,
        ),
    ] {
        let mut sent = vec![("csrf", csrf.as_str()), ("confirm", "yes")];
        sent.extend(fields);
        let r = admin.post(&app, &sent, None).await;
        assert_eq!(r.status(), StatusCode::BAD_REQUEST, "{named}");
        let html = r.text().await.expect("body");
        assert!(html.contains(named), "{named} in\n{html}");
        assert!(html.contains(r#"aria-invalid="true""#) || named.contains("no field"));
        assert_eq!(limits_status(&app).await, StatusCode::NOT_FOUND, "{named}");
    }
    // Right fields, not yet confirmed: the confirmation page, nothing written.
    let values = [
        ("max_rms_stage2_dps", "0.000001"),
        ("min_scale_factor", "0.9"),
        ("max_scale_factor", "1.1"),
        ("min_reduction_pct", "-5"),
    ];
    let mut sent = vec![("csrf", csrf.as_str())];
    sent.extend(values);
    let r = admin.post(&app, &sent, None).await;
    assert_eq!(r.status(), StatusCode::OK);
    let html = r.text().await.expect("body");
    assert!(html.contains("Set these limits for model MG-UI?"));
    assert!(html.contains(r#"name="confirm" value="yes""#));
    assert_eq!(limits_status(&app).await, StatusCode::NOT_FOUND);
    // Confirmed: set, and the browser is sent to the page, which shows them.
    sent.push(("confirm", "yes"));
    let r = admin.post(&app, &sent, None).await;
    assert_eq!(r.status(), StatusCode::SEE_OTHER);
    assert_eq!(r.headers()[LOCATION], "/ui/models/MG-UI/limits?saved=1");
    let stored = app.json(&format!("/models/{MODEL}/limits")).await;
    assert_eq!(
        stored["limits"],
        serde_json::json!({"max_rms_stage2_dps": 1e-6, "max_abs_bias_dps": null,
            "min_scale_factor": 0.9, "max_scale_factor": 1.1, "max_nonlinearity_ppm": null,
            "min_reduction_pct": -5.0})
    );
    assert_eq!(stored["updated_by"], "ada-admin");
    let (status, html) = admin.get(&app, "/ui/models/MG-UI/limits?saved=1").await;
    assert_eq!(status, StatusCode::OK);
    assert!(html.contains("The new limits are saved"));
    assert!(html.contains("0.000001"));
    assert!(html.contains("by ada-admin"));
    // The next upload of the model is judged by them: a simulated session's stage-2 RMS (about
    // 0.009 deg/s) is far above 1e-6, its scale factors (about 1.02) within 0.9..1.1.
    let r = app
        .upload_csv("UI-0001", session_csv(5), &format!("?model={MODEL}"))
        .await;
    assert_eq!(r.status(), 201);
    let upload: serde_json::Value = r.json().await.expect("json");
    assert_eq!(upload["acceptance"]["passed"], false);
    let reasons = upload["acceptance"]["reasons"].as_array().expect("reasons");
    assert!(!reasons.is_empty());
    assert!(
        reasons.iter().all(|r| r
            .as_str()
            .is_some_and(|r| r.contains("(max_rms_stage2_dps)"))),
        "{reasons:?}"
    );
    app.stop().await;
}
