#!/usr/bin/env bash
# Uploads + fits per second against the fit ceiling, on loopback (issue 9, "Uploads at half the
# fit ceiling"). The fit ceiling is the cores divided by the whole-process time of `gyrocal fit`
# on the standard session (hyperfine median); the upload rate is the median of ROUNDS wrk runs of
# DURATION_S seconds, 4 connections, the standard session to a new device per request (a real
# ingest + fit + store + sign, never a duplicate), on a fresh SQLite file.
# The session is sent three ways (MODES, default "plain gzip zstd"): plain, gzip-encoded
# (`gzip -6`, Content-Encoding: gzip) and zstd-encoded (`zstd -3`, Content-Encoding: zstd), each
# file encoded once beforehand so the client does no compression while measured.
# Needs: hyperfine, wrk, gzip, zstd. Usage: scripts/bench-upload.sh [DURATION_S=10] [ROUNDS=3]
# [BIN] (BIN: a gyrocal binary to measure instead of building this tree's release binary).
# APP_PORT (default 18090) moves the server off a port another run uses. PERF_STAT=1 also counts
# the server's page faults and task-clock over each mode's rounds (`perf stat -p`), per upload:
# a page fault is a buffer the allocator gave back to the kernel and faulted in again.
set -euo pipefail
cd "$(dirname "$0")/.."
DURATION=${1:-10}
ROUNDS=${2:-3}
BIN=${3:-}
MODES=${MODES:-plain gzip zstd}
APP_PORT=${APP_PORT:-18090}
WORK=$(mktemp -d)
APP_PID=""
cleanup() {
    [ -n "$APP_PID" ] && kill "$APP_PID" 2>/dev/null && wait "$APP_PID" 2>/dev/null || true
    rm -rf "$WORK"
}
trap cleanup EXIT
if [ -z "$BIN" ]; then
    cargo build --release --quiet
    BIN=target/release/gyrocal
fi
CORES=$(nproc)
$BIN simulate --seed 1 > "$WORK/session.csv"
gzip -6 -c "$WORK/session.csv" > "$WORK/session.csv.gz"
zstd -q -3 -c "$WORK/session.csv" > "$WORK/session.csv.zst"
echo "standard session: $(($(wc -l < "$WORK/session.csv") - 1)) rows, $(wc -c < "$WORK/session.csv") bytes (gzip -6 $(wc -c < "$WORK/session.csv.gz"), zstd -3 $(wc -c < "$WORK/session.csv.zst")); $CORES cores; load $(cut -d' ' -f1-3 /proc/loadavg)"

hyperfine -N -w 3 -r 30 --export-json "$WORK/fit.json" "$BIN fit --format json $WORK/session.csv" >/dev/null
read -r FIT_S FIT_CPU_S < <(python3 -c "
import json, sys
r = json.load(open(sys.argv[1]))['results'][0]
print(r['median'], r['user'] + r['system'])" "$WORK/fit.json")
CEILING=$(python3 -c "print(f'{$CORES / $FIT_S:.0f}')")
CPU_CEILING=$(python3 -c "print(f'{$CORES / $FIT_CPU_S:.0f}')")
echo "gyrocal fit, whole process: median $(python3 -c "print(f'{$FIT_S * 1000:.2f}')") ms wall -> fit ceiling $CEILING uploads/s; $(python3 -c "print(f'{$FIT_CPU_S * 1000:.2f}')") ms CPU (mean user + sys) -> $CPU_CEILING/s"

STATION=$($BIN token create --role station --name bench-station --database "sqlite://$WORK/bench.db" | tail -n 1)
RUST_LOG=warn $BIN serve --listen 127.0.0.1:$APP_PORT --database "sqlite://$WORK/bench.db" &
APP_PID=$!
for _ in $(seq 50); do curl -sf http://127.0.0.1:$APP_PORT/readyz >/dev/null && break; sleep 0.1; done

TICK=$(getconf CLK_TCK)
# The server's CPU time (user + sys), seconds: less disturbed by other load than wall time.
server_cpu() { awk -v t="$TICK" '{ print ($14 + $15) / t }' "/proc/$APP_PID/stat"; }
median() { sort -n "$1" | awk '{ v[NR] = $1 } END { print v[int((NR + 1) / 2)] }'; }
for mode in $MODES; do
    case $mode in
        plain) body=$WORK/session.csv; coding="" ;;
        gzip) body=$WORK/session.csv.gz; coding=gzip ;;
        zstd) body=$WORK/session.csv.zst; coding=zstd ;;
        *) echo "unknown mode $mode: plain, gzip or zstd" >&2; exit 2 ;;
    esac
    : > "$WORK/rates.txt"
    : > "$WORK/cpu.txt"
    : > "$WORK/requests.txt"
    PERF_PID=""
    if [ "${PERF_STAT:-0}" = 1 ]; then
        perf stat -x, -e page-faults,task-clock -p "$APP_PID" -o "$WORK/perf.txt" &
        PERF_PID=$!
    fi
    for round in $(seq "$ROUNDS"); do
        before=$(server_cpu)
        r=$(wrk -t2 -c4 -d"${DURATION}s" -s scripts/wrk/upload.lua "http://127.0.0.1:$APP_PORT" \
            -- "$body" "$STATION" "UP-$mode-$round" "$coding" | tail -n 1)
        cpu_ms=$(python3 -c "print(f'{($(server_cpu) - $before) * 1000 / max(1, $(echo "$r" | cut -d' ' -f3)):.2f}')")
        echo "$mode round $round: uploads + fits $(echo "$r" | cut -d' ' -f1)/s, non-2xx $(echo "$r" | cut -d' ' -f2), server CPU $cpu_ms ms an upload; load $(cut -d' ' -f1 /proc/loadavg)"
        echo "$r" | cut -d' ' -f1 >> "$WORK/rates.txt"
        echo "$cpu_ms" >> "$WORK/cpu.txt"
        echo "$r" | cut -d' ' -f3 >> "$WORK/requests.txt"
    done
    if [ -n "$PERF_PID" ]; then
        kill -INT "$PERF_PID"
        wait "$PERF_PID" || true
        python3 -c "
import sys
n = sum(int(l) for l in open(sys.argv[2]) if l.strip())
c = {l.split(',')[2]: float(l.split(',')[0]) for l in open(sys.argv[1]) if l.count(',') > 2 and l[0].isdigit()}
print(f'$mode: perf stat over {n} uploads: {c[\"page-faults\"] / max(1, n):.0f} page faults and {c[\"task-clock\"] / max(1, n):.2f} ms task-clock an upload')
" "$WORK/perf.txt" "$WORK/requests.txt"
    fi
    MEDIAN=$(median "$WORK/rates.txt")
    CPU_MEDIAN=$(median "$WORK/cpu.txt")
    echo "$mode: median uploads + fits $MEDIAN/s; fit ceiling $CEILING/s; ratio $(python3 -c "print(f'{$MEDIAN / $CEILING:.2f}')")"
    echo "$mode: median server CPU an upload $CPU_MEDIAN ms -> $(python3 -c "print(f'{$CORES * 1000 / $CPU_MEDIAN:.0f}')")/s on $CORES idle cores; ratio to the CPU fit ceiling $(python3 -c "print(f'{$CORES * 1000 / $CPU_MEDIAN / $CPU_CEILING:.2f}')")"
done
echo "database: $(du -k "$WORK"/bench.db* | awk '{ s += $1 } END { print s }') KiB after the runs"
