//! Downloads of a version: its JSON (never signed), its binary form (signed if it passed its
//! limits; a rejected version's with the signature zeroed, named `...-REJECTED-unsigned.bin`),
//! the raw session it came from. Every file is sent `no-store` and `nosniff`: a set, a session
//! or a report is not for a shared cache, and a browser must not guess its type.

use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::serial;
use crate::http::ApiError;
use crate::service::dashboard::downloads;
use crate::store::codec::ClientCoding;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};

/// A file to save: its type, its name, its bytes.
struct File {
    content_type: String,
    name: String,
    body: Vec<u8>,
}

impl IntoResponse for File {
    fn into_response(self) -> Response {
        (
            [
                (header::CONTENT_TYPE, self.content_type),
                (
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"{}\"", self.name),
                ),
                (header::CACHE_CONTROL, "no-store".into()),
                (header::X_CONTENT_TYPE_OPTIONS, "nosniff".into()),
            ],
            self.body,
        )
            .into_response()
    }
}

/// The two forms of a version's coefficients, which differ only in where the bytes come from,
/// their type and their file name.
#[derive(Clone, Copy)]
enum Form {
    Json,
    Binary,
}

async fn version_file(ui: &UiState, raw: &str, number: i64, form: Form) -> Result<File, ApiError> {
    let serial = serial(raw)?;
    let service = &ui.app.service;
    let (content_type, ext, body) = match form {
        Form::Json => (
            "application/json",
            "json",
            downloads::json(service, serial.as_str(), number).await?,
        ),
        Form::Binary => (
            "application/octet-stream",
            "bin",
            downloads::binary(service, serial.as_str(), number).await?,
        ),
    };
    // A rejected version's file says so in its name: it is for QA, unsigned, and no device
    // accepts it.
    let status = if body.rejected {
        "-REJECTED-unsigned"
    } else {
        ""
    };
    Ok(File {
        content_type: content_type.into(),
        name: format!("{}-v{number}{status}.{ext}", serial.as_str()),
        body: body.bytes,
    })
}

/// The session as the station sent it (its own gzip or zstd, or the plain bytes).
async fn session_file(ui: &UiState, raw: &str, id: i64) -> Result<File, ApiError> {
    let serial = serial(raw)?;
    let session = downloads::raw_session(&ui.app.service, serial.as_str(), id).await?;
    let ext = if session.content_type == "application/json" {
        "json"
    } else {
        "csv"
    };
    let name = format!("{}-session-{id}.{ext}", serial.as_str());
    let (content_type, name) = match session.coding {
        Some(ClientCoding::Gzip) => ("application/gzip".into(), format!("{name}.gz")),
        Some(ClientCoding::Zstd) => ("application/zstd".into(), format!("{name}.zst")),
        None => (session.content_type.clone(), name),
    };
    Ok(File {
        content_type,
        name,
        body: session.bytes.to_vec(),
    })
}

fn served(file: Result<File, ApiError>) -> Response {
    file.map_or_else(error_page, IntoResponse::into_response)
}

/// `.../versions/{version}/coefficients.json` and `.../coefficients.bin`.
pub async fn coefficients(
    State(ui): State<UiState>,
    _viewer: Viewer,
    Path((raw, number, file)): Path<(String, i64, String)>,
) -> Response {
    let form = match file.as_str() {
        "coefficients.json" => Form::Json,
        "coefficients.bin" => Form::Binary,
        _ => {
            return error_page(ApiError::NotFound(format!(
                "a version has no page or file {:?}",
                file.chars().take(64).collect::<String>()
            )));
        }
    };
    served(version_file(&ui, &raw, number, form).await)
}

/// `.../sessions/{id}/raw`
pub async fn raw(
    State(ui): State<UiState>,
    _viewer: Viewer,
    Path((raw, id)): Path<(String, i64)>,
) -> Response {
    served(session_file(&ui, &raw, id).await)
}
