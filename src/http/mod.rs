//! The REST API: one module per resource, each returning its own router; one error type
//! ([`ApiError`]) rendered once as problem+json; extractors whose rejections are that type;
//! routes and the OpenAPI spec from one source (utoipa-axum).

pub mod auth;
pub mod coefficients;
pub mod control;
pub mod devices;
pub mod docs;
pub mod drain;
pub mod error;
pub mod extract;
pub mod health;
pub mod limits;
pub mod models;
pub mod negotiate;
pub mod observability;
pub mod qa;
pub mod request_id;
pub mod sessions;
pub mod signing_key;
pub mod signs;
pub mod tokens;

pub use crate::service::documents as types;
pub use crate::service::inflight;
pub use error::{ApiError, Problem};

use crate::service::Service;
use crate::service::inflight::UploadLimits;
use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderValue, Method, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use std::sync::Arc;
use tower::Layer;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;

/// The default request body limit: 64 MiB.
pub const DEFAULT_BODY_LIMIT: usize = 64 * 1024 * 1024;

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState(Arc<AppShared>);

/// The shared part of [`AppState`]: one allocation, so that the per-request clones axum makes of
/// the state cost one reference count, not one per field.
pub struct AppShared {
    /// The use cases.
    pub service: Arc<Service>,
    pub body_limit: usize,
    /// Body pace, inflated-size limit, fit deadline.
    pub uploads: UploadLimits,
}

impl std::ops::Deref for AppState {
    type Target = AppShared;
    fn deref(&self) -> &AppShared {
        &self.0
    }
}

impl AppState {
    pub fn new(service: Arc<Service>, body_limit: usize, uploads: UploadLimits) -> Self {
        AppState(Arc::new(AppShared {
            service,
            body_limit,
            uploads,
        }))
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "gyrocal",
        description = "Calibration service for MEMS gyroscopes: upload rate-table sessions, get \
            versioned two-stage coefficient sets per device, fetch the active one, QA queries. \
            Every error is an RFC 9457 problem document (application/problem+json).",
        license(name = "MIT OR Apache-2.0")
    ),
    tags(
        (name = "devices", description = "Devices seen by the service"),
        (name = "sessions", description = "Uploaded rate-table sessions and refits"),
        (name = "coefficients", description = "Versioned coefficient sets and the active one"),
        (name = "qa", description = "Quality assurance queries"),
        (name = "limits", description = "Acceptance limits per device model"),
        (name = "health", description = "Liveness and readiness"),
        (name = "signing", description = "The public key that verifies signed coefficient sets"),
        (name = "tokens", description = "API tokens: created, listed and revoked by admins")
    )
)]
struct ApiDoc;

fn routers() -> OpenApiRouter<AppState> {
    let api = OpenApiRouter::new()
        .merge(devices::router())
        .merge(sessions::router())
        .merge(coefficients::router())
        .merge(qa::router())
        .merge(control::router())
        .merge(limits::router())
        .merge(models::router())
        .merge(health::router())
        .merge(signing_key::router())
        .merge(tokens::router());
    OpenApiRouter::with_openapi(ApiDoc::openapi()).nest("/api/v1", api)
}

/// The OpenAPI document, as served at `/api/v1/openapi.json`.
pub fn openapi() -> utoipa::openapi::OpenApi {
    let mut spec = routers().split_for_parts().1;
    document(&mut spec);
    spec
}

/// Every operation of the spec (GET, PUT, POST, DELETE, PATCH), for the passes that add to
/// what the route attributes say.
pub(crate) fn operations_mut(
    spec: &mut utoipa::openapi::OpenApi,
) -> impl Iterator<Item = &mut utoipa::openapi::path::Operation> {
    spec.paths.paths.values_mut().flat_map(|item| {
        [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.patch,
        ]
        .into_iter()
        .flatten()
    })
}

/// The parameters and request members that are labels ([`crate::service::Label`]): the spec
/// states the label rule for each, from the one place it is written.
const LABEL_PARAMETERS: [&str; 4] = ["station", "operator", "model", "revision"];
const LABEL_MEMBERS: [(&str, &str); 2] = [("ModelDoc", "model"), ("FitOptions", "operator")];

/// `schema` states the label rule: the pattern the parser's predicates make, and the rule in
/// words after its own description.
fn label_schema(schema: &mut utoipa::openapi::schema::Object) {
    schema.pattern = Some(extract::label_pattern().to_string());
}

