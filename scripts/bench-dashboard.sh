#!/usr/bin/env bash
# Dashboard page times over a large database (BENCHMARKS.md). Seeds DEVICES devices with 5
# versions each through the repository (examples/seed_dashboard.rs), serves it with the release
# binary, signs in, and times each page N times with curl (the compare page judges a version on
# its own session: the seed gives each device one): the median time to the first byte on
# 127.0.0.1, which is the server's time to render plus a loopback round trip.
# The database is a new SQLite file, or the empty database that BENCH_DATABASE names (e.g. on
# PostgreSQL: bash scripts/with-postgres.sh bash -c
#   'BENCH_DATABASE=$GYROCAL_TEST_POSTGRES bash scripts/bench-dashboard.sh 10000 21').
#   bash scripts/bench-dashboard.sh [DEVICES=10000] [N=21]
set -euo pipefail
cd "$(dirname "$0")/.."
DEVICES="${1:-10000}"
N="${2:-21}"
DIR="$(mktemp -d)"
trap 'kill "$SERVER" 2>/dev/null || true; rm -rf "$DIR"' EXIT
cargo build --release --locked --quiet --example seed_dashboard --bin gyrocal
DB="${BENCH_DATABASE:-sqlite://$DIR/bench.db}"
/usr/bin/time -f "seed: %e s, %M KiB" ./target/release/examples/seed_dashboard "$DB" "$DEVICES" 5
TOKEN="$(./target/release/gyrocal token create --database "$DB" --role admin --name bench | tail -1)"
./target/release/gyrocal serve --database "$DB" --listen 127.0.0.1:18650 \
    --signing-key "$DIR/key" --log-format json >"$DIR/log" 2>&1 &
SERVER=$!
for _ in $(seq 100); do curl -sf http://127.0.0.1:18650/healthz >/dev/null && break; sleep 0.1; done
B=http://127.0.0.1:18650
curl -s -c "$DIR/jar" -o /dev/null --data-urlencode "token=$TOKEN" "$B/ui/login"
median() { sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
page() {
    local name="$1" url="$2"
    shift 2
    local status
    status="$(curl -s -b "$DIR/jar" "$@" -o /dev/null -w '%{http_code}' "$B$url")"
    local ms
    ms="$(for _ in $(seq "$N"); do
        curl -s -b "$DIR/jar" "$@" -o /dev/null -w '%{time_starttransfer}\n' "$B$url"
    done | median | awk '{printf "%.1f", $1 * 1000}')"
    printf '| %s | `%s` | %s | %s ms |\n' "$name" "$url" "$status" "$ms"
}
echo "| page | URL | status | median to first byte |"
echo "|---|---|---|---|"
page "fleet (all 50,000 versions)" "/ui/"
page "fleet, one day" "/ui/?from=2000-01-01&to=2000-01-02"
page "fleet, search prefix" "/ui/?search=SN0099"
page "station control chart" "/ui/stations/ST-03"
page "station control JSON" "/api/v1/qa/stations/ST-03/control" -H "Authorization: Bearer $TOKEN"
page "device" "/ui/devices/SN004321"
page "version" "/ui/devices/SN004321/versions/3"
page "compare" "/ui/devices/SN004321/versions/3/compare?session=4322"
page "certificate" "/ui/devices/SN004321/versions/3/certificate"
