#!/usr/bin/env bash
# Property-based API test: schemathesis against a live server, from scratch.
#
# Keeps true what the issue asks of the spec: "usable by generated clients and by schemathesis:
# no 5xx and no response that breaks its schema". What it does:
#   1. installs the pinned schemathesis and openapi-python-client (scripts/schemathesis-requirements.txt)
#      into a venv (default ~/.cache/gyrocal/st-venv-<hash of that file>, reused while the file
#      is unchanged; GYROCAL_ST_VENV overrides);
#   2. builds gyrocal (dev profile, which `cargo test` has built already; GYROCAL_ST_PROFILE=release
#      for the release one), starts `gyrocal serve` on a free loopback port with a fresh database
#      in a temp dir, creates an admin token (an admin may call every operation) and uploads one
#      simulated session for device ST-0001, so there is data for every operation;
#   3. runs schemathesis on every operation of the served /api/v1/openapi.json with the bearer
#      header and `--checks all` (the default checks - not_a_server_error, status_code_conformance,
#      content_type_conformance, response_headers_conformance, response_schema_conformance,
#      positive_data_acceptance, negative_data_rejection, ... - and the rest), all four phases
#      (examples, coverage, fuzzing, stateful), GYROCAL_ST_MAX_EXAMPLES (default 100) examples per
#      operation and a fixed seed GYROCAL_ST_SEED (default 1; set another to explore);
#      scripts/schemathesis_hooks.py documents the false positives it drops, each narrowly;
#   4. generates a Python client from the committed openapi/openapi.json with openapi-python-client
#      and fails on any warning it prints about the spec, then drives the server with it
#      (scripts/generated_client_smoke.py);
#   5. stops the server; exits non-zero on any failure.
# Runtime on the 2-core machine: about 1 min once `cargo test` has built the dev binary, pip
# install from PyPI included (~35 s of it is schemathesis); on a fresh checkout the dev build comes on top.
# Needs python3 (3.11 with venv and pip), cargo, curl; network only for PyPI on the first run.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

PROFILE=${GYROCAL_ST_PROFILE:-dev}
MAX_EXAMPLES=${GYROCAL_ST_MAX_EXAMPLES:-100}
SEED=${GYROCAL_ST_SEED:-1}
REQS=$ROOT/scripts/schemathesis-requirements.txt
REQS_HASH=$(sha256sum "$REQS" | cut -c1-12)
VENV=${GYROCAL_ST_VENV:-$HOME/.cache/gyrocal/st-venv-$REQS_HASH}

WORK=$(mktemp -d)
SERVER_PID=""
cleanup() {
    if [ -n "$SERVER_PID" ]; then
        kill "$SERVER_PID" 2>/dev/null || true
        wait "$SERVER_PID" 2>/dev/null || true
    fi
    rm -rf "$WORK"
}
trap cleanup EXIT

echo "== python tools (pinned in scripts/schemathesis-requirements.txt)"
if [ ! -x "$VENV/bin/schemathesis" ] || [ ! -x "$VENV/bin/openapi-python-client" ]; then
    rm -rf "$VENV"
    mkdir -p "$(dirname "$VENV")"
    python3 -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r "$REQS"
fi
export PATH="$VENV/bin:$PATH"   # openapi-python-client formats with the venv's ruff
export PYTHONDONTWRITEBYTECODE=1   # no __pycache__ in scripts/ from the hooks module
schemathesis --version

echo "== build ($PROFILE profile)"
cargo build --locked --quiet --profile "$PROFILE" --bin gyrocal
if [ "$PROFILE" = dev ]; then BIN=$ROOT/target/debug/gyrocal; else BIN=$ROOT/target/$PROFILE/gyrocal; fi

echo "== server"
PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
BASE=http://127.0.0.1:$PORT
DB="sqlite://$WORK/st.db"
TOKEN=$("$BIN" token create --role admin --name schemathesis --database "$DB" | tail -n 1)
RUST_LOG=warn "$BIN" serve --listen "127.0.0.1:$PORT" --database "$DB" > "$WORK/server.log" 2>&1 &
SERVER_PID=$!
for _ in $(seq 100); do curl -sf "$BASE/readyz" >/dev/null && break; sleep 0.1; done
curl -sf "$BASE/readyz" >/dev/null || { echo "server did not become ready"; cat "$WORK/server.log"; exit 1; }
# A small session (21 rates x 3 axes x 100 samples) keeps refits quick on a dev build.
"$BIN" simulate --seed 1 --rates=-300:300:30 --samples 100 > "$WORK/session.csv"
curl -sf -o /dev/null -X POST -H 'content-type: text/csv' -H "Authorization: Bearer $TOKEN" \
    --data-binary @"$WORK/session.csv" "$BASE/api/v1/devices/ST-0001/sessions"

echo "== schemathesis (all operations, --checks all, $MAX_EXAMPLES examples each, seed $SEED)"
ST_STATUS=0
(
    cd "$WORK"   # schemathesis and hypothesis write their files here, not into the checkout
    SCHEMATHESIS_HOOKS=schemathesis_hooks PYTHONPATH="$ROOT/scripts" \
        schemathesis run "$BASE/api/v1/openapi.json" \
        --header "Authorization: Bearer $TOKEN" \
        --checks all \
        --max-examples "$MAX_EXAMPLES" \
        --seed "$SEED" \
        --generation-database none \
        --continue-on-failure \
        --request-timeout 30 \
        --no-color
) || ST_STATUS=$?

echo "== generated client (openapi-python-client from openapi/openapi.json)"
GEN_STATUS=0
mkdir -p "$WORK/pkg"
(
    cd "$WORK"
    openapi-python-client generate --path "$ROOT/openapi/openapi.json" --meta none \
        --output-path "$WORK/pkg/gyrocal_client" > "$WORK/generate.log" 2>&1
) || GEN_STATUS=$?
cat "$WORK/generate.log"
# openapi-python-client (0.29) supports no text/csv request body: for the upload it says so,
# prints that request body and generates the application/json form only. That is a limit of
# the generator, not of the spec (text/csv with a string schema is plain OpenAPI); any other
# line it prints fails the run.
OTHER=$(grep -v -e '^Generating ' -e '^Warning(s) encountered while generating' \
    -e '^WARNING parsing POST /api/v1/devices/{serial}/sessions within sessions\.$' \
    -e '^Unsupported content type text/csv$' -e '^If you believe this was a mistake' \
    "$WORK/generate.log" | sed '/^{$/,/^}$/d' | grep '[^[:space:]]' || true)
if [ "$GEN_STATUS" -ne 0 ] || [ -n "$OTHER" ]; then
    echo "openapi-python-client failed or warned about the spec: $OTHER"
    GEN_STATUS=1
else
    PYTHONPATH="$WORK/pkg" "$VENV/bin/python" "$ROOT/scripts/generated_client_smoke.py" \
        "$BASE" "$TOKEN" ST-0001 "$WORK/session.csv" || GEN_STATUS=$?
fi

echo "== result"
echo "schemathesis exit: $ST_STATUS; generated client exit: $GEN_STATUS"
if [ "$ST_STATUS" -ne 0 ] || [ "$GEN_STATUS" -ne 0 ]; then
    echo "server log (last 40 lines):"
    tail -n 40 "$WORK/server.log"
    exit 1
fi