fn label_description(description: &mut Option<String>) {
    let rule = format!("A label: {}.", crate::service::values::LABEL_RULE);
    *description = Some(match description.take() {
        Some(own) if own.ends_with('.') => format!("{own} {rule}"),
        Some(own) if !own.is_empty() => format!("{own}. {rule}"),
        _ => rule,
    });
}

/// What the spec says beyond the route attributes: access control, and the serial-number and
/// label rules from the one place the parser's are written (utoipa's `pattern` takes only a
/// literal).
fn document(spec: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::RefOr;
    use utoipa::openapi::schema::Schema;
    auth::document(spec);
    signs::document(spec);
    if let Some(components) = spec.components.as_mut() {
        for (component, member) in LABEL_MEMBERS {
            if let Some(RefOr::T(Schema::Object(object))) = components.schemas.get_mut(component)
                && let Some(RefOr::T(Schema::Object(property))) = object.properties.get_mut(member)
            {
                label_schema(property);
                label_description(&mut property.description);
            }
        }
    }
    for op in operations_mut(spec) {
        for p in op.parameters.iter_mut().flatten() {
            if let utoipa::openapi::RefOr::T(p) = p
                && p.name == "serial"
                && let Some(utoipa::openapi::RefOr::T(utoipa::openapi::schema::Schema::Object(
                    schema,
                ))) = p.schema.as_mut()
            {
                schema.pattern = Some(extract::SERIAL_PATTERN.to_string());
            }
            if let RefOr::T(p) = p
                && LABEL_PARAMETERS.contains(&p.name.as_str())
                && let Some(RefOr::T(Schema::Object(schema))) = p.schema.as_mut()
            {
                label_schema(schema);
                label_description(&mut p.description);
            }
        }
    }
}

/// The OpenAPI document as pretty JSON with a final newline (the committed form).
pub fn openapi_json() -> String {
    let mut s = openapi()
        .to_pretty_json()
        .unwrap_or_else(|e| serde_json::json!({ "error": e.to_string() }).to_string());
    s.push('\n');
    s
}

/// The whole application: the router inside the edge ([`observability::EdgeLayer`]).
pub type Application = observability::Edge<<DefaultBodyLimit as Layer<Router>>::Service>;

/// The whole application, ready to serve.
pub fn app(state: AppState) -> Application {
    let (api, mut spec) = routers().split_for_parts();
    document(&mut spec);
    let limit = state.body_limit;
    // Per matched route: the route template for logs and metrics, and access control on the API
    // (public routes are let through by its table).
    // Inside out: access control first, then the query check, then the handler.
    let api = api
        .route_layer(middleware::from_fn(extract::utf8_query))
        .route_layer(middleware::from_fn_with_state(state.clone(), api_route))
        .layer(middleware::map_response(api_not_stored));
    let plain = health::plain_router()
        .merge(docs::router(spec).layer(middleware::map_response(docs::with_csp)))
        .merge(observability::router())
        .merge(crate::ui::router(state.clone()))
        .route_layer(middleware::from_fn(observability::marked));
    let router = api
        .merge(plain)
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::map_response(nosniff))
        .with_state(state);
    observability::EdgeLayer.layer(DefaultBodyLimit::max(limit).layer(router))
}

/// Every response: a browser must not guess a type other than the one sent (a downloaded set,
/// session or CSV shown as HTML, a JSON error run as script).
async fn nosniff(mut response: Response) -> Response {
    response.headers_mut().insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    response
}

/// API responses are per token and often a download (a version, a raw session, the QA CSV): not
/// for any cache, unless the route says otherwise (the device fetch revalidates by its ETag,
/// `no-cache`).
async fn api_not_stored(mut response: Response) -> Response {
    response
        .headers_mut()
        .entry(header::CACHE_CONTROL)
        .or_insert(HeaderValue::from_static("no-store"));
    response
}

/// What runs on every matched API route: [`auth::authorize`], inside
/// [`observability::with_route`].
async fn api_route(State(state): State<AppState>, req: Request, next: Next) -> Response {
    observability::with_route(req, |req| async move {
        auth::authorize(State(state), req, next)
            .await
            .unwrap_or_else(IntoResponse::into_response)
    })
    .await
}

async fn not_found(method: Method, uri: axum::http::Uri) -> ApiError {
    ApiError::NotFound(format!("no resource at {method} {}", uri.path()))
}

async fn method_not_allowed(method: Method, uri: axum::http::Uri) -> ApiError {
    ApiError::MethodNotAllowed(format!("{method} is not allowed on {}", uri.path()))
}
