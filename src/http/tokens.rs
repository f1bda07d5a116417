//! API tokens, for admins: create (the token's text is shown once, in the answer), list (never
//! the texts: only their SHA-256 is stored) and revoke. The same use cases as the CLI's
//! `gyrocal token`, through [`crate::service::tokens`].

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, Problem};
use super::extract::{AppJson, AppPath};
use crate::auth::Role;
use crate::service::tokens::TokenRequest;
use crate::store::TokenRecord;
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_tokens, create_token))
        .routes(routes!(revoke_token))
}

/// A token as stored: never its text.
#[derive(Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"id": 3, "name": "line-2-station", "role": "station",
    "serial_prefix": null, "created_at": "2026-12-15T20:31:02.118Z", "revoked_at": null}))]
pub struct TokenDoc {
    pub id: i64,
    /// Unique; the actor named in the audit trail for what the token does.
    pub name: String,
    pub role: Role,
    /// A device token's restriction: it reads only serial numbers starting with this.
    pub serial_prefix: Option<String>,
    pub created_at: String,
    /// Set once revoked: the token is refused from then on.
    pub revoked_at: Option<String>,
}

impl From<TokenRecord> for TokenDoc {
    fn from(t: TokenRecord) -> Self {
        TokenDoc {
            id: t.id,
            name: t.name,
            role: t.role,
            serial_prefix: t.serial_prefix,
            created_at: t.created_at,
            revoked_at: t.revoked_at,
        }
    }
}

/// The body of `POST /tokens`. A device token says which devices it reads: `serial_prefix`,
/// or `"any_serial": true` for every one (never by default); other roles take neither. The
/// schema states exactly that ([`NewTokenDoc::schema`]), so a member is refused when present
/// where it does not belong, even as `null`.
#[derive(Debug, Deserialize)]
#[serde(
    deny_unknown_fields,
    expecting = "an object with the members `role` and `name`"
)]
pub struct NewTokenDoc {
    pub role: Role,
    pub name: String,
    /// Absent (`None`), `null` (`Some(None)`) or a value.
    #[serde(default, deserialize_with = "present")]
    pub serial_prefix: Option<Option<String>>,
    #[serde(default, deserialize_with = "present")]
    pub any_serial: Option<Option<bool>>,
}

/// A member that is there, `null` or not (serde gives an absent one the `default`, `None`).
fn present<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    T::deserialize(deserializer).map(Some)
}

impl NewTokenDoc {
    /// The request, with the device token's choice of devices made explicit.
    fn request(self) -> Result<TokenRequest, ApiError> {
        let refuse = |m: &str| Err(ApiError::BadRequest(m.to_string()));
        let serial_prefix = match (self.role, self.serial_prefix, self.any_serial) {
            (Role::Device, Some(Some(prefix)), None) => Some(prefix),
            (Role::Device, None, Some(Some(true))) => None,
            (Role::Device, Some(_), Some(_)) => {
                return refuse("give serial_prefix or any_serial, not both");
            }
            (Role::Device, _, Some(_)) => {
                return refuse("any_serial, when given, is true: the token reads every device");
            }
            (Role::Device, _, None) => {
                return refuse(
                    "a device token needs serial_prefix (e.g. \"GYRO-\") or \"any_serial\": \
                     true to read every device",
                );
            }
            (_, None, None) => None,
            (_, _, _) => {
                return refuse("serial_prefix and any_serial apply to device tokens only");
            }
        };
        Ok(TokenRequest {
            role: self.role,
            name: self.name,
            serial_prefix,
        })
    }
}

impl utoipa::ToSchema for NewTokenDoc {}

