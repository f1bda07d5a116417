//! Sessions: upload (ingest + fit + store in one transaction), listing, metadata with the step
//! table, the raw bytes, refits.
//!
//! Error statuses: a body that is not a readable session (CSV/JSON errors, with line and
//! column; bad gzip or zstd, a zstd frame that needs a dictionary or a window over 8 MiB; empty)
//! is 400; a session that parses but cannot be fitted is 422 with the engine's message, and so
//! is one whose reading and fit run past the fit deadline; a body over the limit, or a gzip or
//! zstd body that inflates past the inflated-size limit, 413; a body that arrives
//! too slowly 408; a missing or unsupported content type or content encoding 415; no room in the
//! budget of bodies in flight or no free fit worker 503 with `Retry-After`.

use super::AppState;
use super::auth::Caller;
use super::error::{ApiError, Problem};
use super::extract::{AppBody, AppJson, AppPath, AppQuery, SessionPath, domain_words, serial};
use super::negotiate::accepts_coding;
use super::types::{AxesRms, VerdictDoc, VersionStatus, stored_json};
use crate::calib::axis_map::AxisMap;
use crate::calib::settings::{Joins, Segmentation};
use crate::ingest::SessionFormat;
use crate::service::upload::{Upload, UploadLabels, Uploaded};
use crate::service::{FitParams, FitRequest, IdempotencyKey, Label};
use crate::store::{SessionMeta, UploadOutcome, Verdict};
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use std::sync::Arc;
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::ingest::{GZIP_MAGIC, ZSTD_MAGIC};

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(upload, list_sessions))
        .routes(routes!(get_session))
        .routes(routes!(get_raw))
        .routes(routes!(refit))
}

#[derive(Clone, Copy, Debug, Deserialize, ToSchema)]
/// The same names as the fit's stored settings (`calib::settings::Joins`, snake_case); the
/// CLI's spelling `mixed-trend` is accepted too.
#[serde(rename_all = "snake_case")]
pub enum JoinsParam {
    Continuous,
    Independent,
    Mixed,
    Trend,
    #[serde(alias = "mixed-trend")]
    MixedTrend,
}

/// Upload parameters: who and where, the device's model, and the fit options.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct UploadQuery {
    /// Test station that recorded the session.
    #[param(max_length = 128)]
    pub station: Option<String>,
    /// Operator who ran it (session metadata; the audit actor is the token's name).
    #[param(max_length = 128)]
    pub operator: Option<String>,
    /// Model or part number of the device, for a device that has none yet (it then keeps it):
    /// a registered model (`GET /models`), else 422 naming the closest registered ones. A
    /// device with a model is judged by its own model's limits: another value here is 409.
    /// Matched exactly (after NFC). Without a model, no limits judge the device's fits ("no
    /// model: not judged").
    #[param(max_length = 128)]
    pub model: Option<String>,
    /// Hardware revision of the device.
    #[param(max_length = 128)]
    pub revision: Option<String>,
    /// Fit stage 1 only on steps with |rate| <= this, deg/s (default: all steps).
    #[param(minimum = 0.001, maximum = 100000.0)]
    pub linear_range_dps: Option<f64>,
    /// `auto` (default), or manual ranges as JSON: `{"x": [[-300,-50],[60,300]], "y": null, "z": null}`.
    #[param(pattern = "^(auto|\\{.*\\})$")]
    pub segmentation: Option<String>,
    /// How stage-2 segments meet: `mixed` (default: continuous, with a jump only where the data pay for one), `continuous`, `independent`, `trend` (L1 trend filtering: weak kinks shrunk, not selected) or `mixed_trend` (mixed, with the trend curve where its C_p is lower) (docs/stage2.md).
    #[param(inline)]
    pub joins: Option<JoinsParam>,
    /// Fewest samples a step may have (default 100; at least 2, since a step's noise is
    /// estimated from its own samples).
    #[param(minimum = 2, maximum = 10000000)]
    pub min_samples: Option<u64>,
    /// Most segments per axis in automatic segmentation.
    #[param(minimum = 1, maximum = 64)]
    pub max_segments: Option<usize>,
    /// Fewest steps in an automatically chosen segment (default 3).
    #[param(minimum = 2, maximum = 1000)]
    pub min_steps_per_segment: Option<usize>,
}

