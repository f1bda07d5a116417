#!/usr/bin/env bash
# End-to-end tests of the QA dashboard in a real browser: Debian's chromium driven by
# playwright-core (tests/browser). Installs chromium (apt) and the npm packages (npm ci, from
# tests/browser/package-lock.json) when missing; `npx playwright install` is never needed.
# Builds the binary, then runs tests/browser/dashboard.test.mjs against it. Screenshots and the
# certificate PDF land in target/browser/.
#
# The server's database is a fresh SQLite file; with GYROCAL_TEST_POSTGRES set (an admin URL of
# a PostgreSQL cluster, as scripts/with-postgres.sh exports it) it is a fresh database
# `browser_<random>` created on that cluster with psql, handed to the tests as
# GYROCAL_BROWSER_DATABASE and dropped afterwards:
#
#   bash scripts/with-postgres.sh bash scripts/browser-tests.sh
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v chromium >/dev/null 2>&1; then
    echo "== installing chromium (apt)"
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq chromium
fi
command -v node >/dev/null 2>&1 || { echo "node (20 or later) is needed" >&2; exit 1; }

if [ ! -d tests/browser/node_modules/playwright-core ] || [ ! -d tests/browser/node_modules/axe-core ]; then
    echo "== npm ci (tests/browser)"
    (cd tests/browser && npm ci --no-audit --no-fund)
fi

echo "== cargo build"
cargo build --locked --quiet
export GYROCAL_BIN="$PWD/target/debug/gyrocal"
if [ -n "${GYROCAL_TEST_POSTGRES:-}" ]; then
    psql=$(command -v psql || ls -d /usr/lib/postgresql/*/bin/psql 2>/dev/null | sort -V -r | head -n 1)
    [ -n "$psql" ] || { echo "GYROCAL_TEST_POSTGRES is set but psql is missing" >&2; exit 1; }
    name="browser_$(od -An -N6 -tu8 /dev/urandom | tr -d ' ')"
    "$psql" -q -v ON_ERROR_STOP=1 "$GYROCAL_TEST_POSTGRES" -c "CREATE DATABASE $name"
    # FORCE: the server the tests stopped may still hold a connection while it exits.
    trap '"$psql" -q "$GYROCAL_TEST_POSTGRES" -c "DROP DATABASE IF EXISTS $name WITH (FORCE)" >/dev/null || true' EXIT
    export GYROCAL_BROWSER_DATABASE="${GYROCAL_TEST_POSTGRES%/*}/$name"
    echo "== browser tests on PostgreSQL ($name)"
else
    echo "== browser tests on SQLite"
fi
cd tests/browser
node --test --test-concurrency=1 dashboard.test.mjs
