//! Downloads of a version: its JSON, its signed binary form, the raw session it came from.

use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::serial;
use crate::http::ApiError;
use crate::service::dashboard::downloads;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};

fn file(content_type: &str, name: String, body: Vec<u8>) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}\""),
            ),
        ],
        body,
    )
        .into_response()
}

pub async fn json(
    State(ui): State<UiState>,
    _viewer: Viewer,
    Path((raw, number)): Path<(String, i64)>,
) -> Response {
    let result = async {
        let serial = serial(&raw)?;
        let body = downloads::json(&ui.app.service, serial.as_str(), number).await?;
        Ok::<_, ApiError>(file(
            "application/json",
            format!("{}-v{number}.json", serial.as_str()),
            body,
        ))
    }
    .await;
    result.unwrap_or_else(error_page)
}

pub async fn binary(
    State(ui): State<UiState>,
    _viewer: Viewer,
    Path((raw, number)): Path<(String, i64)>,
) -> Response {
    let result = async {
        let serial = serial(&raw)?;
        let body = downloads::signed_binary(&ui.app.service, serial.as_str(), number).await?;
        Ok::<_, ApiError>(file(
            "application/octet-stream",
            format!("{}-v{number}.bin", serial.as_str()),
            body,
        ))
    }
    .await;
    result.unwrap_or_else(error_page)
}

/// The session as the station sent it (its own gzip, or the plain bytes).
pub async fn raw(
    State(ui): State<UiState>,
    _viewer: Viewer,
    Path((raw, id)): Path<(String, i64)>,
) -> Response {
    let result = async {
        let serial = serial(&raw)?;
        let session = downloads::raw_session(&ui.app.service, serial.as_str(), id).await?;
        let ext = if session.content_type == "application/json" {
            "json"
        } else {
            "csv"
        };
        let name = format!("{}-session-{id}.{ext}", serial.as_str());
        Ok::<_, ApiError>(if session.gzip {
            file(
                "application/gzip",
                format!("{name}.gz"),
                session.bytes.to_vec(),
            )
        } else {
            file(&session.content_type, name, session.bytes.to_vec())
        })
    }
    .await;
    result.unwrap_or_else(error_page)
}
