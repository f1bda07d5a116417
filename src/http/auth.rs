//! Access control: bearer tokens, the role each operation needs, and the OpenAPI security
//! declarations derived from the same table.
//!
//! One route layer ([`authorize`]) runs before every API handler: it finds the matched route in
//! [`RULES`], lets public routes through, answers 401 without a valid token and 403 with the
//! wrong role, and otherwise puts the [`Caller`] in the request for the handler (audit actor,
//! session ownership). `admin` may do everything. Two rules depend on the resource:
//! - a `device` token with a serial prefix may only read serial numbers starting with it;
//! - a `station` token may only read the sessions it uploaded.
//!
//! Token lookups are cached in memory for [`TOKEN_CACHE_TTL`], so the device fetch does not hit
//! SQLite per request; a token revoked with the CLI (another process) stops working within that
//! time.

use super::AppState;
use super::error::ApiError;
use crate::auth::Role;
use axum::extract::{FromRequestParts, MatchedPath, RawPathParams, Request, State};
use axum::http::request::Parts;
use axum::http::{Method, header};
use axum::middleware::Next;
use axum::response::Response;
use std::sync::Arc;

pub use crate::service::Caller;
pub use crate::service::tokens::TOKEN_CACHE_TTL;

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        parts
            .extensions
            .get::<Arc<Caller>>()
            .map(|caller| Caller::clone(caller))
            .ok_or_else(|| ApiError::Unauthorized("this operation needs a bearer token".into()))
    }
}

/// Who may call an operation besides `admin`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    /// No token needed.
    Public,
    /// These roles (and `admin`).
    Roles(&'static [Role]),
}

/// One operation: method, route as matched (with `{param}`s), access.
pub struct Rule {
    pub method: Method,
    pub path: &'static str,
    pub access: Access,
}

const QA: &[Role] = &[Role::Qa];
const ADMIN: &[Role] = &[];

/// Every route of the service. A route missing here is admin-only (and a test fails).
pub static RULES: std::sync::LazyLock<Vec<Rule>> = std::sync::LazyLock::new(|| {
    use Access::*;
    let r = |method: Method, path: &'static str, access: Access| Rule {
        method,
        path,
        access,
    };
    vec![
        r(Method::GET, "/api/v1/healthz", Public),
        r(Method::GET, "/api/v1/readyz", Public),
        r(Method::GET, "/healthz", Public),
        r(Method::GET, "/readyz", Public),
        r(Method::GET, "/metrics", Public),
        r(Method::GET, "/api/v1/openapi.json", Public),
        r(Method::GET, "/api/v1/signing-key", Public),
        r(Method::GET, "/api/v1/devices", Roles(QA)),
        r(Method::GET, "/api/v1/devices/{serial}", Roles(QA)),
        r(Method::GET, "/api/v1/devices/{serial}/audit", Roles(QA)),
        r(Method::PUT, "/api/v1/devices/{serial}/model", Roles(ADMIN)),
        r(
            Method::POST,
            "/api/v1/devices/{serial}/sessions",
            Roles(&[Role::Station]),
        ),
        r(Method::GET, "/api/v1/devices/{serial}/sessions", Roles(QA)),
        r(
            Method::GET,
            "/api/v1/sessions/{id}",
            Roles(&[Role::Station, Role::Qa]),
        ),
        r(
            Method::GET,
            "/api/v1/sessions/{id}/raw",
            Roles(&[Role::Station, Role::Qa]),
        ),
        r(Method::POST, "/api/v1/sessions/{id}/fit", Roles(ADMIN)),
        r(
            Method::GET,
            "/api/v1/devices/{serial}/coefficients",
            Roles(&[Role::Device, Role::Qa]),
        ),
        r(
            Method::GET,
            "/api/v1/devices/{serial}/coefficients/versions",
            Roles(QA),
        ),
        r(
            Method::GET,
            "/api/v1/devices/{serial}/coefficients/versions/{version}",
            Roles(QA),
        ),
        r(
            Method::POST,
            "/api/v1/devices/{serial}/coefficients/versions/{version}/activate",
            Roles(ADMIN),
        ),
        r(Method::GET, "/api/v1/qa/rms-history", Roles(QA)),
        r(Method::GET, "/api/v1/qa/summary", Roles(QA)),
        r(
            Method::GET,
            "/api/v1/qa/stations/{station}/control",
            Roles(QA),
        ),
        r(Method::GET, "/api/v1/models", Roles(QA)),
        r(Method::PUT, "/api/v1/models/{model}", Roles(ADMIN)),
        r(Method::GET, "/api/v1/models/{model}/limits", Roles(QA)),
        r(Method::PUT, "/api/v1/models/{model}/limits", Roles(ADMIN)),
        r(
            Method::GET,
            "/api/v1/models/{model}/limits/history",
            Roles(QA),
        ),
        r(Method::GET, "/api/v1/tokens", Roles(ADMIN)),
        r(Method::POST, "/api/v1/tokens", Roles(ADMIN)),
        r(Method::DELETE, "/api/v1/tokens/{name}", Roles(ADMIN)),
    ]
});

