#!/usr/bin/env bash
# Server benchmark on loopback: device fetches/s and latency against nginx serving the same
# JSON body as a static file, then standard-session uploads + fits per second.
# Needs: wrk, nginx (Debian: apt-get install wrk nginx-light). Everything on 127.0.0.1.
# The fetch comparison alternates nginx and gyrocal ROUNDS times and prints the median of each
# (this machine is shared and noisy); then one upload run.
# Usage: scripts/bench-server.sh [DURATION_S=10] [CONNECTIONS=64] [ROUNDS=3]
set -euo pipefail
cd "$(dirname "$0")/.."
DURATION=${1:-10}
CONNECTIONS=${2:-64}
ROUNDS=${3:-3}
APP_PORT=18080
NGINX_PORT=18081
WORK=$(mktemp -d)
chmod 755 "$WORK"   # nginx workers (www-data) must read the static file
APP_PID=""
NGINX_STARTED=""
cleanup() {
    [ -n "$APP_PID" ] && kill "$APP_PID" 2>/dev/null && wait "$APP_PID" 2>/dev/null || true
    [ -n "$NGINX_STARTED" ] && nginx -p "$WORK" -c "$WORK/nginx.conf" -s quit 2>/dev/null || true
    rm -rf "$WORK"
}
trap cleanup EXIT

cargo build --release --quiet
BIN=target/release/gyrocal
$BIN simulate --seed 1 > "$WORK/session.csv"   # the standard session: 61 rates x 3 axes x 500 samples
echo "standard session: $(($(wc -l < "$WORK/session.csv") - 1)) rows, $(wc -c < "$WORK/session.csv") bytes"

# Access control is on: a station token to upload, a device token to fetch (from the CLI).
STATION=$($BIN token create --role station --name bench-station --database "sqlite://$WORK/bench.db" | tail -n 1)
DEVICE=$($BIN token create --role device --name bench-device --any-serial --database "sqlite://$WORK/bench.db" | tail -n 1)

RUST_LOG=warn $BIN serve --listen 127.0.0.1:$APP_PORT --database "sqlite://$WORK/bench.db" &
APP_PID=$!
for _ in $(seq 50); do curl -sf http://127.0.0.1:$APP_PORT/readyz >/dev/null && break; sleep 0.1; done

curl -sf -X POST -H 'content-type: text/csv' -H "Authorization: Bearer $STATION" --data-binary @"$WORK/session.csv" \
    "http://127.0.0.1:$APP_PORT/api/v1/devices/BENCH-0/sessions" >/dev/null
mkdir -p "$WORK/www/api/v1/devices/BENCH-0"
curl -sf -H "Authorization: Bearer $DEVICE" "http://127.0.0.1:$APP_PORT/api/v1/devices/BENCH-0/coefficients" \
    > "$WORK/www/api/v1/devices/BENCH-0/coefficients"
echo "coefficient body: $(wc -c < "$WORK/www/api/v1/devices/BENCH-0/coefficients") bytes"

mkdir -p "$WORK/logs"
cat > "$WORK/nginx.conf" <<CONF
worker_processes auto;
pid $WORK/nginx.pid;
error_log $WORK/logs/error.log;
events { worker_connections 1024; }
http {
    access_log off;
    default_type application/json;
    etag on;
    server {
        listen 127.0.0.1:$NGINX_PORT;
        root $WORK/www;
    }
}
CONF
chmod -R a+rX "$WORK/www"
nginx -p "$WORK" -c "$WORK/nginx.conf"
NGINX_STARTED=1
sleep 0.3

# One wrk run: prints "requests/s p50 p90 p99 p99.9" (latencies in ms, from wrk's histogram).
cat > "$WORK/percentiles.lua" <<'LUA'
function done(summary, latency, requests)
    io.write(string.format("%.0f %.3f %.3f %.3f %.3f\n",
        summary.requests / (summary.duration / 1e6),
        latency:percentile(50) / 1000, latency:percentile(90) / 1000,
        latency:percentile(99) / 1000, latency:percentile(99.9) / 1000))
end
LUA
fetch_run() {
    wrk -t2 -c"$CONNECTIONS" -d"${DURATION}s" -s "$WORK/percentiles.lua" "$@" | tail -n 1
}
median() { sort -n | awk '{ v[NR] = $1 } END { print v[int((NR + 1) / 2)] }'; }

: > "$WORK/nginx.txt"
: > "$WORK/gyrocal.txt"
echo
echo "== device fetch, $CONNECTIONS connections, ${DURATION}s x $ROUNDS rounds"
echo "   (req/s, then p50 p90 p99 p99.9 latency in ms)"
for round in $(seq "$ROUNDS"); do
    n=$(fetch_run "http://127.0.0.1:$NGINX_PORT/api/v1/devices/BENCH-0/coefficients")
    g=$(fetch_run -H "Authorization: Bearer $DEVICE" \
        "http://127.0.0.1:$APP_PORT/api/v1/devices/BENCH-0/coefficients")
    echo "round $round: nginx $n | gyrocal $g"
    echo "$n" >> "$WORK/nginx.txt"
    echo "$g" >> "$WORK/gyrocal.txt"
done
for who in nginx gyrocal; do
    f="$WORK/$who.txt"
    printf "median %-8s %8s req/s  p50 %s  p90 %s  p99 %s  p99.9 %s ms\n" "$who" \
        "$(cut -d' ' -f1 "$f" | median)" "$(cut -d' ' -f2 "$f" | median)" \
        "$(cut -d' ' -f3 "$f" | median)" "$(cut -d' ' -f4 "$f" | median)" \
        "$(cut -d' ' -f5 "$f" | median)"
done
awk 'NR == FNR { n[FNR] = $1; next } { r = $1 / n[FNR]; printf "round %d: gyrocal / nginx = %.0f%%\n", FNR, 100 * r }' \
    "$WORK/nginx.txt" "$WORK/gyrocal.txt"

echo
echo "== gyrocal, POST standard session (ingest + fit + store), 4 connections (last line: uploads + fits a second, non-2xx, requests)"
wrk -t2 -c4 -d"${DURATION}s" --latency -s scripts/wrk/upload.lua \
    "http://127.0.0.1:$APP_PORT" -- "$WORK/session.csv" "$STATION"
