//! Which API routes sign, written once: every route whose response carries a coefficient-set
//! version states it in its OpenAPI description ("Signing: ..."), from this table. Only a
//! version that passed its limits is ever signed ([`crate::service::signable::Accepted`]);
//! tests/api/api_signed_routes.rs walks every such route of the served spec for every status,
//! and fails on a route that carries a version and is missing here or there.

/// `(operationId, statement)`.
pub const STATEMENTS: &[(&str, &str)] = &[
    (
        "active",
        "Signing: signed. Only the active version is served, and the store never makes a \
         rejected version active (a device whose every version is rejected has nothing to fetch: \
         404). JSON carries the signature in `signature`; the binary form in its last 64 bytes.",
    ),
    (
        "list_versions",
        "Signing: not signed. Summaries of every version, whatever its status, without \
         coefficients or signatures.",
    ),
    (
        "get_version",
        "Signing: not signed, whatever the status: the document has no `signature` member (it is \
         for people and QA; a device fetches `/devices/{serial}/coefficients`).",
    ),
    (
        "activate",
        "Signing: not signed: the summary of the version, without coefficients. A rejected \
         version cannot be activated (409).",
    ),
    (
        "upload",
        "Signing: not signed: the result names the new version and its status, without \
         coefficients; an accepted version is then fetched signed from \
         `/devices/{serial}/coefficients`, a rejected one never.",
    ),
    (
        "refit",
        "Signing: not signed: the result names the new version and its status, without \
         coefficients; an accepted version is then fetched signed from \
         `/devices/{serial}/coefficients`, a rejected one never.",
    ),
    (
        "rms_history",
        "Signing: not signed: figures of versions of every status, without coefficient sets.",
    ),
];

/// Appends each route's statement to its description.
pub fn document(spec: &mut utoipa::openapi::OpenApi) {
    for op in super::operations_mut(spec) {
        let Some((_, statement)) = STATEMENTS
            .iter()
            .find(|(id, _)| op.operation_id.as_deref() == Some(*id))
        else {
            continue;
        };
        op.description = Some(match op.description.take() {
            Some(d) if !d.is_empty() => format!("{d}\n\n{statement}"),
            _ => statement.to_string(),
        });
    }
}
