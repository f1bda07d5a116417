//! The dashboard's and the API's web edges against the real server: one token's sign-in flood
//! cannot sign another token out (per-token session cap, per-token and per-address rate limits
//! answered 429 with `Retry-After`); a post without the CSRF field gets the 403 page, and a body
//! that is no form an HTML error page; every download is `nosniff` and `no-store`, assets
//! `nosniff`; `/docs` carries its Content-Security-Policy (tests/browser/dashboard.test.mjs
//! renders Swagger UI under it in chromium).

use crate::support::{Served, TestApp, create_token_cli, session_csv, spawn_app, test_database};
use gyrocal::auth::Role;
use gyrocal::service::signin::{SIGNIN_PER_ADDRESS, SIGNIN_PER_TOKEN};
use reqwest::StatusCode;
use reqwest::header::{
    CACHE_CONTROL, CONTENT_SECURITY_POLICY, CONTENT_TYPE, COOKIE, RETRY_AFTER, SET_COOKIE,
};

fn no_redirects() -> reqwest::Client {
    reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap()
}

async fn sign_in_with(app: &TestApp, client: &reqwest::Client, token: &str) -> reqwest::Response {
    client
        .post(app.url("/ui/login"))
        .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
        .body(format!("token={token}"))
        .send()
        .await
        .unwrap()
}

fn cookie_of(r: &reqwest::Response) -> String {
    r.headers()[SET_COOKIE]
        .to_str()
        .unwrap()
        .split(';')
        .next()
        .unwrap()
        .to_string()
}

async fn page(
    app: &TestApp,
    client: &reqwest::Client,
    cookie: &str,
    path: &str,
) -> reqwest::Response {
    client
        .get(app.url(path))
        .header(COOKIE, cookie)
        .send()
        .await
        .unwrap()
}

fn header(r: &reqwest::Response, name: impl reqwest::header::AsHeaderName) -> Option<&str> {
    r.headers().get(name).and_then(|v| v.to_str().ok())
}

#[tokio::test]
async fn a_qa_tokens_sign_in_flood_is_refused_with_429_and_does_not_sign_the_admin_out() {
    let app = spawn_app().await;
    let client = no_redirects();
    let admin = app.token(Role::Admin, "flood-admin", None).await;
    let r = sign_in_with(&app, &client, &admin).await;
    assert_eq!(r.status(), StatusCode::SEE_OTHER);
    let admin_cookie = cookie_of(&r);
    assert_eq!(
        page(&app, &client, &admin_cookie, "/ui/").await.status(),
        200
    );

    // The flood: as many sign-ins as the attack made in a second (it made 10,050 in
    // 11 s), one after another from one address with one qa token.
    let qa = app.token(Role::Qa, "flood-qa", None).await;
    let attempts = 1_000;
    let (mut opened, mut limited) = (0, 0);
    let started = std::time::Instant::now();
    for _ in 0..attempts {
        let r = sign_in_with(&app, &client, &qa).await;
        match r.status() {
            StatusCode::SEE_OTHER => opened += 1,
            StatusCode::TOO_MANY_REQUESTS => {
                limited += 1;
                let wait: u64 = header(&r, RETRY_AFTER)
                    .expect("Retry-After")
                    .parse()
                    .expect("seconds");
                assert!((1..=60).contains(&wait), "Retry-After {wait}");
                assert_eq!(header(&r, CONTENT_TYPE), Some("text/html; charset=utf-8"));
                assert!(r.text().await.unwrap().contains("Too many sign-ins"));
            }
            other => panic!("sign-in answered {other}"),
        }
    }
    // Only the token's burst got through, and what its bucket refilled while the flood ran
    // (one per interval: none when the flood takes under 6 s, as it does here).
    let refilled = started.elapsed().as_secs_f64() / SIGNIN_PER_TOKEN.interval.as_secs_f64();
    let most = SIGNIN_PER_TOKEN.burst as usize + refilled.ceil() as usize;
    assert!(
        opened >= SIGNIN_PER_TOKEN.burst as usize && opened <= most,
        "{opened} sign-ins opened (at most {most})"
    );
    assert_eq!(opened + limited, attempts);
    // The admin is still signed in.
    let r = page(&app, &client, &admin_cookie, "/ui/").await;
    assert_eq!(r.status(), 200, "the admin's session survived the flood");
    assert!(r.text().await.unwrap().contains("flood-admin"));
    // Past the address's burst the address is limited too, whatever the token (a wrong one
    // included: guessing is limited per address).
    assert!(attempts as u32 > SIGNIN_PER_ADDRESS.burst);
    let r = sign_in_with(&app, &client, "gyc_not-a-token").await;
    assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
    assert!(header(&r, RETRY_AFTER).is_some());
    app.stop().await;
}

