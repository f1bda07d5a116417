//! Sessions: upload (ingest + fit + store in one transaction), listing, metadata with the step
//! table, the raw bytes, refits.
//!
//! Error statuses: a body that is not a readable session (CSV/JSON errors, with line and
//! column; bad gzip; empty) is 400; a session that parses but cannot be fitted is 422 with the
//! engine's message, and so is one whose reading and fit run past the fit deadline; a body over
//! the limit, or a gzip body that inflates past the inflated-size limit, 413; a body that arrives
//! too slowly 408; a missing or unsupported content type or content encoding 415; no room in the
//! budget of bodies in flight or no free fit worker 503 with `Retry-After`.

use super::AppState;
use super::auth::Caller;
use super::cache::CachedActive;
use super::devices::unknown;
use super::error::{ApiError, Problem};
use super::extract::{AppBody, AppJson, AppPath, AppQuery, domain_words, label, serial};
use super::limits::limits_of;
use super::types::{AxesRms, VersionStatus, with_member};
use crate::calib::acceptance::{Limits, evaluate};
use crate::calib::axis_map::AxisMap;
use crate::calib::budget::Budget;
use crate::calib::coefficients::CoefficientSet;
use crate::calib::error::FitError;
use crate::calib::fit::fit_within;
use crate::calib::settings::{FitSettings, Joins, Segmentation};
use crate::ingest::{
    Bounded, BoundedError, IngestError, IngestOptions, SessionFormat, read_session,
};
use crate::store::codec::CompressError;
use crate::store::{
    ActiveVersion, AxisRms, CallerKey, NewFit, NewUpload, PriorUpload, StoreError, StoredRaw,
    UploadOutcome,
};
use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::sync::Arc;
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

const GZIP_MAGIC: [u8; 2] = [0x1f, 0x8b];

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(upload, list_sessions))
        .routes(routes!(get_session))
        .routes(routes!(get_raw))
        .routes(routes!(refit))
}

#[derive(Clone, Copy, Debug, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JoinsParam {
    Continuous,
    Independent,
    Mixed,
}

/// Upload parameters: who and where, the device's model, and the fit options.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct UploadQuery {
    /// Test station that recorded the session.
    #[param(
        max_length = 128,
        pattern = "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$"
    )]
    pub station: Option<String>,
    /// Operator who ran it (session metadata; the audit actor is the token's name).
    #[param(
        max_length = 128,
        pattern = "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$"
    )]
    pub operator: Option<String>,
    /// Model or part number of the device, for a device that has none yet (it then keeps it).
    /// A device with a model is judged by its own model's limits: another value here is 409.
    /// Matched exactly, case included.
    #[param(
        max_length = 128,
        pattern = "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$"
    )]
    pub model: Option<String>,
    /// Hardware revision of the device.
    #[param(
        max_length = 128,
        pattern = "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$"
    )]
    pub revision: Option<String>,
    /// Fit stage 1 only on steps with |rate| <= this, deg/s (default: all steps).
    #[param(minimum = 0.001, maximum = 100000.0)]
    pub linear_range_dps: Option<f64>,
    /// `auto` (default), or manual ranges as JSON: `{"x": [[-300,-50],[60,300]], "y": null, "z": null}`.
    #[param(pattern = "^(auto|\\{.*\\})$")]
    pub segmentation: Option<String>,
    /// How stage-2 segments meet: `mixed` (default: continuous, with a jump only where the data pay for one), `continuous` or `independent` (docs/stage2.md).
    #[param(inline)]
    pub joins: Option<JoinsParam>,
    /// Fewest samples a step may have (default 100).
    #[param(minimum = 1, maximum = 10000000)]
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
    #[schema(minimum = 1, maximum = 10000000)]
    #[serde(default, deserialize_with = "integral")]
    pub min_samples: Option<u64>,
    #[schema(minimum = 1, maximum = 64)]
    #[serde(default, deserialize_with = "integral")]
    pub max_segments: Option<usize>,
    #[schema(minimum = 2, maximum = 1000)]
    #[serde(default, deserialize_with = "integral")]
    pub min_steps_per_segment: Option<usize>,
    /// Who asks for the refit (checked; the audit actor is the token's name).
    #[schema(
        max_length = 128,
        pattern = "^[^\\u0000-\\u001F\\u007F-\\u009F\\u061C\\u200E\\u200F\\u202A-\\u202E\\u2066-\\u2069]*$"
    )]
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
    "created_at": "2026-12-12T15:17:16.123Z", "algorithm_version": "gyrocal-2stage/2",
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
#[schema(example = json!({"passed": false, "reasons": ["axis x: stage-2 RMS 0.25 deg/s is above the limit 0.2 deg/s (max_rms_stage2_dps)"]}))]
pub struct Acceptance {
    /// `true`: within the limits (or the model has none), the version is active; `false`: it
    /// is stored as `rejected` and never served to a device.
    pub passed: bool,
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
            passed: v.rejected_reasons.is_none(),
            reasons: v.rejected_reasons.clone().unwrap_or_default(),
        },
    };
    let mut response = (status, Json(body)).into_response();
    if let Ok(value) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, value);
    }
    response
}