/// Fit options of a refit (JSON body).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, expecting = "an object of fit options")]
#[schema(example = json!({"linear_range_dps": 50.0, "segmentation": {"manual": {"x": [[-300.0, -50.0], [60.0, 300.0]], "y": null, "z": null}}, "joins": "independent"}))]
pub struct FitOptions {
    #[schema(minimum = 0.001, maximum = 100000.0)]
    pub linear_range_dps: Option<f64>,
    /// `"auto"` or `{"manual": {"x": [[lo, hi], ...] | null, "y": ..., "z": ...}}`.
    #[serde(default)]
    #[schema(schema_with = segmentation_schema)]
    pub segmentation: Option<serde_json::Value>,
    pub joins: Option<JoinsParam>,
    /// Fewest samples a step may have (default 100; at least 2, since a step's noise is
    /// estimated from its own samples).
    #[schema(minimum = 2, maximum = 10000000)]
    #[serde(default, deserialize_with = "integral")]
    pub min_samples: Option<u64>,
    #[schema(minimum = 1, maximum = 64)]
    #[serde(default, deserialize_with = "integral")]
    pub max_segments: Option<usize>,
    #[schema(minimum = 2, maximum = 1000)]
    #[serde(default, deserialize_with = "integral")]
    pub min_steps_per_segment: Option<usize>,
    /// Who asks for the refit (checked; the audit actor is the token's name).
    #[schema(max_length = 128)]
    pub operator: Option<String>,
}

/// An optional non-negative integer of a JSON body. JSON Schema's `integer`, which the spec
/// promises, includes integral numbers written with a fraction (`3.0`); serde's integers do not.
fn integral<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: TryFrom<u64>,
{
    use serde::de::Error;
    let Some(number) = Option::<serde_json::Number>::deserialize(deserializer)? else {
        return Ok(None);
    };
    let whole = number.as_u64().or_else(|| {
        number
            .as_f64()
            .filter(|f| f.fract() == 0.0 && (0.0..=u64::MAX as f64).contains(f))
            .map(|f| f as u64)
    });
    whole
        .and_then(|w| T::try_from(w).ok())
        .map(Some)
        .ok_or_else(|| D::Error::custom(format!("{number} is not a non-negative integer")))
}

/// The request-body schema of a session's CSV form (docs/session-format.md): non-empty text.
pub struct CsvSessionDoc;

impl utoipa::PartialSchema for CsvSessionDoc {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        utoipa::openapi::schema::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::String)
            .min_length(Some(1))
            .description(Some(
                "A session in the CSV form of docs/session-format.md: the header \
                 `axis,rate_dps,gx,gy,gz[,t_s][,temp_c]`, then one sample a line, e.g. \
                 `x,-300,-301.2,0.4,-0.2`.",
            ))
            .into()
    }
}

impl ToSchema for CsvSessionDoc {}

/// The request-body schema of a session's JSON form (docs/session-format.md): its shape. The
/// rules across fields are in its description; breaking one is a 400 `invalid-session`.
pub struct JsonSessionDoc;

impl utoipa::PartialSchema for JsonSessionDoc {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{
            AdditionalProperties, ArrayBuilder, KnownFormat, ObjectBuilder, SchemaFormat, Type,
        };
        let number = || {
            ObjectBuilder::new()
                .schema_type(Type::Number)
                .format(Some(SchemaFormat::KnownFormat(KnownFormat::Double)))
        };
        let per_sample = |what: &str| {
            ArrayBuilder::new()
                .items(number())
                .min_items(Some(1))
                .description(Some(format!(
                    "{what}, one per sample (as many as `samples`), in every step or in none"
                )))
        };
        let sample = ArrayBuilder::new()
            .items(number())
            .min_items(Some(3))
            .max_items(Some(3))
            .description(Some("`[gx, gy, gz]`, deg/s"));
        let step = ObjectBuilder::new()
            .schema_type(Type::Object)
            .property(
                "axis",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    // A pattern, not an enum of six: generators make one enum key of `x` and `X`.
                    .pattern(Some("^[xyzXYZ]$"))
                    .description(Some(
                        "The table axis of the step: `x`, `y` or `z`, any case",
                    )),
            )
            .required("axis")
            .property(
                "rate_dps",
                number().description(Some("Commanded table rate, deg/s")),
            )
            .required("rate_dps")
            .property(
                "samples",
                ArrayBuilder::new()
                    .items(sample)
                    .min_items(Some(1))
                    .description(Some(
                        "The samples; a step (axis and rate, steps with both equal pooled) needs \
                         at least `min_samples`, 100 by default",
                    )),
            )
            .required("samples")
            .property("temp_c", per_sample("Temperature, degrees C"))
            .property("t_s", per_sample("Time stamp, s"))
            .additional_properties(Some(AdditionalProperties::FreeForm(false)));
        ObjectBuilder::new()
            .schema_type(Type::Object)
            .description(Some(
                "A session in the JSON form of docs/session-format.md: the rate-table steps \
                 with their samples.",
            ))
            .property(
                "format",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .enum_values(Some([crate::ingest::JSON_FORMAT]))
                    .description(Some("If present, exactly this")),
            )
            .property("steps", ArrayBuilder::new().items(step).min_items(Some(1)))
            .required("steps")
            .additional_properties(Some(AdditionalProperties::FreeForm(false)))
            .into()
    }
}

