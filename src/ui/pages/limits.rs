//! A model's acceptance limits: shown to every viewer; an admin sets them with a form (CSRF
//! token, a confirmation step) that calls [`crate::service::Service::set_limits`], the use case
//! of `PUT /api/v1/models/{model}/limits`. Nothing is written until the confirmation, and never
//! when any field is wrong.

use super::super::layout;
use super::super::session::Viewer;
use super::super::{UiState, error_page};
use super::PageForm;
use super::{admin_only, form_from_session, limits_href};
use crate::calib::acceptance::Limits;
use crate::http::ApiError;
use crate::service::Label;
use crate::service::error::ServiceError;
use crate::service::limits::StoredLimits;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Redirect, Response};
use maud::{Markup, html};
use serde::Deserialize;

const SETTING: &str = "setting acceptance limits";
/// The longest value a field takes (a number needs far fewer characters).
const FIELD_MAX_CHARS: usize = 32;

/// One limit: its name in the API (and the form), its label, and how to read and write it.
struct Field {
    name: &'static str,
    label: &'static str,
    hint: &'static str,
    get: fn(&Limits) -> Option<f64>,
    set: fn(&mut Limits, Option<f64>),
}

/// A [`Field`] of the [`Limits`] member `$name`.
macro_rules! field {
    ($name:ident, $label:literal, $hint:literal) => {
        Field {
            name: stringify!($name),
            label: $label,
            hint: $hint,
            get: |l| l.$name,
            set: |l, v| l.$name = v,
        }
    };
}

const FIELDS: [Field; 6] = [
    field!(
        max_rms_stage2_dps,
        "Max stage-2 RMS, deg/s",
        "largest stage-2 RMS error of any axis; 0 or more"
    ),
    field!(
        max_abs_bias_dps,
        "Max |bias|, deg/s",
        "largest absolute bias of any axis; 0 or more"
    ),
    field!(
        min_scale_factor,
        "Min scale factor",
        "e.g. 0.98; 0 or more, not above the max"
    ),
    field!(max_scale_factor, "Max scale factor", "e.g. 1.02; 0 or more"),
    field!(
        max_nonlinearity_ppm,
        "Max stage-2 nonlinearity, ppm of full scale",
        "0 or more"
    ),
    field!(
        min_reduction_pct,
        "Min reduction of the RMS error by stage 2, %",
        "may be negative"
    ),
];