fn check_range(name: &str, v: Option<f64>) -> Result<Option<f64>, ApiError> {
    match v {
        Some(x) if !(x.is_finite() && (0.001..=100_000.0).contains(&x)) => {
            Err(ApiError::BadRequest(format!(
                "{name} must be a number from 0.001 to 100000 deg/s"
            )))
        }
        other => Ok(other),
    }
}

fn check_int<T: PartialOrd + Copy + std::fmt::Display>(
    name: &str,
    v: Option<T>,
    lo: T,
    hi: T,
) -> Result<Option<T>, ApiError> {
    match v {
        Some(x) if x < lo || x > hi => Err(ApiError::BadRequest(format!(
            "{name} must be from {lo} to {hi}"
        ))),
        other => Ok(other),
    }
}

struct Options {
    settings: FitSettings,
    ingest: IngestOptions,
}

#[allow(clippy::too_many_arguments)]
fn options(
    linear_range_dps: Option<f64>,
    segmentation: Segmentation,
    joins: Option<JoinsParam>,
    min_samples: Option<u64>,
    max_segments: Option<usize>,
    min_steps_per_segment: Option<usize>,
) -> Result<Options, ApiError> {
    let defaults = FitSettings::default();
    let settings = FitSettings {
        linear_range_dps: check_range("linear_range_dps", linear_range_dps)?,
        segmentation,
        joins: match joins {
            Some(JoinsParam::Independent) => Joins::Independent,
            Some(JoinsParam::Continuous) => Joins::Continuous,
            Some(JoinsParam::Mixed) => Joins::Mixed,
            None => defaults.joins,
        },
        min_steps_per_segment: check_int("min_steps_per_segment", min_steps_per_segment, 2, 1000)?
            .unwrap_or(defaults.min_steps_per_segment),
        max_segments: check_int("max_segments", max_segments, 1, 64)?,
    };
    let ingest = IngestOptions {
        min_samples: check_int("min_samples", min_samples, 1, 10_000_000)?
            .unwrap_or(IngestOptions::default().min_samples),
    };
    Ok(Options { settings, ingest })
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

/// The CPU-bound part of an upload or refit, run off the async runtime.
struct Fitted {
    fit: NewFit,
    steps_json: String,
    /// The fit settings of the new set, stored with the session.
    settings_json: String,
    rows: u64,
}

fn axis_rms(set: &CoefficientSet) -> [AxisRms; 3] {
    let a = &set.metrics.axes;
    [&a.x, &a.y, &a.z].map(|m| AxisRms {
        rms_raw_dps: m.errors.rms_raw_dps,
        rms_stage1_dps: m.errors.rms_stage1_dps,
        rms_stage2_dps: m.errors.rms_stage2_dps,
        reduction_pct: m.errors.reduction_pct,
    })
}

/// The bounds of one job: the pool's budget, and the inflated-size limit of a gzip body.
struct JobBounds<'b> {
    budget: &'b Budget,
    inflated_limit: u64,
}

