//! A printable calibration certificate of one accepted version (A4, at most two pages), or the
//! rejection report of a rejected one: titled so, its reasons first, a REJECTED watermark on
//! screen and in print, and no claim that it is signed.

use super::super::layout;
use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::serial;
use super::version::coefficients;
use crate::http::ApiError;
use crate::service::dashboard::version::version;
use axum::extract::{Path, State};
use axum::response::Response;
use maud::html;
use sha2::{Digest, Sha256};

/// The signing key's fingerprint: SHA-256 of the 32-byte Ed25519 public key, in groups of four
/// hex digits.
pub fn fingerprint(public_key: &[u8; 32]) -> String {
    let hex = crate::hex::encode(&Sha256::digest(public_key));
    hex.as_bytes()
        .chunks(4)
        .map(|c| std::str::from_utf8(c).unwrap_or(""))
        .collect::<Vec<_>>()
        .join(" ")
}

pub async fn page(
    State(ui): State<UiState>,
    viewer: Viewer,
    Path((raw, number)): Path<(String, i64)>,
) -> Response {
    let result = async {
        let serial = serial(&raw)?;
        let view = version(&ui.app.service, serial.as_str(), number).await?;
        let v = &view.version;
        let s = &view.own.session;
        let key = ui.app.service.public_key();
        let facts = html! {
            dl.facts {
                dt { "Serial number" } dd #cert-serial { (v.serial) }
                dt { "Model" } dd { @match view.model.as_deref() { Some(m) => { (m) }, None => { span.not-judged { (crate::store::Verdict::NotJudged.label()) } } } }
                dt { "Coefficient set" } dd { "version " (v.version) ", " (v.algorithm_version) }
                dt { "Date" } dd { (v.created_at) }
                dt { "Session" } dd { (s.id) ", uploaded " (s.uploaded_at) ", " (s.row_count) " rows, SHA-256 " span.mono { (s.sha256) } }
                dt { "Station" } dd { (s.station.as_deref().unwrap_or("—")) }
                dt { "Operator" } dd { (s.operator.as_deref().unwrap_or("—")) }
                dt { "Status" } dd #cert-status { @if v.rejected_reasons.is_some() { "rejected" } @else if v.active { "active" } @else { "inactive" } }
            }
        };
        let body = match &v.rejected_reasons {
            // A rejected version: the reasons first, a watermark on screen and on every printed
            // page (position: fixed repeats per page), and no word of signing but that it is not.
            Some(reasons) => html! {
                div.watermark data-text="REJECTED" aria-hidden="true" {}
                article.certificate.rejected {
                    h1 { "Rejection report" }
                    p.rejected-banner #rejected-banner { "REJECTED by the acceptance limits" @if let Some(m) = &view.model { " of model " (m) } ". This set is not signed, and no device accepts it." }
                    h2 { "Reasons" }
                    ul #reasons { @for r in reasons { li.fail { (r) } } }
                    (facts)
                    (coefficients(&view))
                    h2 { "Signature" }
                    p #signing { "Not signed. A rejected set is downloadable for QA only, as JSON without a signature or as the binary form with its signature zeroed." }
                }
            },
            None => html! {
                article.certificate {
                    h1 { "Calibration certificate" }
                    (facts)
                    (coefficients(&view))
                    h2 { "Signature" }
                    p #signing {
                        @if v.active { "Devices receive this set signed with Ed25519." }
                        @else { "This set passed its limits and is signed with Ed25519; devices receive it when it is made active." }
                        " Signing key fingerprint (SHA-256 of the public key):"
                    }
                    p.mono #fingerprint { (fingerprint(&key)) }
                    p.muted { "Public key " span.mono { (crate::hex::encode(&key)) } }
                }
            },
        };
        let title = match v.rejected_reasons {
            Some(_) => "Rejection report",
            None => "Certificate",
        };
        Ok::<_, ApiError>(layout::page(&viewer, &format!("{title} {} v{}", v.serial, v.version), body))
    }
    .await;
    result.unwrap_or_else(error_page)
}
