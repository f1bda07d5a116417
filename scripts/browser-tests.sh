#!/usr/bin/env bash
# End-to-end tests of the QA dashboard in a real browser: Debian's chromium driven by
# playwright-core (tests/browser). Installs chromium (apt) and the npm packages (npm ci, from
# tests/browser/package-lock.json) when missing; `npx playwright install` is never needed.
# Builds the binary, then runs tests/browser/dashboard.test.mjs against it. Screenshots and the
# certificate PDF land in target/browser/.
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
echo "== browser tests"
cd tests/browser
node --test --test-concurrency=1 dashboard.test.mjs