/// A number as the page shows it and the form reads it back: the shortest text that parses to
/// it, never with an exponent (1e-6 is 0.000001).
fn text(v: Option<f64>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// What the form sent, field by field (as typed), and the errors naming their fields.
struct Entered {
    values: Vec<(&'static str, String)>,
    errors: Vec<(&'static str, String)>,
}

impl Entered {
    fn value(&self, name: &str) -> &str {
        self.values
            .iter()
            .find(|(n, _)| *n == name)
            .map_or("", |(_, v)| v.as_str())
    }
    fn error(&self, name: &str) -> Option<&str> {
        self.errors
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, e)| e.as_str())
    }
    fn of(limits: Option<&Limits>) -> Self {
        Entered {
            values: FIELDS
                .iter()
                .map(|f| (f.name, text(limits.and_then(f.get))))
                .collect(),
            errors: vec![],
        }
    }
}

/// Reads the form's limit fields: each empty (no limit) or a number. The limits must then pass
/// [`Limits::validate`], whose message names its field. Fields the form does not have are refused.
fn parse(form: &[(String, String)]) -> (Entered, Option<Limits>) {
    let mut entered = Entered {
        values: vec![],
        errors: vec![],
    };
    for (name, _) in form {
        if name != "csrf" && name != "confirm" && !FIELDS.iter().any(|f| f.name == name) {
            entered.errors.push((
                "",
                format!(
                    "the form has no field {:?}",
                    name.chars().take(64).collect::<String>()
                ),
            ));
        }
    }
    let mut limits = Limits::default();
    for f in &FIELDS {
        let mut given = form.iter().filter(|(n, _)| n == f.name);
        let raw = given.next().map_or("", |(_, v)| v.trim());
        entered
            .values
            .push((f.name, raw.chars().take(FIELD_MAX_CHARS).collect()));
        let problem = if given.next().is_some() {
            Some("is given twice".to_string())
        } else if raw.is_empty() {
            None
        } else if raw.chars().count() > FIELD_MAX_CHARS {
            Some(format!("is longer than {FIELD_MAX_CHARS} characters"))
        } else {
            match raw.parse::<f64>() {
                Ok(v) => {
                    (f.set)(&mut limits, Some(v));
                    None
                }
                Err(_) => Some(format!("{raw:?} is not a number")),
            }
        };
        if let Some(p) = problem {
            entered
                .errors
                .push((f.name, format!("{} ({}) {p}", f.label, f.name)));
        }
    }
    if entered.errors.is_empty()
        && let Err(reason) = limits.validate()
    {
        // The message starts with the name of the limit it is about.
        let field = FIELDS.iter().find(|f| reason.starts_with(f.name));
        entered.errors.push((
            field.map_or("", |f| f.name),
            format!("{}: {reason}", field.map_or("The limits", |f| f.label)),
        ));
    }
    let ok = entered.errors.is_empty();
    (entered, ok.then_some(limits))
}

/// The model's limits now (`None`: none are set, every fit passes).
async fn current(ui: &UiState, model: &Label) -> Result<Option<StoredLimits>, ApiError> {
    match ui.app.service.limits(model).await {
        Ok(stored) => Ok(Some(stored)),
        Err(ServiceError::NotFound(_)) => Ok(None),
        Err(e) => Err(e.into()),
    }
}

fn limits_table(id: &str, limits: &Limits) -> Markup {
    html! {
        table id=(id) {
            thead { tr { th scope="col" { "Limit" } th scope="col" { "Name in the API" } th.num scope="col" { "Value" } } }
            tbody { @for f in &FIELDS { tr data-limit=(f.name) {
                td { (f.label) } td.mono { (f.name) }
                td.num { @match (f.get)(limits) { Some(v) => { (v) }, None => { span.muted { "none" } } } }
            } } }
        }
    }
}

fn shown(model: &Label, stored: Option<&StoredLimits>) -> Markup {
    html! {
        @match stored {
            None => { p #no-limits { "No acceptance limits are set for model " (model.as_str()) ": every successful fit passes." } }
            Some(s) => {
                (limits_table("current-limits", &s.limits))
                p #limits-set { "Set " (s.record.updated_at) " by " (s.record.updated_by) "." }
            }
        }
    }
}

/// Every change of the model's limits, newest first (what `GET .../limits/history` returns):
/// who set which limits when, one row a change, an empty cell for no limit.
fn changes_table(changes: &[StoredLimits]) -> Markup {
    html! {
        @if !changes.is_empty() {
            h2 { "Changes" }
            div.scroll { table #limits-changes {
                caption { "Every change of these limits, newest first (the first is in force)" }
                thead { tr {
                    th scope="col" { "Set at (UTC)" } th scope="col" { "By" }
                    @for f in &FIELDS { th.num scope="col" { (f.label) } }
                } }
                tbody { @for c in changes { tr {
                    td.mono { (c.record.updated_at) } td { (c.record.updated_by) }
                    @for f in &FIELDS { td.num { (text((f.get)(&c.limits))) } }
                } } }
            } }
        }
    }
}

fn form(viewer: &Viewer, model: &Label, entered: &Entered) -> Markup {
    let described = |f: &Field| {
        if entered.error(f.name).is_some() {
            format!("{0}-hint {0}-error", f.name)
        } else {
            format!("{}-hint", f.name)
        }
    };
    html! {
        h2 { "Set the limits" }
        p { "Each limit applies to every axis; leave a field empty for no limit. Uploads and refits from now on are judged by the new limits; versions already stored keep their verdict." }
        @if !entered.errors.is_empty() {
            div #form-errors .error role="alert" {
                p { strong { "The limits were not saved:" } }
                ul { @for (field, e) in &entered.errors { li {
                    @if field.is_empty() { (e) } @else { a href={"#" (field)} { (e) } }
                } } }
            }
        }
        form.limits method="post" action=(limits_href(model.as_str())) {
            input type="hidden" name="csrf" value=(viewer.csrf);
            @for f in &FIELDS {
                div.field {
                    label for=(f.name) { (f.label) }
                    input id=(f.name) name=(f.name) type="text" inputmode="decimal" autocomplete="off"
                        maxlength=(FIELD_MAX_CHARS) value=(entered.value(f.name))
                        aria-describedby=(described(f)) aria-invalid=[entered.error(f.name).map(|_| "true")];
                    span.muted id={(f.name) "-hint"} { (f.hint) }
                    @if let Some(e) = entered.error(f.name) { span.field-error id={(f.name) "-error"} { (e) } }
                }
            }
            button type="submit" { "Review the new limits" }
        }
    }
}

