//! The OpenAPI document at `/api/v1/openapi.json` and Swagger UI at `/docs` (vendored assets),
//! under a Content-Security-Policy that lets Swagger UI work and nothing else: its scripts and
//! styles from this server (its pages hold no inline script; it sets inline styles), images from
//! here or `data:` (its icons), requests only to this server (the spec, "Try it out"), no
//! framing, no plugins. tests/browser/dashboard.test.mjs renders it in chromium under it.

use super::AppState;
use utoipa_swagger_ui::SwaggerUi;

pub fn router(spec: utoipa::openapi::OpenApi) -> axum::Router<AppState> {
    axum::Router::new().merge(SwaggerUi::new("/docs").url("/api/v1/openapi.json", spec))
}

/// The policy of every response under `/docs` and of the spec.
pub const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; \
                       img-src 'self' data:; font-src 'self' data:; connect-src 'self'; \
                       object-src 'none'; base-uri 'none'; frame-ancestors 'none'; \
                       form-action 'self'";

pub async fn with_csp(mut response: axum::response::Response) -> axum::response::Response {
    response.headers_mut().insert(
        axum::http::header::CONTENT_SECURITY_POLICY,
        axum::http::HeaderValue::from_static(CSP),
    );
    response
}