fn ingest_and_fit(
    body: &[u8],
    format: SessionFormat,
    options: &Options,
    limits: Option<&Limits>,
    bounds: JobBounds<'_>,
) -> Result<Fitted, ApiError> {
    let reader = Bounded::new(body, bounds.inflated_limit, bounds.budget.clone())
        .map_err(|e| session_error(e, body.len()))?;
    let parsed =
        read_session(reader, format, &options.ingest).map_err(|e| session_error(e, body.len()))?;
    let started = std::time::Instant::now();
    let fitted = fit_within(&parsed.steps, &options.settings, bounds.budget);
    super::observability::record_fit(started.elapsed(), fitted.is_ok());
    let set = fitted
        .map_err(|e| match e {
            FitError::OutOfBudget(out) => super::fit_pool::out_of_budget(out),
            other => ApiError::Unfittable(other.to_string()),
        })?
        .coefficients;
    let rms = axis_rms(&set);
    if rms
        .iter()
        .flat_map(|r| {
            [
                r.rms_raw_dps,
                r.rms_stage1_dps,
                r.rms_stage2_dps,
                r.reduction_pct,
            ]
        })
        .any(|v| !v.is_finite())
    {
        return Err(ApiError::Unfittable(
            "the fit produced non-finite RMS figures (e.g. a zero stage-1 error)".into(),
        ));
    }
    let violations = limits.map(|l| evaluate(&set, l)).unwrap_or_default();
    let rejected_reasons = (!violations.is_empty())
        .then(|| violations.into_iter().map(|v| v.reason).collect::<Vec<_>>());
    if rejected_reasons.is_some() {
        super::observability::record_fit_rejected();
    }
    let coefficients_json =
        serde_json::to_string(&set).map_err(|e| ApiError::Internal(e.to_string()))?;
    let steps_json =
        serde_json::to_string(&parsed.steps).map_err(|e| ApiError::Internal(e.to_string()))?;
    let settings_json =
        serde_json::to_string(&set.settings).map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok(Fitted {
        fit: NewFit {
            coefficients_json,
            algorithm_version: set.algorithm_version.clone(),
            rms,
            rejected_reasons,
        },
        steps_json,
        settings_json,
        rows: parsed.rows,
    })
}

/// An ingest error as the client sees it: a bound that a [`Bounded`] reader hit, or an invalid
/// session. `compressed` is the size of the body as sent.
fn session_error(error: IngestError, compressed: usize) -> ApiError {
    match BoundedError::of(&error) {
        Some(BoundedError::InflatedTooLarge { limit }) => ApiError::PayloadTooLarge(format!(
            "the gzip body of {compressed} bytes inflates to more than {limit} bytes, the \
             server's limit on an inflated session (--inflated-limit; by default {} x the body \
             limit)",
            super::inflight::INFLATE_FACTOR
        )),
        Some(BoundedError::OutOfBudget(out)) => super::fit_pool::out_of_budget(*out),
        Some(bounded) => ApiError::InvalidSession(bounded.to_string()),
        None => ApiError::InvalidSession(error.to_string()),
    }
}

fn session_format(headers: &HeaderMap) -> Result<(SessionFormat, &'static str), ApiError> {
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
        "text/csv" => Ok((SessionFormat::Csv, "text/csv")),
        "application/json" => Ok((SessionFormat::Json, "application/json")),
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
        "gzip" if body.starts_with(&GZIP_MAGIC) => Ok(()),
        "gzip" => Err(ApiError::InvalidSession(
            "Content-Encoding is gzip but the body does not start with the gzip magic bytes".into(),
        )),
        other => Err(ApiError::UnsupportedMediaType(format!(
            "Content-Encoding {other:?} is not supported: use gzip or none"
        ))),
    }
}

fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(value) = headers.get("idempotency-key") else {
        return Ok(None);
    };
    match value.to_str() {
        Ok(s) if !s.trim().is_empty() && s.len() <= 200 => Ok(Some(s.trim().to_string())),
        _ => Err(ApiError::BadRequest(
            "Idempotency-Key must be 1 to 200 visible ASCII characters".into(),
        )),
    }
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
/// `PUT /devices/{serial}/model`) is judged by it, and another `model` is 409. Model names are
/// matched exactly, case included.
#[utoipa::path(post, path = "/devices/{serial}/sessions", tag = "sessions",
    params(
        ("serial" = String, Path, pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$", description = "Device serial number: 1 to 64 of A-Z a-z 0-9 - _ ."),
        ("Idempotency-Key" = Option<String>, Header, max_length = 200, pattern = "^[\\x21-\\x7E]([\\x20-\\x7E]{0,198}[\\x21-\\x7E])?$", description = "1 to 200 visible ASCII characters, scoped to the token and the device: the same key with the same body returns the first result (200); with another body, 422 and nothing stored"),
        UploadQuery
    ),
    request_body(description = "The session, CSV or JSON (docs/session-format.md); optionally gzip (`Content-Encoding: gzip`). Each step, an axis and a rate, needs at least `min_samples` samples (100 by default); each axis at least 3 distinct rates.",
        content(
            (CsvSessionDoc = "text/csv"),
            (JsonSessionDoc = "application/json")
        )),
    responses(
        (status = 201, description = "Stored; a new version: active if it passed the acceptance limits of the device's model, else `rejected` (see `acceptance`)", body = UploadResult,
            headers(("Location" = String, description = "The new version"))),
        (status = 200, description = "These bytes or this idempotency key were seen before: the existing result", body = UploadResult,
            headers(("Location" = String, description = "The existing version"))),
        (status = 400, description = "Invalid serial, parameter or session (CSV/JSON errors name line and column)", body = Problem, content_type = "application/problem+json"),
        (status = 408, description = "The body arrived too slowly: a pause longer than the body idle timeout, or an average rate under the minimum (docs/operations.md); the connection is closed", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`model` differs from the device's model (both named), or a conflicting upload", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body larger than the limit, or a gzip body that inflates past the inflated-size limit (the detail names both sizes)", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Missing or unsupported content type or encoding", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "The session parses but cannot be fitted (`unfittable-session`), reading and fitting it ran past the server's fit deadline (a retry takes as long again), or this token used the Idempotency-Key for this device with another body (`idempotency-key-reused`; nothing stored)", body = Problem, content_type = "application/problem+json"),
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
    // The body's bytes stay reserved until this request has been answered and its job has
    // ended, whichever is later.
    let reservation = Arc::new(reservation);
    let serial = serial(&raw_serial)?;
    let station = label("station", q.station)?;
    let operator = label("operator", q.operator)?;
    let model = label("model", q.model)?;
    let revision = label("revision", q.revision)?;
    let options = options(
        q.linear_range_dps,
        query_segmentation(q.segmentation.as_deref())?,
        q.joins,
        q.min_samples,
        q.max_segments,
        q.min_steps_per_segment,
    )?;
    let (format, content_type) = session_format(&headers)?;
    if body.is_empty() {
        return Err(ApiError::InvalidSession(
            "the body is empty: send the session's CSV or JSON".into(),
        ));
    }
    check_encoding(&headers, &body)?;
    let key = idempotency_key(&headers)?;
    let actor = caller.name.clone();
    // Hashing a body of up to the size limit takes milliseconds: not on a runtime worker.
    let hashed = body.clone();
    let sha256 = tokio::task::spawn_blocking(move || crate::hex::encode(&Sha256::digest(&hashed)))
        .await
        .map_err(|e| ApiError::Internal(format!("hashing task failed: {e}")))?;
    let caller_key = key.as_deref().map(|key| CallerKey {
        token_id: caller.token_id,
        key,
    });
    if let Some(prior) = app
        .repo
        .find_upload(serial.as_str(), &sha256, caller_key)
        .await?
    {
        return replay(prior, &sha256, key.as_deref());
    }
    let size_bytes = body.len() as i64;
    // The device's own model judges it; the upload's `model` only names the model of a device
    // that has none yet.
    let device_model = app
        .repo
        .device(serial.as_str())
        .await?
        .and_then(|d| d.model);
    let judged_model = match (device_model, model) {
        (Some(device), Some(request)) if device != request => {
            return Err(StoreError::ModelConflict {
                serial: serial.as_str().to_string(),
                device: Some(device),
                request: Some(request),
            }
            .into());
        }
        (Some(device), _) => Some(device),
        (None, request) => request,
    };
    let limits = limits_of(&app, judged_model.as_deref()).await?;
    // The body moves into the job, the one holder left once hashed: `keep_raw` can then take
    // a client's gzip as it is, without a copy, and a plain body is freed before the insert.
    let held = reservation.clone();
    let inflated_limit = app.inflated_limit;
    let (fitted, raw) = app
        .fit_pool
        .run(move |budget| {
            let _held = held;
            let bounds = JobBounds {
                budget,
                inflated_limit,
            };
            let fitted = ingest_and_fit(&body, format, &options, limits.as_ref(), bounds)?;
            let raw = keep_raw(body, budget)?;
            Ok((fitted, raw))
        })
        .await?;
    let upload = NewUpload {
        serial: serial.as_str().to_string(),
        model: judged_model,
        revision,
        station,
        operator,
        actor,
        content_type: content_type.to_string(),
        raw,
        sha256: sha256.clone(),
        size_bytes,
        row_count: fitted.rows as i64,
        steps_json: fitted.steps_json,
        settings_json: fitted.settings_json,
        idempotency_key: key.clone(),
        uploaded_by: Some(caller.token_id),
        fit: fitted.fit,
    };
    match app.repo.insert_upload(upload).await {
        Ok(outcome) => {
            cache_outcome(&app, &outcome);
            Ok(result_response(StatusCode::CREATED, &outcome))
        }
        Err(StoreError::Conflict(message)) => {
            // A concurrent upload of the same bytes or key won the race: answer as if it had
            // come first.
            match app
                .repo
                .find_upload(serial.as_str(), &sha256, caller_key)
                .await?
            {
                Some(prior) => replay(prior, &sha256, key.as_deref()),
                None => Err(ApiError::Conflict(message)),
            }
        }
        Err(e) => Err(e.into()),
    }
}

/// The answer to an upload that repeats an earlier one: its result (200), unless the caller's
/// idempotency key came with other bytes than the first time (422, nothing written).
fn replay(prior: PriorUpload, sha256: &str, key: Option<&str>) -> Result<Response, ApiError> {
    if prior.by_key && prior.sha256 != sha256 {
        return Err(ApiError::IdempotencyKeyReused(format!(
            "Idempotency-Key {:?} was used by this token for session {} of this device with \
             another body (SHA-256 {}; this body's is {sha256}); nothing was stored. Use a new \
             key for a new session",
            key.unwrap_or_default(),
            prior.outcome.session_id,
            prior.sha256
        )));
    }
    Ok(result_response(StatusCode::OK, &prior.outcome))
}

/// The raw bytes to store (`store::codec`): the client's gzip untouched, else the zstd of the
/// exact bytes, compressed within the job's budget.
fn keep_raw(body: Bytes, budget: &Budget) -> Result<StoredRaw, ApiError> {
    StoredRaw::compress(body, || budget.check()).map_err(|e| match e {
        CompressError::Stopped(out) => super::fit_pool::out_of_budget(out),
        CompressError::Io(e) => ApiError::Internal(format!("compressing the raw session: {e}")),
    })
}

/// Caches the version a write made active (newest generation wins). A rejected version was not
/// made active: the device keeps what it had, and so does the cache.
fn cache_outcome(app: &AppState, outcome: &UploadOutcome) {
    if !outcome.version.active {
        return;
    }
    let active = ActiveVersion {
        version: outcome.version.clone(),
        generation: outcome.generation,
    };
    let serial = active.version.serial.as_str();
    match CachedActive::render(&active, &app.signing_key) {
        Ok(entry) => {
            app.cache.put(serial, entry);
        }
        Err(e) => tracing::error!(error = %e, serial, "rendering the coefficient cache"),
    }
}

/// A session's metadata.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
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
    pub settings: serde_json::Value,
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
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SessionDoc {
    #[serde(flatten)]
    pub summary: SessionSummary,
    pub steps: Vec<StepDoc>,
}

fn summary(s: &crate::store::SessionMeta) -> SessionSummary {
    SessionSummary {
        id: s.id,
        serial: s.serial.clone(),
        station: s.station.clone(),
        operator: s.operator.clone(),
        uploaded_at: s.uploaded_at.clone(),
        content_type: s.content_type.clone(),
        sha256: s.sha256.clone(),
        size_bytes: s.size_bytes,
        row_count: s.row_count,
        settings: serde_json::from_str(&s.settings_json).unwrap_or(serde_json::Value::Null),
    }
}

/// List the sessions of a device.
#[utoipa::path(get, path = "/devices/{serial}/sessions", tag = "sessions",
    params(("serial" = String, Path, pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$", description = "Device serial number")),
    responses(
        (status = 200, description = "The device's sessions, oldest first", body = Vec<SessionSummary>),
        (status = 400, description = "Invalid serial number", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "Unknown device", body = Problem, content_type = "application/problem+json")
    ))]
pub async fn list_sessions(
    State(app): State<AppState>,
    AppPath(raw): AppPath<String>,
) -> Result<Json<Vec<SessionSummary>>, ApiError> {
    let serial = serial(&raw)?;
    if app.repo.device(serial.as_str()).await?.is_none() {
        return Err(unknown(serial.as_str()));
    }
    let sessions = app.repo.list_sessions(serial.as_str()).await?;
    Ok(Json(sessions.iter().map(summary).collect()))
}

fn no_session(id: i64) -> ApiError {
    ApiError::NotFound(format!("no session with id {id}"))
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
    AppPath(id): AppPath<i64>,
) -> Result<Response, ApiError> {
    let s = app.repo.session(id).await?.ok_or_else(|| no_session(id))?;
    // The stored steps are the engine's JSON; splice them in unchanged.
    let meta = serde_json::to_vec(&summary(&s)).map_err(|e| ApiError::Internal(e.to_string()))?;
    let out = with_member(meta, "steps", s.steps_json.as_bytes());
    Ok(([(header::CONTENT_TYPE, "application/json")], out).into_response())
}

/// Get the session exactly as uploaded.
///
/// A gzip upload comes back as the same gzip bytes with `Content-Encoding: gzip`.
#[utoipa::path(get, path = "/sessions/{id}/raw", tag = "sessions",
    params(("id" = i64, Path, description = "Session id")),
    responses(
        (status = 200, description = "The original bytes", content(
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
    AppPath(id): AppPath<i64>,
) -> Result<Response, ApiError> {
    let raw = app
        .repo
        .raw_session(id)
        .await?
        .ok_or_else(|| no_session(id))?;
    let content_type = HeaderValue::from_str(&raw.content_type)
        .unwrap_or(HeaderValue::from_static("application/octet-stream"));
    if let Some(gzip) = raw.stored.client_gzip() {
        return Ok((
            [
                (header::CONTENT_TYPE, content_type),
                (header::CONTENT_ENCODING, HeaderValue::from_static("gzip")),
            ],
            gzip.to_vec(),
        )
            .into_response());
    }
    let limit = app.inflated_limit;
    let bytes = app
        .fit_pool
        .run(move |_budget| Ok(raw.original(limit)?))
        .await?;
    Ok(([(header::CONTENT_TYPE, content_type)], Bytes::from(bytes)).into_response())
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
    AppPath(id): AppPath<i64>,
    caller: Caller,
    AppJson(body): AppJson<FitOptions>,
) -> Result<Response, ApiError> {
    label("operator", body.operator)?;
    let actor = caller.name;
    let options = options(
        body.linear_range_dps,
        body_segmentation(body.segmentation)?,
        body.joins,
        body.min_samples,
        body.max_segments,
        body.min_steps_per_segment,
    )?;
    let raw = app
        .repo
        .raw_session(id)
        .await?
        .ok_or_else(|| no_session(id))?;
    let format = if raw.content_type == "application/json" {
        SessionFormat::Json
    } else {
        SessionFormat::Csv
    };
    let judged_model = app.repo.device(&raw.serial).await?.and_then(|d| d.model);
    let limits = limits_of(&app, judged_model.as_deref()).await?;
    // Stored bytes are gzip; the readers decompress gzip themselves.
    // The stored session was readable when it was uploaded: if it is not now, the options (a
    // larger `min_samples`) or a lower inflated-size limit are why, and the session cannot be
    // fitted with them (422).
    let mut reservation = super::inflight::Reservation::default();
    app.inflight
        .reserve(&mut reservation, raw.stored.bytes().len() as u64)
        .await?;
    let inflated_limit = app.inflated_limit;
    let fitted = app
        .fit_pool
        .run(move |budget| {
            let _reservation = reservation;
            let bounds = JobBounds {
                budget,
                inflated_limit,
            };
            let readable = raw.readable(inflated_limit).map_err(|e| match e {
                e @ StoreError::RawTooLarge { .. } => ApiError::Unfittable(e.to_string()),
                e => e.into(),
            })?;
            ingest_and_fit(&readable, format, &options, limits.as_ref(), bounds).map_err(
                |e| match e {
                    ApiError::InvalidSession(message) | ApiError::PayloadTooLarge(message) => {
                        ApiError::Unfittable(message)
                    }
                    other => other,
                },
            )
        })
        .await?;
    let outcome = app
        .repo
        .insert_refit(id, &actor, judged_model.as_deref(), fitted.fit)
        .await?
        .ok_or_else(|| no_session(id))?;
    cache_outcome(&app, &outcome);
    Ok(result_response(StatusCode::CREATED, &outcome))
}
