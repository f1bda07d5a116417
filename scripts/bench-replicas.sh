#!/usr/bin/env bash
# Device fetches/s and uploads + fits/s on loopback for three set-ups, all with their default
# logging (gyrocal's per-request line to a file, nginx's access log to a file):
#   sqlite     one `gyrocal serve` on SQLite;
#   postgres   one on PostgreSQL;
#   replicas   two on one PostgreSQL database, nginx in front (upstream keep-alive).
# Each set-up gets a fresh database; ROUNDS rounds of a fetch run (wrk, CONNECTIONS connections,
# a device token, If-None-Match not sent: 200s with the signed body) and an upload run (wrk,
# 4 connections, the standard session for a new device each time: parse + fit + store), in
# turn; the medians are printed. PostgreSQL is a throwaway cluster (scripts/with-postgres.sh,
# re-run under it when GYROCAL_TEST_POSTGRES is unset).
# Needs: wrk, nginx, psql (Debian: apt-get install wrk nginx-light postgresql).
# Usage: scripts/bench-replicas.sh [DURATION_S=10] [CONNECTIONS=64] [ROUNDS=3]
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${GYROCAL_TEST_POSTGRES:-}" ]; then
    exec bash scripts/with-postgres.sh bash "$0" "$@"
fi
DURATION=${1:-10}
CONNECTIONS=${2:-64}
ROUNDS=${3:-3}
PG_ADMIN=$GYROCAL_TEST_POSTGRES
PG_CLUSTER=${PG_ADMIN%/*}
WORK=$(mktemp -d)
chmod 755 "$WORK"
PIDS=()
NGINX_CONF=""
stop_all() {
    for pid in "${PIDS[@]}"; do kill "$pid" 2>/dev/null && wait "$pid" 2>/dev/null || true; done
    PIDS=()
    if [ -n "$NGINX_CONF" ]; then nginx -p "$WORK" -c "$NGINX_CONF" -s quit 2>/dev/null || true; fi
    NGINX_CONF=""
    sleep 0.5
}
cleanup() {
    stop_all
    rm -rf "$WORK"
}
trap cleanup EXIT

cargo build --release --quiet
BIN=target/release/gyrocal
$BIN simulate --seed 1 > "$WORK/session.csv"   # the standard session
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
wait_ready() {
    for _ in $(seq 100); do curl -sf "http://127.0.0.1:$1/readyz" >/dev/null && return; sleep 0.1; done
    echo "port $1 not ready" >&2; exit 1
}

cat > "$WORK/fetch.lua" <<'LUA'
function done(summary, latency, requests)
    io.write(string.format("%.0f %d\n", summary.requests / (summary.duration / 1e6),
        summary.errors.status))
end
LUA
median() { sort -n | awk '{ v[NR] = $1 } END { print v[int((NR + 1) / 2)] }'; }
TICK=$(getconf CLK_TCK)
# cpu_ms NAME: the CPU time (user + system, with reaped children's) of every process whose
# command is NAME (gyrocal, postgres, nginx, wrk), in ms. PostgreSQL's backends that exit are
# counted through the postmaster's children's time.
cpu_ms() {
    local total=0 f stat
    for f in /proc/[0-9]*/stat; do
        stat=$(cat "$f" 2>/dev/null) || continue
        [ "${stat#*(}" != "$stat" ] || continue
        local comm=${stat#*(}; comm=${comm%%)*}
        [ "$comm" = "$1" ] || continue
        # Fields after the command: state is field 3; utime..cstime are fields 14-17.
        set -- "$1" ${stat##*) }
        total=$((total + ${13} + ${14} + ${15} + ${16}))
    done
    echo $((total * 1000 / TICK))
}
cpu_all() { echo "$(cpu_ms gyrocal) $(cpu_ms postgres) $(cpu_ms nginx)"; }

# serve PORT DATABASE: one replica, its log to a file, the shared signing key.
serve() {
    $BIN serve --listen "127.0.0.1:$1" --database "$2" \
        --signing-key "$WORK/signing.key" >>"$WORK/gyrocal-$1.log" 2>&1 &
    PIDS+=($!)
    wait_ready "$1"
}

# nginx_front PORT UPSTREAM_PORT...: nginx proxying to the replicas, access log on (a file).
nginx_front() {
    local port=$1; shift
    NGINX_CONF="$WORK/nginx-$port.conf"
    mkdir -p "$WORK/logs"
    {
        echo "worker_processes auto; pid $WORK/nginx.pid; error_log $WORK/logs/error.log;"
        echo "events { worker_connections 4096; }"
        echo "http { access_log $WORK/logs/access.log;"
        echo "  upstream gyrocal {"
        for p in "$@"; do echo "    server 127.0.0.1:$p;"; done
        echo "    keepalive 64; }"
        # As docker-compose.postgres.yml: bodies stream to the replica (no temporary file).
        echo "  server { listen 127.0.0.1:$port; client_max_body_size 64m; proxy_request_buffering off;"
        echo "    location / { proxy_pass http://gyrocal; proxy_http_version 1.1;"
        echo '      proxy_set_header Connection ""; } } }'
    } > "$NGINX_CONF"
    nginx -p "$WORK" -c "$NGINX_CONF"
    wait_ready "$port"
}

# bench NAME DATABASE: tokens, one set to fetch, then ROUNDS x (fetch run, upload run) against
# $FRONT; prints the rounds and the medians.
bench() {
    local name=$1 database=$2
    local station device
    station=$($BIN token create --role station --name "station-$name" --database "$database" | tail -n 1)
    device=$($BIN token create --role device --name "device-$name" --any-serial --database "$database" | tail -n 1)
    curl -sf -X POST -H 'content-type: text/csv' -H "Authorization: Bearer $station" \
        --data-binary @"$WORK/session.csv" "http://127.0.0.1:$FRONT/api/v1/devices/BENCH-0/sessions" >/dev/null
    : > "$WORK/$name-fetch.txt"
    : > "$WORK/$name-upload.txt"
    for round in $(seq "$ROUNDS"); do
        f=$(wrk -t2 -c"$CONNECTIONS" -d"${DURATION}s" -s "$WORK/fetch.lua" \
            -H "Authorization: Bearer $device" \
            "http://127.0.0.1:$FRONT/api/v1/devices/BENCH-0/coefficients" | tail -n 1)
        read -r g0 p0 n0 < <(cpu_all)
        u=$(wrk -t2 -c4 -d"${DURATION}s" -s scripts/wrk/upload.lua "http://127.0.0.1:$FRONT" \
            -- "$WORK/session.csv" "$station" "UP$round" | tail -n 1)
        read -r g1 p1 n1 < <(cpu_all)
        n=$(echo "$u" | cut -d' ' -f3)
        cpu=$(python3 -c "n = max(1, $n); print(f'gyrocal {($g1 - $g0) / n:.1f} + postgres {($p1 - $p0) / n:.1f} + nginx {($n1 - $n0) / n:.1f} ms CPU an upload')")
        echo "$name round $round: fetch $f | upload $u   (per second, non-2xx; uploads: then requests) | $cpu"
        echo "$cpu" >> "$WORK/$name-cpu.txt"
        echo "$f" >> "$WORK/$name-fetch.txt"
        echo "$u" >> "$WORK/$name-upload.txt"
    done
    printf "median %-9s fetches %8s/s   uploads + fits %6s/s\n" "$name" \
        "$(cut -d' ' -f1 "$WORK/$name-fetch.txt" | median)" \
        "$(cut -d' ' -f1 "$WORK/$name-upload.txt" | median)" | tee -a "$WORK/summary.txt"
    echo "          CPU an upload, round by round: $(paste -sd';' "$WORK/$name-cpu.txt")" | tee -a "$WORK/summary.txt"
}

new_pg_database() {
    local db="bench_$1_$$"
    psql -q -d "$PG_ADMIN" -c "CREATE DATABASE $db" >/dev/null
    echo "$PG_CLUSTER/$db"
}

echo "== $(nproc) cores; fetch: $CONNECTIONS connections, ${DURATION}s; upload: 4 connections, ${DURATION}s; $ROUNDS rounds"
P1=$(free_port); P2=$(free_port); PN=$(free_port)

serve "$P1" "sqlite://$WORK/bench.db"
FRONT=$P1 bench sqlite "sqlite://$WORK/bench.db"
stop_all

db=$(new_pg_database one)
serve "$P1" "$db"
FRONT=$P1 bench postgres "$db"
stop_all

db=$(new_pg_database two)
serve "$P1" "$db"
serve "$P2" "$db"
nginx_front "$PN" "$P1" "$P2"
FRONT=$PN bench replicas "$db"
stop_all

echo
cat "$WORK/summary.txt"
