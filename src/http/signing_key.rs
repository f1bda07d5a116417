//! The public key that verifies signed coefficient sets.

use super::AppState;
use crate::signing;
use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The server's public signing key.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "algorithm": "ed25519",
    "public_key": "3d4017c3e843895a92b70aa74d1b7ebc9c982ccf2ec4968cc0cd55f12af4660c",
    "canonical_form": "gyrocal-binary/1"
}))]
pub struct SigningKeyDoc {
    /// `ed25519`.
    pub algorithm: String,
    /// The 32-byte Ed25519 public key, lowercase hex.
    pub public_key: String,
    /// The layout of the signed bytes (docs/firmware-format.md).
    pub canonical_form: String,
}

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(signing_key))
}

/// Get the public key that verifies every coefficient set this server signs. No authentication.
#[utoipa::path(get, path = "/signing-key", tag = "signing",
    responses((status = 200, description = "The Ed25519 public key", body = SigningKeyDoc)))]
pub async fn signing_key(State(app): State<AppState>) -> Json<SigningKeyDoc> {
    Json(SigningKeyDoc {
        algorithm: signing::ALGORITHM.into(),
        public_key: crate::hex::encode(&app.service.public_key()),
        canonical_form: crate::firmware::canonical_form(),
    })
}
