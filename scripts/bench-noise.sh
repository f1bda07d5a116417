#!/usr/bin/env bash
# `gyrocal noise` against allantools on one hour at 1 kHz (3.6 M samples x 3 axes), whole
# process, both measured in one hyperfine run (issue 23, "Speed"). The record is written once by
# `gyrocal simulate --static 3600 --rate-hz 1000` (5 decimals, as a logger writes them).
# Needs: hyperfine; a venv with allantools and pandas at $VENV (default /tmp/allan-venv:
#   python3 -m venv /tmp/allan-venv && /tmp/allan-venv/bin/pip install allantools pandas).
# Usage: scripts/bench-noise.sh [RUNS=10]
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-10}
VENV=${VENV:-/tmp/allan-venv}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
cargo build --release --quiet
BIN=target/release/gyrocal
"$BIN" simulate --static 3600 --rate-hz 1000 --seed 1 > "$WORK/static.csv"
ls -l "$WORK/static.csv"
"$BIN" noise "$WORK/static.csv" | grep -E "ARW|bias|RRW"
/usr/bin/time -f "gyrocal noise: peak RSS %M KiB, %e s" "$BIN" noise "$WORK/static.csv" --format json > /dev/null
hyperfine --warmup 1 --runs "$RUNS" --export-markdown "$WORK/table.md" \
    -n "gyrocal noise" "$BIN noise $WORK/static.csv --format json" \
    -n "allantools" "$VENV/bin/python scripts/allan-bench.py $WORK/static.csv"
cat "$WORK/table.md"
