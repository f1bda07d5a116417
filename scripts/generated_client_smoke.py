"""Drives the running server through a Python client generated from openapi/openapi.json.

Usage (scripts/schemathesis.sh runs it):
    python generated_client_smoke.py BASE_URL TOKEN SERIAL SESSION_CSV
with the generated package `gyrocal_client` on PYTHONPATH and SESSION_CSV uploaded for SERIAL.
It uploads the same session again in the JSON form (the generator has no text/csv bodies) for
another device, twice with one Idempotency-Key: 201, then the first result with 200.

Each call must come back as the operation's success model, parsed by the generated code from
the server's real response: a field the spec names but the server leaves out, or a type that
differs, fails here as it would in any client generated from the spec.
"""

import csv
import sys

from gyrocal_client import AuthenticatedClient
from gyrocal_client.api.coefficients import activate, active, get_version, list_versions
from gyrocal_client.api.devices import device_audit, get_device, list_devices, put_model
from gyrocal_client.api.health import healthz, readyz
from gyrocal_client.api.limits import get_limits, list_models, put_limits, register_model
from gyrocal_client.api.qa import rms_history, summary
from gyrocal_client.api.sessions import get_raw, get_session, list_sessions, refit, upload
from gyrocal_client.api.signing import signing_key
from gyrocal_client.api.tokens import create_token, list_tokens, revoke_token
from gyrocal_client.models import (
    FitOptions,
    FitOptionsSegmentationType1,
    FitOptionsSegmentationType1Manual,
    JsonSessionDoc,
    LimitsDoc,
    ModelDoc,
    NewTokenDocType1,
    Problem,
)


# Registered without limits by this script (a name schemathesis' strings do not come near).
SMOKE_MODEL = "smoke-no-limits-7f3a"


def expect(name, result, kind=None):
    if result is None or isinstance(result, Problem):
        sys.exit(f"generated client: {name} did not succeed: {result!r}")
    if kind is not None and not isinstance(result, kind):
        sys.exit(f"generated client: {name} returned {type(result).__name__}, not {kind.__name__}")
    print(f"generated client: {name}: {type(result).__name__}")
    return result


def json_session(path):
    """The CSV session in the JSON form: one step object per (axis, rate)."""
    steps = {}
    with open(path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            key = (row["axis"], float(row["rate_dps"]))
            steps.setdefault(key, []).append([float(row[c]) for c in ("gx", "gy", "gz")])
    return JsonSessionDoc.from_dict(
        {
            "format": "gyrocal-session/1",
            "steps": [
                {"axis": axis, "rate_dps": rate, "samples": samples}
                for (axis, rate), samples in steps.items()
            ],
        }
    )


def main():
    base, token, serial, session_csv = sys.argv[1:5]
    client = AuthenticatedClient(base_url=base, token=token, raise_on_unexpected_status=True)
    with client:
        body = json_session(session_csv)
        for expected in (201, 200):
            r = upload.sync_detailed("ST-JSON", client=client, body=body, idempotency_key="st-json-1")
            if r.status_code != expected:
                sys.exit(f"generated client: JSON upload answered {r.status_code}, not {expected}")
            expect(f"upload ({expected})", r.parsed)
        expect("healthz", healthz.sync(client=client))
        expect("readyz", readyz.sync(client=client))
        expect("signing_key", signing_key.sync(client=client))
        devices = expect("list_devices", list_devices.sync(client=client), list)
        if not any(d.serial == serial for d in devices):
            sys.exit(f"generated client: {serial} is not in list_devices")
        expect("get_device", get_device.sync(serial, client=client))
        expect("device_audit", device_audit.sync(serial, client=client))
        expect("active", active.sync(serial, client=client))
        versions = expect("list_versions", list_versions.sync(serial, client=client), list)
        expect("get_version", get_version.sync(serial, versions[0].version, client=client))
        sessions = expect("list_sessions", list_sessions.sync(serial, client=client), list)
        session_id = sessions[0].id
        expect("get_session", get_session.sync(session_id, client=client))
        raw = get_raw.sync_detailed(session_id, client=client)
        if raw.status_code != 200 or not raw.content:
            sys.exit(f"generated client: get_raw answered {raw.status_code}")
        print("generated client: get_raw: 200")
        manual = FitOptionsSegmentationType1Manual.from_dict(
            {"x": [[-300.0, -50.0], [60.0, 300.0]], "y": None, "z": None}
        )
        options = FitOptions(
            linear_range_dps=50.0,
            segmentation=FitOptionsSegmentationType1(manual=manual),
        )
        # The device judged by a model without limits, whatever the run before gave it: the
        # refit then passes, and its version can be activated.
        expect("register_model", register_model.sync(SMOKE_MODEL, client=client))
        expect("list_models", list_models.sync(client=client), list)
        expect("put_model", put_model.sync(serial, client=client, body=ModelDoc(model=SMOKE_MODEL)))
        result = expect("refit", refit.sync(session_id, client=client, body=options))
        expect("activate", activate.sync(serial, result.version, client=client))
        limits = LimitsDoc(max_rms_stage2_dps=0.5, min_scale_factor=0.9, max_scale_factor=1.1)
        expect("put_limits", put_limits.sync("ST-MODEL", client=client, body=limits))
        expect("get_limits", get_limits.sync("ST-MODEL", client=client))
        expect("summary", summary.sync(client=client))
        expect("rms_history", rms_history.sync(client=client))
        # A device token with a serial prefix: the second of the request's three shapes.
        request = NewTokenDocType1.from_dict(
            {"role": "device", "name": "st-client-device", "serial_prefix": "ST-"}
        )
        created = expect("create_token", create_token.sync(client=client, body=request))
        if not created.token.startswith("gyc_") or created.serial_prefix != "ST-":
            sys.exit(f"generated client: create_token gave {created!r}")
        tokens = expect("list_tokens", list_tokens.sync(client=client), list)
        if not any(t.name == "st-client-device" for t in tokens):
            sys.exit("generated client: the new token is not in list_tokens")
        revoked = expect("revoke_token", revoke_token.sync("st-client-device", client=client))
        if not isinstance(revoked.revoked_at, str):
            sys.exit(f"generated client: revoke_token gave {revoked!r}")
    print("generated client: every operation parsed")


if __name__ == "__main__":
    main()