impl ToSchema for JsonSessionDoc {}

/// The schema of [`FitOptions::segmentation`]: what [`Segmentation`] deserialises from (the field
/// is a free JSON value only so that a wrong one gets this API's own 422 message), or `null`
/// for `auto`.
fn segmentation_schema() -> utoipa::openapi::schema::Schema {
    use utoipa::openapi::schema::{
        AdditionalProperties, ArrayBuilder, KnownFormat, ObjectBuilder, OneOfBuilder, SchemaFormat,
        Type,
    };
    let range = ArrayBuilder::new()
        .items(
            ObjectBuilder::new()
                .schema_type(Type::Number)
                .format(Some(SchemaFormat::KnownFormat(KnownFormat::Double))),
        )
        .min_items(Some(2))
        .max_items(Some(2))
        .description(Some("`[lo, hi]`, deg/s, with `lo < hi`"));
    let axis = OneOfBuilder::new()
        .item(ArrayBuilder::new().items(range).min_items(Some(1)))
        .item(ObjectBuilder::new().schema_type(Type::Null))
        .description(Some(
            "The axis's ranges; `null` or absent: the axis is segmented automatically",
        ))
        .build();
    let axis = utoipa::openapi::schema::Schema::OneOf(axis);
    let manual = ObjectBuilder::new()
        .schema_type(Type::Object)
        .property("x", axis.clone())
        .property("y", axis.clone())
        .property("z", axis);
    OneOfBuilder::new()
        .item(
            ObjectBuilder::new()
                .schema_type(Type::String)
                .enum_values(Some(["auto"])),
        )
        .item(
            ObjectBuilder::new()
                .schema_type(Type::Object)
                .property("manual", manual)
                .required("manual")
                .additional_properties(Some(AdditionalProperties::FreeForm(false))),
        )
        .item(ObjectBuilder::new().schema_type(Type::Null))
        .description(Some(
            "`\"auto\"` (the default, also `null`) or `{\"manual\": {\"x\": [[lo, hi], ...] | null, \"y\": ..., \"z\": ...}}`",
        ))
        .into()
}

/// What an upload or refit produced.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"session_id": 7, "serial": "GYRO-0001", "version": 2, "status": "active",
    "created_at": "2026-12-12T15:17:16.123Z", "algorithm_version": "gyrocal-2stage/4",
    "location": "/api/v1/devices/GYRO-0001/coefficients/versions/2",
    "rms": {
        "x": {"rms_raw_dps": 2.91, "rms_stage1_dps": 0.21, "rms_stage2_dps": 0.1, "reduction_pct": 52.4},
        "y": {"rms_raw_dps": 2.5, "rms_stage1_dps": 0.2, "rms_stage2_dps": 0.1, "reduction_pct": 50.0},
        "z": {"rms_raw_dps": 2.7, "rms_stage1_dps": 0.22, "rms_stage2_dps": 0.11, "reduction_pct": 50.0}
    }}))]
pub struct UploadResult {
    pub session_id: i64,
    pub serial: String,
    pub version: i64,
    pub status: VersionStatus,
    pub created_at: String,
    pub algorithm_version: String,
    /// Path of the new version.
    pub location: String,
    pub rms: AxesRms,
    pub acceptance: Acceptance,
}

