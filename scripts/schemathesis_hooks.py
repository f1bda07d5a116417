"""Schemathesis hooks for scripts/schemathesis.sh (loaded through SCHEMATHESIS_HOOKS).

Every check stays enabled. The one hook below drops a `positive_data_acceptance` (ST202,
"schema-valid request rejected") failure only where the request is valid by the schema but not
by a rule that JSON Schema cannot state, and only when the server's problem document names
exactly that rule. Any other rejection of schema-valid data (a wrong status, a problem of
another type, a 5xx) still fails the run, as does every other check on the same response.

The false positives, each with the problem type it must carry to be dropped:

* POST /api/v1/devices/{serial}/sessions, 400 `invalid-session` or 422 `unfittable-session`:
  the body's schema is "a string" (text/csv) or "an object" (JSON); whether that text is a
  calibration session (a CSV header, numbers, at least `min_samples` samples per step, enough
  steps to fit) is the content of the document, not its shape. Schemathesis' random strings are
  never sessions.
* POST /api/v1/devices/{serial}/sessions, 409 `conflict` with "never by an upload": a device's
  model is fixed when it is first seen (or by an admin), so a later upload naming another
  `model` is refused; whether a value is "another" depends on what was stored before, not on
  the request.
* POST /api/v1/devices/{serial}/sessions and PUT /api/v1/devices/{serial}/model, 422
  `unregistered-model`: a model must be registered (PUT /api/v1/models/{model}) before a device
  is given it; whether a name is registered is state, not shape.
* PUT /api/v1/models/{model}, PUT /api/v1/models/{model}/limits and POST /api/v1/tokens, 409
  `conflict` with "looks like the existing": a new model or token name may not look like one
  that exists (the same confusable skeleton); which names exist is state, not shape.
* POST /api/v1/devices/{serial}/sessions, 422 `idempotency-key-reused`: the same token sent the
  same `Idempotency-Key` for the device before with other bytes; whether a key was used before
  is state, not shape.
* POST /api/v1/devices/{serial}/sessions, 400 `bad-request` with "segmentation must be": the
  `segmentation` query parameter is JSON inside a query string; its pattern `^(auto|\\{.*\\})$`
  is as far as a string parameter's schema can describe JSON.
* POST /api/v1/sessions/{id}/fit, 422 `unfittable-session`: whether a stored session can be
  fitted with the options depends on its data (e.g. manual ranges need `lo < hi` and steps
  inside each segment; `min_samples` above the session's samples per step; more segments than
  steps). The options' types and bounds are in the schema; a body that breaks them is answered
  422 `invalid-body` or 400 `bad-request`, which this hook does not drop.
* GET /api/v1/qa/summary and /api/v1/qa/rms-history, 400 `bad-request` with "is neither", and
  only when a `from` or `to` of the request is not a calendar date: the pattern states the
  shape of a date or an RFC 3339 time (months 01-12, days 01-31, hours 00-23, ...); that a
  month has 30 days, or February 28 or 29, is not in a regular expression. A rejection of a
  real date or time still fails the run.
* PUT /api/v1/models/{model}/limits, 400 `bad-request` with "is larger than max_scale_factor":
  `min_scale_factor <= max_scale_factor` compares two fields, which JSON Schema cannot express.
"""

import datetime
import json
import os

import schemathesis

# If set, each dropped failure is appended to this file (operation, status, type, detail).
DROPPED_LOG = os.environ.get("GYROCAL_ST_DROPPED_LOG")

# (method, path) -> [(status, problem type suffix, required substring of `detail` or None)]
SEMANTIC_REJECTIONS = {
    ("POST", "/api/v1/devices/{serial}/sessions"): [
        (400, "invalid-session", None),
        (422, "unfittable-session", None),
        (400, "bad-request", "segmentation must be"),
        (409, "conflict", "never by an upload"),
        (422, "idempotency-key-reused", None),
        (422, "unregistered-model", None),
    ],
    ("PUT", "/api/v1/devices/{serial}/model"): [
        (422, "unregistered-model", None),
    ],
    ("PUT", "/api/v1/models/{model}"): [
        (409, "conflict", "looks like the existing"),
    ],
    ("POST", "/api/v1/tokens"): [
        (409, "conflict", "looks like the existing"),
    ],
    ("POST", "/api/v1/sessions/{id}/fit"): [
        (422, "unfittable-session", None),
    ],
    ("GET", "/api/v1/qa/summary"): [
        (400, "bad-request", "is neither"),
    ],
    ("GET", "/api/v1/qa/rms-history"): [
        (400, "bad-request", "is neither"),
    ],
    ("PUT", "/api/v1/models/{model}/limits"): [
        (400, "bad-request", "is larger than max_scale_factor"),
        (409, "conflict", "looks like the existing"),
    ],
}


def _not_a_calendar_date(case):
    """A `from` or `to` of the query whose first ten characters are not a real date."""
    query = case.query or {}
    for name in ("from", "to"):
        value = query.get(name)
        if not isinstance(value, str):
            continue
        try:
            datetime.date.fromisoformat(value[:10])
        except ValueError:
            return True
    return False


def _problem(response):
    try:
        return json.loads(response.content)
    except (ValueError, TypeError):
        return None


@schemathesis.hook
def filter_failure(context, failure, case, response):
    """Keep every failure except a ST202 that the table above explains."""
    if getattr(failure, "code", None) != "ST202":
        return True
    rules = SEMANTIC_REJECTIONS.get((case.operation.method.upper(), case.operation.path))
    if not rules:
        return True
    content_type = response.headers.get("content-type", [""])
    if isinstance(content_type, list):
        content_type = content_type[0] if content_type else ""
    if not content_type.startswith("application/problem+json"):
        return True
    problem = _problem(response)
    if not isinstance(problem, dict):
        return True
    kind = str(problem.get("type", ""))
    detail = str(problem.get("detail", ""))
    if case.operation.path.startswith("/api/v1/qa/") and not _not_a_calendar_date(case):
        return True
    for status, suffix, needle in rules:
        if (
            response.status_code == status
            and kind == f"urn:gyrocal:problem:{suffix}"
            and (needle is None or needle in detail)
        ):
            if DROPPED_LOG:
                with open(DROPPED_LOG, "a", encoding="utf-8") as log:
                    print(case.operation.label, status, suffix, detail[:120], sep="\t", file=log)
            return False
    return True


@schemathesis.deserializer("text/csv")
def deserialize_csv(ctx, response):
    """GET /sessions/{id}/raw may answer text/csv, whose schema is a string: validate it as one.

    (The other media type schemathesis cannot validate, application/octet-stream of the
    coefficients, is the signed binary form of docs/firmware-format.md; tests/api/api_signing.rs
    checks its bytes.)
    """
    return response.content.decode("utf-8")