#[tokio::test]
async fn posts_without_the_csrf_field_get_the_403_page_and_a_body_that_is_no_form_an_html_page() {
    let app = spawn_app().await;
    assert_eq!(
        app.upload_csv("EDGE-1", session_csv(1), "").await.status(),
        201
    );
    let client = no_redirects();
    let admin = app.token(Role::Admin, "csrf-admin", None).await;
    let cookie = cookie_of(&sign_in_with(&app, &client, &admin).await);
    for path in [
        "/ui/logout",
        "/ui/devices/EDGE-1/versions/1/activate",
        "/ui/models/MG-300/limits",
    ] {
        for body in ["", "other=1"] {
            let r = client
                .post(app.url(path))
                .header(COOKIE, &cookie)
                .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
                .body(body)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::FORBIDDEN, "POST {path} {body:?}");
            assert_eq!(header(&r, CONTENT_TYPE), Some("text/html; charset=utf-8"));
            let html = r.text().await.unwrap();
            assert!(html.contains("CSRF token does not match"), "{path}: {html}");
        }
        // A body that is not a form: the error page of its status, in HTML.
        let r = client
            .post(app.url(path))
            .header(COOKIE, &cookie)
            .header(CONTENT_TYPE, "application/json")
            .body("{}")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE, "{path}");
        assert_eq!(header(&r, CONTENT_TYPE), Some("text/html; charset=utf-8"));
    }
    // Nothing changed: still signed in, v1 still active.
    assert_eq!(page(&app, &client, &cookie, "/ui/").await.status(), 200);
    let versions = app.json("/devices/EDGE-1/coefficients/versions").await;
    assert_eq!(versions[0]["status"], "active");
    // The sign-in form without its field: refused as an unknown token, on the page.
    let r = client
        .post(app.url("/ui/login"))
        .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
        .body("")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert_eq!(header(&r, CONTENT_TYPE), Some("text/html; charset=utf-8"));
    app.stop().await;
}

#[tokio::test]
async fn downloads_are_nosniff_and_no_store_assets_nosniff_and_docs_carry_a_csp() {
    let app = spawn_app().await;
    let up = app.upload_created("EDGE-2", session_csv(2)).await;
    let client = no_redirects();
    let qa = app.token(Role::Qa, "headers-qa", None).await;
    let cookie = cookie_of(&sign_in_with(&app, &client, &qa).await);
    let session = up["session_id"].as_i64().unwrap();
    for path in [
        "/ui/devices/EDGE-2/versions/1/coefficients.json".to_string(),
        "/ui/devices/EDGE-2/versions/1/coefficients.bin".to_string(),
        "/ui/devices/EDGE-2/versions/1/certificate".to_string(),
        format!("/ui/devices/EDGE-2/sessions/{session}/raw"),
    ] {
        let r = page(&app, &client, &cookie, &path).await;
        assert_eq!(r.status(), 200, "{path}");
        assert_eq!(
            header(&r, "x-content-type-options"),
            Some("nosniff"),
            "{path}"
        );
        assert_eq!(header(&r, CACHE_CONTROL), Some("no-store"), "{path}");
    }
    for path in [
        "/devices/EDGE-2/coefficients/versions/1".to_string(),
        format!("/sessions/{session}/raw"),
        "/qa/rms-history".to_string(),
    ] {
        let r = app.get(&path).await;
        assert_eq!(r.status(), 200, "{path}");
        assert_eq!(
            header(&r, "x-content-type-options"),
            Some("nosniff"),
            "{path}"
        );
        assert_eq!(header(&r, CACHE_CONTROL), Some("no-store"), "{path}");
    }
    let r = app
        .client
        .get(app.api("/qa/rms-history"))
        .header("accept", "text/csv")
        .send()
        .await
        .unwrap();
    assert_eq!(header(&r, CACHE_CONTROL), Some("no-store"));
    assert_eq!(header(&r, "x-content-type-options"), Some("nosniff"));
    // The device fetch revalidates by its ETag instead: never a stale set from a cache.
    let r = app.get("/devices/EDGE-2/coefficients").await;
    assert_eq!(header(&r, CACHE_CONTROL), Some("private, no-cache"));
    assert_eq!(header(&r, "x-content-type-options"), Some("nosniff"));
    for asset in ["dashboard.css", "dashboard.js", "uPlot-1.6.32.min.js"] {
        let r = app
            .anonymous
            .get(app.url(&format!("/ui/assets/{asset}")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        assert_eq!(
            header(&r, "x-content-type-options"),
            Some("nosniff"),
            "{asset}"
        );
    }
    // Errors too: a browser must not sniff a problem document either.
    let r = app.get("/devices/NOPE/coefficients").await;
    assert_eq!(r.status(), 404);
    assert_eq!(header(&r, "x-content-type-options"), Some("nosniff"));
    // Swagger UI and the spec under their CSP.
    for path in [
        "/docs/",
        "/docs/swagger-initializer.js",
        "/api/v1/openapi.json",
    ] {
        let r = app.anonymous.get(app.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
        assert_eq!(
            header(&r, CONTENT_SECURITY_POLICY),
            Some(gyrocal::http::docs::CSP),
            "{path}"
        );
        assert_eq!(
            header(&r, "x-content-type-options"),
            Some("nosniff"),
            "{path}"
        );
    }
    let html = app
        .anonymous
        .get(app.url("/docs/"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    // No inline script, which the policy would block.
    assert!(!html.contains("<script>") && html.contains("<script src="));
    app.stop().await;
}

#[tokio::test]
async fn the_sign_in_limits_are_set_by_serve_flags() {
    let dir = tempfile::TempDir::new().unwrap();
    let database = test_database(dir.path()).await;
    let qa = create_token_cli(&database, "qa", "flag-qa");
    let server = Served::start_in(
        dir.path(),
        &database,
        &[
            "--signin-token-burst",
            "2",
            "--signin-token-interval",
            "3600",
        ],
    )
    .await;
    let client = no_redirects();
    let sign_in = || {
        client
            .post(server.url("/ui/login"))
            .header(CONTENT_TYPE, "application/x-www-form-urlencoded")
            .body(format!("token={qa}"))
            .send()
    };
    for _ in 0..2 {
        assert_eq!(sign_in().await.unwrap().status(), StatusCode::SEE_OTHER);
    }
    let r = sign_in().await.unwrap();
    assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
    // An hour's interval: the next one is an hour away.
    let wait: u64 = header(&r, RETRY_AFTER).unwrap().parse().unwrap();
    assert!((3590..=3600).contains(&wait), "Retry-After {wait}");
}