/// The judgement of the fit against the acceptance limits of the device's model.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"passed": false, "verdict": "rejected", "reasons": ["axis x: stage-2 RMS 0.25 deg/s is above the limit 0.2 deg/s (max_rms_stage2_dps)"]}))]
pub struct Acceptance {
    /// `true`: within the limits of the device's model (or the model has none), and the
    /// version is active. `false`: rejected (stored as `rejected`, never served to a device),
    /// or not judged (`verdict` says which).
    pub passed: bool,
    /// `passed`; `rejected`; or `not_judged`: the device has no model, so no limits judged the
    /// fit ("no model: not judged"). A not-judged version is active like a passed one, but is
    /// never reported as a pass.
    pub verdict: VerdictDoc,
    /// Every limit broken, naming axis, figure, value and limit.
    pub reasons: Vec<String>,
}

fn result_response(status: StatusCode, outcome: &UploadOutcome) -> Response {
    let v = &outcome.version;
    let location = format!(
        "/api/v1/devices/{}/coefficients/versions/{}",
        v.serial, v.version
    );
    let body = UploadResult {
        session_id: outcome.session_id,
        serial: v.serial.clone(),
        version: v.version,
        status: VersionStatus::of(v.active, v.rejected_reasons.is_some()),
        created_at: v.created_at.clone(),
        algorithm_version: v.algorithm_version.clone(),
        location: location.clone(),
        rms: v.rms.into(),
        acceptance: Acceptance {
            passed: v.verdict() == Verdict::Passed,
            verdict: v.verdict().into(),
            reasons: v.rejected_reasons.clone().unwrap_or_default(),
        },
    };
    let mut response = (status, Json(body)).into_response();
    if let Ok(value) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, value);
    }
    response
}

fn joins(j: Option<JoinsParam>) -> Option<Joins> {
    j.map(|j| match j {
        JoinsParam::Independent => Joins::Independent,
        JoinsParam::Continuous => Joins::Continuous,
        JoinsParam::Mixed => Joins::Mixed,
        JoinsParam::Trend => Joins::Trend,
        JoinsParam::MixedTrend => Joins::MixedTrend,
    })
}

fn query_segmentation(text: Option<&str>) -> Result<Segmentation, ApiError> {
    match text.map(str::trim) {
        None | Some("") | Some("auto") => Ok(Segmentation::Auto),
        Some(json) => serde_json::from_str::<AxisMap<Option<Vec<[f64; 2]>>>>(json)
            .map(Segmentation::Manual)
            .map_err(|e| {
                ApiError::BadRequest(format!(
                    "segmentation must be `auto` or JSON like {{\"x\": [[-300,-50],[60,300]], \"y\": null, \"z\": null}}: {}",
                    domain_words(&e.to_string())
                ))
            }),
    }
}

fn body_segmentation(value: Option<serde_json::Value>) -> Result<Segmentation, ApiError> {
    match value {
        None | Some(serde_json::Value::Null) => Ok(Segmentation::Auto),
        Some(v) => serde_json::from_value::<Segmentation>(v).map_err(|e| {
            ApiError::Rejection {
                status: StatusCode::UNPROCESSABLE_ENTITY,
                detail: format!(
                    "segmentation must be \"auto\" or {{\"manual\": {{\"x\": [[lo, hi], ...] or null, \"y\": ..., \"z\": ...}}}}: {}",
                    domain_words(&e.to_string())
                ),
            }
        }),
    }
}

fn session_format(headers: &HeaderMap) -> Result<SessionFormat, ApiError> {
    let Some(value) = headers.get(header::CONTENT_TYPE) else {
        return Err(ApiError::UnsupportedMediaType(
            "missing Content-Type: send the session as text/csv or application/json".into(),
        ));
    };
    let essence = value
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    match essence.as_str() {
        "text/csv" => Ok(SessionFormat::Csv),
        "application/json" => Ok(SessionFormat::Json),
        other => Err(ApiError::UnsupportedMediaType(format!(
            "Content-Type {other:?} is not supported: send the session as text/csv or application/json"
        ))),
    }
}