/// The access rule of a matched route; unknown routes are admin-only.
pub fn access(method: &Method, path: &str) -> Access {
    let method = if method == Method::HEAD {
        &Method::GET
    } else {
        method
    };
    RULES
        .iter()
        .find(|r| r.method == method && r.path == path)
        .map_or(Access::Roles(ADMIN), |r| r.access)
}

/// The roles allowed, as the OpenAPI description says it: "station or admin".
pub fn roles_text(roles: &[Role]) -> String {
    let mut names: Vec<&str> = roles.iter().map(|r| r.as_str()).collect();
    names.push("admin");
    match names.len() {
        1 => names[0].to_string(),
        n => format!("{} or {}", names[..n - 1].join(", "), names[n - 1]),
    }
}

fn bearer(parts: &Parts) -> Result<&str, ApiError> {
    let mut values = parts.headers.get_all(header::AUTHORIZATION).iter();
    let value = values
        .next()
        .ok_or_else(|| ApiError::Unauthorized("this operation needs a bearer token".into()))?;
    // Which of two credentials counts is a question a proxy and this server could answer
    // differently: neither does.
    if values.next().is_some() {
        return Err(ApiError::BadRequest(format!(
            "the request has {} Authorization headers; send exactly one",
            parts.headers.get_all(header::AUTHORIZATION).iter().count()
        )));
    }
    let value = value
        .to_str()
        .map_err(|_| ApiError::Unauthorized("the Authorization header is not ASCII".into()))?;
    match value.split_once(' ') {
        Some((scheme, token))
            if scheme.eq_ignore_ascii_case("bearer") && !token.trim().is_empty() =>
        {
            Ok(token.trim())
        }
        _ => Err(ApiError::Unauthorized(
            "the Authorization header must be `Bearer <token>`".into(),
        )),
    }
}

fn param<'a>(params: &'a RawPathParams, name: &str) -> Option<&'a str> {
    params.iter().find(|(k, _)| *k == name).map(|(_, v)| v)
}

/// The route layer that enforces [`RULES`].
pub async fn authorize(
    State(app): State<AppState>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let (mut parts, body) = req.into_parts();
    let route = parts.extensions.get::<MatchedPath>().cloned();
    let path = route.as_ref().map_or("", |p| p.as_str());
    let roles = match access(&parts.method, path) {
        Access::Public => return Ok(next.run(Request::from_parts(parts, body)).await),
        Access::Roles(roles) => roles,
    };
    let token = bearer(&parts)?;
    let caller = app
        .service
        .authenticate(token)
        .await?
        .ok_or_else(|| ApiError::Unauthorized("the token is unknown or revoked".into()))?;
    let role = caller.role;
    if role != Role::Admin && !roles.contains(&role) {
        return Err(ApiError::Forbidden(format!(
            "{} {path} needs the role {}; this token has the role {role}",
            parts.method,
            roles_text(roles)
        )));
    }
    let params = RawPathParams::from_request_parts(&mut parts, &app)
        .await
        .map_err(|e| ApiError::BadRequest(e.body_text()))?;
    if role == Role::Device
        && let (Some(prefix), Some(serial)) = (&caller.serial_prefix, param(&params, "serial"))
        && !serial.starts_with(prefix.as_str())
    {
        return Err(ApiError::Forbidden(format!(
            "this token may only read devices whose serial number starts with {prefix:?}"
        )));
    }
    if role == Role::Station
        && let Some(id) = param(&params, "id").and_then(|v| v.parse::<i64>().ok())
        && let Some(session) = app.service.repository().session(id).await?
        && session.uploaded_by != Some(caller.token_id)
    {
        return Err(ApiError::Forbidden(format!(
            "session {id} was uploaded by another token; a station token reads only its own"
        )));
    }
    parts.extensions.insert(caller);
    Ok(next.run(Request::from_parts(parts, body)).await)
}

