//! Token administration through the API (`/api/v1/tokens`, admins only): what is created
//! works at once and is shown once, what is listed never carries a token's text, what is
//! revoked is refused at once by this server, and bad requests name the field.

use crate::support::{client_with, session_csv, spawn_app};
use gyrocal::auth::Role;
use serde_json::{Value, json};

#[tokio::test]
async fn an_admin_creates_lists_and_revokes_tokens_and_a_revoked_one_is_refused_at_once() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(app.api("/tokens"))
        .json(&json!({"role": "station", "name": "line-7"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    assert_eq!(r.headers()["cache-control"], "no-store");
    let created: Value = r.json().await.unwrap();
    assert_eq!(created["name"], "line-7");
    assert_eq!(created["role"], "station");
    assert!(created["revoked_at"].is_null());
    let token = created["token"].as_str().unwrap().to_string();
    assert!(token.starts_with(gyrocal::auth::TOKEN_PREFIX), "{token}");

    // It works at once, as a station.
    let station = client_with(&token);
    let upload = station
        .post(app.api("/devices/TOK-1/sessions"))
        .header("content-type", "text/csv")
        .body(session_csv(1))
        .send()
        .await
        .unwrap();
    assert_eq!(upload.status(), 201);

    // Listed, never with a token's text.
    let list = app.json("/tokens").await;
    let listed = list.as_array().unwrap();
    let line7 = listed.iter().find(|t| t["name"] == "line-7").unwrap();
    assert_eq!(line7["id"], created["id"]);
    assert!(
        !list.to_string().contains(&token),
        "a token's text in the list"
    );
    assert!(listed.iter().all(|t| t.get("token").is_none()));

    // Revoked: this server refuses it on the very next request (it forgot its lookups).
    let r = app
        .client
        .delete(app.api("/tokens/line-7"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let revoked: Value = r.json().await.unwrap();
    assert!(revoked["revoked_at"].is_string(), "{revoked}");
    let refused = station
        .get(app.api("/devices/TOK-1/sessions"))
        .send()
        .await
        .unwrap();
    assert_eq!(refused.status(), 401);
    // Revoking again changes nothing; an unknown name is 404.
    let again: Value = app
        .client
        .delete(app.api("/tokens/line-7"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(again["revoked_at"], revoked["revoked_at"]);
    let unknown = app
        .client
        .delete(app.api("/tokens/nobody"))
        .send()
        .await
        .unwrap();
    assert_eq!(unknown.status(), 404);
    // Not the token the request is signed with: that would lock the last admin out.
    let own = app
        .client
        .delete(app.api("/tokens/test-admin"))
        .send()
        .await
        .unwrap();
    assert_eq!(own.status(), 409);
    assert_eq!(
        app.get("/tokens").await.status(),
        200,
        "the admin token still works"
    );
    app.stop().await;
}

#[tokio::test]
async fn only_admins_manage_tokens() {
    let app = spawn_app().await;
    for role in [Role::Qa, Role::Station, Role::Device] {
        let name = format!("not-admin-{}", role.as_str());
        let client = match role {
            Role::Device => client_with(&app.token(role, &name, Some("X")).await),
            _ => app.client_as(role, &name).await,
        };
        let list = client.get(app.api("/tokens")).send().await.unwrap();
        assert_eq!(list.status(), 403, "{role:?} lists tokens");
        let create = client
            .post(app.api("/tokens"))
            .json(&json!({"role": "admin", "name": format!("{name}-escalated")}))
            .send()
            .await
            .unwrap();
        assert_eq!(create.status(), 403, "{role:?} creates a token");
        let revoke = client
            .delete(app.api("/tokens/test-admin"))
            .send()
            .await
            .unwrap();
        assert_eq!(revoke.status(), 403, "{role:?} revokes a token");
    }
    let anonymous = app.anonymous.get(app.api("/tokens")).send().await.unwrap();
    assert_eq!(anonymous.status(), 401);
    // Nothing was created by the refused requests.
    let list = app.json("/tokens").await;
    assert!(
        list.as_array()
            .unwrap()
            .iter()
            .all(|t| !t["name"].as_str().unwrap().ends_with("-escalated")),
        "{list}"
    );
    app.stop().await;
}

#[tokio::test]
async fn a_bad_token_request_names_what_is_wrong_and_creates_nothing() {
    let app = spawn_app().await;
    let cases = [
        // A device token must say which devices it reads.
        (
            json!({"role": "device", "name": "d1"}),
            400,
            "serial_prefix",
        ),
        (
            json!({"role": "device", "name": "d2", "serial_prefix": "A", "any_serial": true}),
            400,
            "not both",
        ),
        (
            json!({"role": "qa", "name": "q1", "any_serial": true}),
            400,
            "device tokens only",
        ),
        (
            json!({"role": "qa", "name": "q2", "serial_prefix": "A"}),
            400,
            "device tokens only",
        ),
        (
            json!({"role": "device", "name": "d3", "serial_prefix": "A B"}),
            400,
            "serial prefix",
        ),
        (json!({"role": "station", "name": ""}), 400, "1 to 128"),
        (
            json!({"role": "station", "name": "a\u{202e}b"}),
            400,
            "bidirectional",
        ),
        (json!({"role": "root", "name": "r1"}), 422, "role"),
        (
            json!({"role": "station", "name": "s1", "extra": 1}),
            422,
            "extra",
        ),
        (json!({"role": "station"}), 422, "name"),
        // The name of an existing token.
        (
            json!({"role": "station", "name": "test-admin"}),
            409,
            "test-admin",
        ),
    ];
    for (body, status, names) in cases {
        let r = app
            .client
            .post(app.api("/tokens"))
            .json(&body)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), status, "{body}");
        assert_eq!(
            r.headers()["content-type"],
            "application/problem+json",
            "{body}"
        );
        let problem: Value = r.json().await.unwrap();
        let detail = problem["detail"].as_str().unwrap_or_default();
        assert!(detail.contains(names), "{body}: {detail}");
    }
    let not_json = app
        .client
        .post(app.api("/tokens"))
        .header("content-type", "text/plain")
        .body("role=station")
        .send()
        .await
        .unwrap();
    assert_eq!(not_json.status(), 415);
    let names: Vec<String> = app
        .json("/tokens")
        .await
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(names, ["test-admin"], "only the harness's own token exists");
    app.stop().await;
}