fn check_encoding(headers: &HeaderMap, body: &[u8]) -> Result<(), ApiError> {
    let Some(value) = headers.get(header::CONTENT_ENCODING) else {
        return Ok(());
    };
    match value
        .to_str()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase()
        .as_str()
    {
        "" | "identity" => Ok(()),
        // An empty body is refused as such by the upload.
        "gzip" if body.is_empty() || body.starts_with(&GZIP_MAGIC) => Ok(()),
        "gzip" => Err(ApiError::InvalidSession(
            "Content-Encoding is gzip but the body does not start with the gzip magic bytes".into(),
        )),
        "zstd" if body.is_empty() || body.starts_with(&ZSTD_MAGIC) => Ok(()),
        "zstd" => Err(ApiError::InvalidSession(
            "Content-Encoding is zstd but the body does not start with a zstd frame's magic \
             bytes (28 b5 2f fd; a skippable frame first is not accepted)"
                .into(),
        )),
        other => Err(ApiError::UnsupportedMediaType(format!(
            "Content-Encoding {other:?} is not supported: use gzip, zstd or none"
        ))),
    }
}

fn idempotency_key(headers: &HeaderMap) -> Result<Option<IdempotencyKey>, ApiError> {
    let Some(value) = headers.get("idempotency-key") else {
        return Ok(None);
    };
    // A value that is not visible ASCII breaks the key's rule as any other does.
    let text = value.to_str().unwrap_or("\u{0}");
    Ok(Some(IdempotencyKey::parse(text)?))
}

/// Upload a session: ingest, fit, judge against the limits, store the bytes and a new version.
///
/// The same bytes for the same device (same SHA-256, whoever sent them first), or this token's
/// `Idempotency-Key` for this device again with the same bytes, return the existing result with
/// 200 instead of a new version. The key again with other bytes is 422 and stores nothing. Keys
/// are scoped to the token and the device: another token's key is another key.
///
/// The device's model decides the acceptance limits: `model` names it only for a device that
/// has none yet; a device with a model (set when first seen, or by an admin with
/// `PUT /devices/{serial}/model`) is judged by it, and another `model` is 409. The model must
/// be registered (`PUT /models/{model}`), else 422 naming the closest registered models. Model
/// names are matched exactly (after NFC).
#[utoipa::path(post, path = "/devices/{serial}/sessions", tag = "sessions",
    params(
        ("serial" = String, Path, description = "Device serial number: 1 to 64 of A-Z a-z 0-9 - _ ."),
        ("Idempotency-Key" = Option<String>, Header, max_length = 200, pattern = "^[\\x21-\\x7E]([\\x20-\\x7E]{0,198}[\\x21-\\x7E])?$", description = "1 to 200 visible ASCII characters, scoped to the token and the device: the same key with the same body returns the first result (200); with another body, 422 and nothing stored"),
        UploadQuery
    ),
    request_body(description = "The session, CSV or JSON (docs/session-format.md); optionally compressed with `Content-Encoding: gzip` or `zstd` (RFC 8878: a zstd frame of a regular level, window up to 8 MiB, no dictionary), stored as sent. Each step, an axis and a rate, needs at least `min_samples` samples (100 by default); each axis at least 3 distinct rates.",
        content(
            (CsvSessionDoc = "text/csv"),
            (JsonSessionDoc = "application/json")
        )),
    responses(
        (status = 201, description = "Stored; a new version: active if it passed the acceptance limits of the device's model, else `rejected` (see `acceptance`)", body = UploadResult,
            headers(("Location" = String, description = "The new version"))),
        (status = 200, description = "These bytes or this idempotency key were seen before: the existing result", body = UploadResult,
            headers(("Location" = String, description = "The existing version"))),
        (status = 400, description = "Invalid serial, parameter or session (CSV/JSON errors name line and column), or a gzip or zstd body that does not decode (corrupt, truncated, a zstd frame that needs a dictionary or a window over 8 MiB); nothing stored", body = Problem, content_type = "application/problem+json"),
        (status = 408, description = "The body arrived too slowly: a pause longer than the body idle timeout, or an average rate under the minimum (docs/operations.md); the connection is closed", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`model` differs from the device's model (both named), or a conflicting upload; with automatic registration (`serve --auto-register-models`), a new `model` that looks like a registered one (named)", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body larger than the limit, or a gzip or zstd body that inflates past the inflated-size limit (the detail names both sizes)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Missing or unsupported content type or encoding", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The session parses but cannot be fitted (`unfittable-session`), reading and fitting it ran past the server's fit deadline (a retry takes as long again), or this token used the Idempotency-Key for this device with another body (`idempotency-key-reused`; nothing stored), or `model` is not registered for a device without one (`unregistered-model`, naming the closest registered models; nothing stored)", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Busy: no room in the budget of bodies in flight, or no free fit worker, within the server's waits (`busy`); or the database is locked by another connection (`database-busy`)", body = Problem, content_type = "application/problem+json",
            headers(("Retry-After" = u64, description = "Seconds after which a retry may find room")))
    ))]