/// Declares the bearer scheme, and on every protected operation its `security`, the roles (in
/// the description) and the 401/403 responses, from [`RULES`].
pub fn document(spec: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityRequirement, SecurityScheme};
    use utoipa::openapi::{Components, Content, Ref, RefOr, Response as Resp};
    let mut scheme = Http::new(HttpAuthScheme::Bearer);
    scheme.bearer_format = Some("gyc_<64 hex digits>".into());
    scheme.description = Some(
        "An API token from `gyrocal token create`, sent as `Authorization: Bearer <token>`.".into(),
    );
    spec.components
        .get_or_insert_with(Components::default)
        .add_security_scheme("bearer", SecurityScheme::Http(scheme));
    let problem_response = |description: &str| {
        let mut r = Resp::new(description);
        r.content.insert(
            super::error::PROBLEM_JSON.to_string(),
            RefOr::T(Content::new(Some(Ref::from_schema_name("Problem")))),
        );
        r
    };
    let problem = |description: &str| RefOr::T(problem_response(description));
    // Every write may meet a database another process holds locked.
    let busy = || {
        let mut r = problem_response(
            "The database is locked by another process; try again after `Retry-After` seconds",
        );
        let seconds = utoipa::openapi::schema::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::Integer)
            .minimum(Some(0));
        let mut header = utoipa::openapi::header::Header::new(seconds);
        header.description = Some("Seconds to wait before trying again".into());
        r.headers.insert("Retry-After".into(), RefOr::T(header));
        RefOr::T(r)
    };
    for (path, item) in spec.paths.paths.iter_mut() {
        let full = format!("/api/v1{path}");
        let ops = [
            (Method::GET, &mut item.get),
            (Method::PUT, &mut item.put),
            (Method::POST, &mut item.post),
            (Method::DELETE, &mut item.delete),
            (Method::PATCH, &mut item.patch),
        ];
        for (method, op) in ops {
            let Some(op) = op.as_mut() else { continue };
            let path = if path.starts_with("/api/v1") {
                path
            } else {
                &full
            };
            let Access::Roles(roles) = access(&method, path) else {
                continue;
            };
            op.security = Some(vec![SecurityRequirement::new(
                "bearer",
                Vec::<String>::new(),
            )]);
            let mut role = format!("Role: {}.", roles_text(roles));
            if roles.contains(&Role::Device) {
                role.push_str(
                    " A device token with a serial prefix reads only serial numbers starting \
                     with it.",
                );
            }
            if roles.contains(&Role::Station) && path.starts_with("/api/v1/sessions/") {
                role.push_str(" A station token reads only the sessions it uploaded.");
            }
            op.description = Some(match op.description.take() {
                Some(d) if !d.is_empty() => format!("{d}\n\n{role}"),
                _ => role,
            });
            op.responses.responses.insert(
                "401".into(),
                problem("No bearer token, or an unknown or revoked one"),
            );
            op.responses
                .responses
                .insert("403".into(), problem("The token's role may not do this"));
            op.responses
                .responses
                .entry("400".into())
                .or_insert_with(|| problem("More than one Authorization header"));
            if method != Method::GET {
                op.responses
                    .responses
                    .entry("503".into())
                    .or_insert_with(busy);
            }
        }
    }
}