impl utoipa::PartialSchema for NewTokenDoc {
    /// One of three shapes: a station, qa or admin token; a device token with a serial
    /// prefix; a device token for every device. Written out, since what a member may be depends
    /// on `role`.
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        let name = serde_json::json!({
            "type": "string", "minLength": 1, "maxLength": 128,
            "pattern": crate::http::extract::label_pattern(),
            "description": format!("{}; unique, and not a look-alike of another token's name \
                (the same UTS #39 confusable skeleton, or lower-cased skeleton)",
                crate::service::values::LABEL_RULE)
        });
        let shape = |roles: &[&str], extra: Option<(&str, serde_json::Value)>| {
            let mut properties = serde_json::json!({
                "role": {"type": "string", "enum": roles},
                "name": name.clone(),
            });
            let mut required = vec!["role", "name"];
            if let Some((member, schema)) = extra {
                properties[member] = schema;
                required.push(member);
            }
            serde_json::json!({
                "type": "object",
                "properties": properties,
                "required": required,
                "additionalProperties": false,
            })
        };
        let schema = serde_json::json!({
            "description": "A token to create: its role and name, and for a device token which devices it reads",
            "oneOf": [
                shape(&["station", "qa", "admin"], None),
                shape(&["device"], Some(("serial_prefix", serde_json::json!({
                    "type": "string", "minLength": 1, "maxLength": 64,
                    "pattern": crate::http::extract::SERIAL_PATTERN,
                    "description": "The start of the serial numbers the token may read"
                })))),
                shape(&["device"], Some(("any_serial", serde_json::json!({
                    "type": "boolean", "enum": [true],
                    "description": "The token reads every device"
                })))),
            ],
            "example": {"role": "device", "name": "line-2-provisioning", "serial_prefix": "GYRO-"}
        });
        serde_json::from_value(schema).unwrap_or_else(|e| {
            // The literal above is the whole input: a test parses it.
            tracing::error!(error = %e, "the NewTokenDoc schema does not parse");
            utoipa::openapi::RefOr::T(utoipa::openapi::schema::Schema::default())
        })
    }
}

/// A token just created, with its text: shown only in this answer.
#[derive(Serialize, Deserialize, ToSchema)]
pub struct CreatedTokenDoc {
    /// The bearer token (`Authorization: Bearer gyc_...`). Only its SHA-256 is stored: it
    /// cannot be shown again.
    pub token: String,
    #[serde(flatten)]
    pub record: TokenDoc,
}

/// List the tokens (never their texts), oldest first.
#[utoipa::path(get, path = "/tokens", tag = "tokens",
    responses((status = 200, description = "Every token, revoked ones included", body = Vec<TokenDoc>)))]
pub async fn list_tokens(State(app): State<AppState>) -> Result<Json<Vec<TokenDoc>>, ApiError> {
    let tokens = app.service.list_tokens().await?;
    Ok(Json(tokens.into_iter().map(TokenDoc::from).collect()))
}

/// Create a token. Its text is in this answer only (`Cache-Control: no-store`).
#[utoipa::path(post, path = "/tokens", tag = "tokens",
    request_body(content = NewTokenDoc, content_type = "application/json"),
    responses(
        (status = 201, description = "Created; the token's text is shown only now", body = CreatedTokenDoc),
        (status = 400, description = "Invalid name, role or serial prefix", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "A token of this name exists, or of a name that looks like it (the same confusable skeleton, or the same when lower-cased; the detail names it)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Body is not a token request", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn create_token(
    State(app): State<AppState>,
    caller: Caller,
    AppJson(body): AppJson<NewTokenDoc>,
) -> Result<Response, ApiError> {
    let (token, record) = app.service.create_token(&caller, body.request()?).await?;
    let doc = CreatedTokenDoc {
        token,
        record: record.into(),
    };
    let mut response = (StatusCode::CREATED, Json(doc)).into_response();
    response
        .headers_mut()
        .insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    Ok(response)
}

/// Revoke a token: this server refuses it at once, every other replica within the token
/// cache's 2 s (on PostgreSQL the change feed tells them at once). Revoking a revoked token
/// changes nothing and answers it as it is.
#[utoipa::path(delete, path = "/tokens/{name}", tag = "tokens",
    params(("name" = String, Path, min_length = 1, max_length = 128, description = "The token's name")),
    responses(
        (status = 200, description = "Revoked", body = TokenDoc),
        (status = 404, description = "No token of this name", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The token this request is signed with (revoke it with another admin token or the CLI)", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn revoke_token(
    State(app): State<AppState>,
    AppPath(name): AppPath<String>,
    caller: Caller,
) -> Result<Json<TokenDoc>, ApiError> {
    let record = app.service.revoke_token(&caller, &name).await?;
    Ok(Json(record.into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use utoipa::PartialSchema;

    #[test]
    fn the_request_schema_is_one_of_three_shapes() {
        let schema = serde_json::to_value(NewTokenDoc::schema()).unwrap();
        assert_eq!(
            schema["oneOf"].as_array().map(Vec::len),
            Some(3),
            "{schema}"
        );
        assert_eq!(
            schema["oneOf"][1]["required"],
            serde_json::json!(["role", "name", "serial_prefix"])
        );
    }
}