pub async fn upload(
    State(app): State<AppState>,
    caller: Caller,
    AppPath(raw_serial): AppPath<String>,
    AppQuery(q): AppQuery<UploadQuery>,
    headers: HeaderMap,
    AppBody(body, reservation): AppBody,
) -> Result<Response, ApiError> {
    let upload = Upload {
        serial: serial(&raw_serial)?,
        labels: UploadLabels {
            station: Label::parse("station", q.station)?,
            operator: Label::parse("operator", q.operator)?,
            model: Label::parse("model", q.model)?,
            revision: Label::parse("revision", q.revision)?,
        },
        params: FitParams::try_from(FitRequest {
            linear_range_dps: q.linear_range_dps,
            segmentation: query_segmentation(q.segmentation.as_deref())?,
            joins: joins(q.joins),
            min_samples: q.min_samples,
            max_segments: q.max_segments,
            min_steps_per_segment: q.min_steps_per_segment,
        })?,
        format: session_format(&headers)?,
        body: {
            check_encoding(&headers, &body)?;
            body
        },
        idempotency_key: idempotency_key(&headers)?,
        // The body's bytes stay reserved until this request has been answered and its job
        // has ended, whichever is later.
        reservation: Arc::new(reservation),
    };
    Ok(match app.service.upload(&caller, upload).await? {
        Uploaded::Created(outcome) => result_response(StatusCode::CREATED, &outcome),
        Uploaded::Repeated(outcome) => result_response(StatusCode::OK, &outcome),
    })
}

/// A session's metadata.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionSummary {
    pub id: i64,
    pub serial: String,
    pub station: Option<String>,
    pub operator: Option<String>,
    pub uploaded_at: String,
    /// `text/csv` or `application/json`.
    pub content_type: String,
    /// SHA-256 of the bytes as uploaded, hex.
    pub sha256: String,
    /// Size of the upload in bytes, as uploaded.
    pub size_bytes: i64,
    /// Samples (rows) accepted.
    pub row_count: i64,
    /// The fit settings of the upload.
    #[schema(value_type = Object)]
    pub settings: Box<RawValue>,
}

/// A step of the session: the per-step aggregates.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct StepDoc {
    /// `x`, `y` or `z`: the table axis excited.
    pub axis: String,
    pub rate_dps: f64,
    pub count: u64,
    /// Mean raw output `[gx, gy, gz]`, deg/s.
    pub mean: Vec<f64>,
    /// Sample covariance of the raw outputs, (deg/s)^2.
    pub covariance: Vec<Vec<f64>>,
    pub temperature_c: Option<f64>,
}

/// A session with its step table.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionDoc {
    #[serde(flatten)]
    pub summary: SessionSummary,
    #[schema(value_type = Vec<StepDoc>)]
    pub steps: Box<RawValue>,
}

fn summary(s: &SessionMeta) -> Result<SessionSummary, ApiError> {
    Ok(SessionSummary {
        id: s.id,
        serial: s.serial.clone(),
        station: s.station.clone(),
        operator: s.operator.clone(),
        uploaded_at: s.uploaded_at.clone(),
        content_type: s.content_type.clone(),
        sha256: s.sha256.clone(),
        size_bytes: s.size_bytes,
        row_count: s.row_count,
        settings: stored_json(
            "sessions",
            "settings_json",
            || format!("id {}", s.id),
            &s.settings_json,
        )?
        .to_owned(),
    })
}