fn page_body(
    viewer: &Viewer,
    model: &Label,
    stored: Option<&StoredLimits>,
    entered: Option<Entered>,
    saved: bool,
) -> Markup {
    html! {
        h1 { "Acceptance limits · model " (model.as_str()) }
        @if saved { p.notice role="status" { "The new limits are saved and judge every later upload and refit of model " (model.as_str()) "." } }
        (shown(model, stored))
        @if viewer.is_admin() {
            (form(viewer, model, &entered.unwrap_or_else(|| Entered::of(stored.map(|s| &s.limits)))))
        } @else {
            p.muted { "Only an admin can change the limits." }
        }
    }
}

#[derive(Deserialize, Default)]
pub struct Params {
    saved: Option<u8>,
}

pub async fn page(
    State(ui): State<UiState>,
    viewer: Viewer,
    Path(raw): Path<String>,
    Query(p): Query<Params>,
) -> Response {
    let result = async {
        let model = Label::required("model", raw)?;
        let stored = current(&ui, &model).await?;
        let changes = ui.app.service.limits_history(&model).await?;
        let body = html! {
            (page_body(&viewer, &model, stored.as_ref(), None, p.saved.is_some()))
            (changes_table(&changes))
        };
        Ok::<_, ApiError>(layout::page(
            &viewer,
            &format!("Limits of {}", model.as_str()),
            body,
        ))
    }
    .await;
    result.unwrap_or_else(error_page)
}

fn confirmation(
    viewer: &Viewer,
    model: &Label,
    old: Option<&StoredLimits>,
    new: &Limits,
) -> Markup {
    html! {
        h1 { "Set these limits for model " (model.as_str()) "?" }
        p { "Uploads and refits of model " (model.as_str()) " from now on are judged by them; a fit outside any of them is stored as rejected and never served to a device." }
        table #review {
            thead { tr { th scope="col" { "Limit" } th.num scope="col" { "Now" } th.num scope="col" { "New" } } }
            tbody { @for f in &FIELDS {
                @let (was, will) = (old.and_then(|s| (f.get)(&s.limits)), (f.get)(new));
                tr data-limit=(f.name) .changed[was != will] {
                    td { (f.label) }
                    td.num { @match was { Some(v) => { (v) }, None => { "none" } } }
                    td.num { @match will { Some(v) => { (v) }, None => { "none" } } }
                }
            } }
        }
        form method="post" action=(limits_href(model.as_str())) {
            input type="hidden" name="csrf" value=(viewer.csrf);
            input type="hidden" name="confirm" value="yes";
            @for f in &FIELDS { input type="hidden" name=(f.name) value=(text((f.get)(new))); }
            button type="submit" { "Yes, set these limits for " (model.as_str()) }
            " "
            a href=(limits_href(model.as_str())) { "Cancel" }
        }
    }
}

/// The form's post: refused without the session's CSRF token or the role admin; with a wrong
/// field, the form again with the errors (400); else the confirmation page; once confirmed, the
/// service sets the limits and the browser is sent to the page, which shows them.
pub async fn save(
    State(ui): State<UiState>,
    viewer: Viewer,
    headers: HeaderMap,
    Path(raw): Path<String>,
    PageForm(sent): PageForm<Vec<(String, String)>>,
) -> Response {
    let result = async {
        let csrf = sent
            .iter()
            .find(|(n, _)| n == "csrf")
            .map_or("", |(_, v)| v.as_str());
        form_from_session(&viewer, &headers, csrf)?;
        admin_only(&viewer, SETTING)?;
        let model = Label::required("model", raw)?;
        let (entered, limits) = parse(&sent);
        let Some(limits) = limits else {
            let stored = current(&ui, &model).await?;
            let body = page_body(&viewer, &model, stored.as_ref(), Some(entered), false);
            let mut r = layout::page(&viewer, "Limits not saved", body);
            *r.status_mut() = StatusCode::BAD_REQUEST;
            return Ok(r);
        };
        let confirmed = sent.iter().any(|(n, v)| n == "confirm" && v == "yes");
        if !confirmed {
            let stored = current(&ui, &model).await?;
            let body = confirmation(&viewer, &model, stored.as_ref(), &limits);
            return Ok(layout::page(&viewer, "Confirm the limits", body));
        }
        let href = limits_href(model.as_str());
        ui.app
            .service
            .set_limits(model, limits, &viewer.caller.name)
            .await?;
        Ok::<_, ApiError>(Redirect::to(&format!("{href}?saved=1")).into_response())
    }
    .await;
    result.unwrap_or_else(error_page)
}
