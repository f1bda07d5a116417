//! The OpenAPI document at `/api/v1/openapi.json` and Swagger UI at `/docs` (vendored assets).

use super::AppState;
use utoipa_swagger_ui::SwaggerUi;

pub fn router(spec: utoipa::openapi::OpenApi) -> axum::Router<AppState> {
    axum::Router::new().merge(SwaggerUi::new("/docs").url("/api/v1/openapi.json", spec))
}