/// List the sessions of a device.
#[utoipa::path(get, path = "/devices/{serial}/sessions", tag = "sessions",
    params(("serial" = String, Path, description = "Device serial number")),
    responses(
        (status = 200, description = "The device's sessions, oldest first", body = Vec<SessionSummary>),
        (status = 400, description = "Invalid serial number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn list_sessions(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<Vec<SessionSummary>>, ApiError> {
    let sessions = app.service.sessions(&serial(&raw)?).await?;
    Ok(Json(
        sessions.iter().map(summary).collect::<Result<_, _>>()?,
    ))
}

/// Get a session's metadata and step table.
#[utoipa::path(get, path = "/sessions/{id}", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    responses(
        (status = 200, description = "The session with its steps", body = SessionDoc),
        (status = 400, description = "Invalid id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn get_session(
    State(app): State<AppState>,
    AppPath(SessionPath { id }): AppPath<SessionPath>,
) -> Result<Json<SessionDoc>, ApiError> {
    let s = app.service.session(id).await?;
    let steps = stored_json(
        "sessions",
        "steps_json",
        || format!("id {id}"),
        &s.steps_json,
    )?
    .to_owned();
    Ok(Json(SessionDoc {
        summary: summary(&s)?,
        steps,
    }))
}

/// Get the session exactly as uploaded.
///
/// A gzip or zstd upload comes back as the same bytes with `Content-Encoding: gzip` or `zstd`
/// when `Accept-Encoding` takes that coding (or is absent, RFC 9110); else as the session's
/// decoded bytes.
#[utoipa::path(get, path = "/sessions/{id}/raw", tag = "sessions",
    params(
        ("id" = i64, Path, description = "Session id"),
        ("Accept-Encoding" = Option<String>, Header, description = "The content codings the client takes (RFC 9110): a session uploaded as gzip or zstd is sent as uploaded when its coding is named with q > 0 or `*` is, or when the header is absent; otherwise decoded")
    ),
    responses(
        (status = 200, description = "The original bytes; `Content-Encoding: gzip` or `zstd` for a body uploaded so, when accepted", content(
            (CsvSessionDoc = "text/csv"),
            (Object = "application/json")
        )),
        (status = 400, description = "Invalid id", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Busy: no free worker to decompress the stored bytes within the fit deadline", body = Problem, content_type = "application/problem+json",
            headers(("Retry-After" = u64, description = "Seconds after which a retry may find a worker")))
    ))]
pub async fn get_raw(
    State(app): State<AppState>,
    AppPath(SessionPath { id }): AppPath<SessionPath>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let raw = app
        .service
        .raw_session(id, |coding| accepts_coding(&headers, coding.as_str()))
        .await?;
    let content_type = HeaderValue::from_str(&raw.content_type)
        .unwrap_or(HeaderValue::from_static("application/octet-stream"));
    let mut response = (
        [
            (header::CONTENT_TYPE, content_type),
            (header::VARY, HeaderValue::from_static("accept-encoding")),
        ],
        raw.bytes,
    )
        .into_response();
    if let Some(coding) = raw.coding {
        response.headers_mut().insert(
            header::CONTENT_ENCODING,
            HeaderValue::from_static(coding.as_str()),
        );
    }
    Ok(response)
}

/// Refit a stored session with other options: a new version, made active.
#[utoipa::path(post, path = "/sessions/{id}/fit", tag = "sessions",
    params(
        ("id" = i64, Path, description = "Session id")
    ),
    request_body(content = FitOptions, description = "Fit options; all optional", content_type = "application/json"),
    responses(
        (status = 201, description = "A new version: active if it passed the acceptance limits, else `rejected`", body = UploadResult,
            headers(("Location" = String, description = "The new version"))),
        (status = 400, description = "Invalid id, options or JSON", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The device's model changed while the refit ran", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Body is not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid options, or the session cannot be fitted with them, or not within the server's fit deadline", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Busy: no room in the budget of bodies in flight, or no free fit worker, within the server's waits (`busy`); or the database is locked by another connection (`database-busy`)", body = Problem, content_type = "application/problem+json",
            headers(("Retry-After" = u64, description = "Seconds after which a retry may find room")))
    ))]
pub async fn refit(
    State(app): State<AppState>,
    AppPath(SessionPath { id }): AppPath<SessionPath>,
    caller: Caller,
    AppJson(body): AppJson<FitOptions>,
) -> Result<Response, ApiError> {
    // Checked, not stored: the audit actor is the token's name.
    Label::parse("operator", body.operator)?;
    let params = FitParams::try_from(FitRequest {
        linear_range_dps: body.linear_range_dps,
        segmentation: body_segmentation(body.segmentation)?,
        joins: joins(body.joins),
        min_samples: body.min_samples,
        max_segments: body.max_segments,
        min_steps_per_segment: body.min_steps_per_segment,
    })?;
    let outcome = app.service.refit(&caller, id, params).await?;
    Ok(result_response(StatusCode::CREATED, &outcome))
}
