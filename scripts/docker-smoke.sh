#!/usr/bin/env bash
# The container image, built and run for real on a local Docker engine (run by .ci/run):
#   1. starts the engine (shared/docker/engine.sh: Debian's docker.io, no bridge network, base
#      images built locally) and builds the image with `--network host`;
#   2. runs it on a free loopback port other than 8080, with a fresh named volume, and checks
#      /readyz, that the server process runs as uid/gid 10001 and the signing key is mode 0600;
#   3. creates a token inside the container, uploads a simulated session and fetches the set;
#   4. `docker stop`: the log says it is shutting down and the exit code is 0;
#   5. a new container on the same volume serves the same version with the same ETag (304 on
#      If-None-Match) and the same signing key, and its health check reports `healthy` on the
#      non-default port;
#   6. brings up docker-compose.yml (with docker-compose.smoke.yml), checks /readyz and the
#      health check through it, and runs the file's documented backup commands twice;
#   7. brings up docker-compose.postgres.yml (with docker-compose.postgres-smoke.yml): PostgreSQL,
#      two replicas, nginx; checks readiness and health, uploads through gyrocal-1 and fetches
#      the same signed bytes and ETag through gyrocal-2 and nginx (304 for the ETag at gyrocal-2).
# Everything it starts is removed on exit, failed or not; the engine keeps running.
#
# Environment: GYROCAL_DOCKER_ENGINE (path of engine.sh; default: shared/docker/engine.sh in
# the nearest parent directory that has one); GYROCAL_SMOKE_TAG (image tag, default
# gyrocal:smoke). Needs root (the engine), curl and python3.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
started=$SECONDS
phase_start=$SECONDS
phase() {
  echo "== docker-smoke: $1 (at $((SECONDS - started)) s)"
}
fail() {
  echo "docker-smoke: FAIL: $*" >&2
  exit 1
}

# --- the engine ---------------------------------------------------------------------------
engine=${GYROCAL_DOCKER_ENGINE:-}
if [ -z "$engine" ]; then
  dir=$repo
  while [ "$dir" != / ]; do
    dir=$(dirname "$dir")
    if [ -f "$dir/shared/docker/engine.sh" ]; then engine=$dir/shared/docker/engine.sh; break; fi
  done
fi
if [ -z "$engine" ] || [ ! -f "$engine" ]; then
  fail "no shared/docker/engine.sh found above $repo; set GYROCAL_DOCKER_ENGINE"
fi
phase "engine ($engine)"
D=$(bash "$engine" | tail -n 1)
$D info >/dev/null
# docker-compose's CLI build runs `docker` from PATH: the engine's client, not another one
# (a newer client would want the buildx plugin for BuildKit).
PATH=$(dirname "$D"):$PATH
engine_s=$((SECONDS - phase_start))
command -v curl >/dev/null || fail "curl is needed"
# Debian's docker-compose 1.29 runs on the system's python3, which therefore has PyYAML.
compose_python=/usr/bin/python3
"$compose_python" -c 'import yaml' || fail "$compose_python has no PyYAML (python3-yaml)"

tag=${GYROCAL_SMOKE_TAG:-gyrocal:smoke}
run_id=gyrocal-smoke-$$
tmp=$(mktemp -d)
container=$run_id
volume=$run_id-data
export COMPOSE_PROJECT_NAME=$run_id
export COMPOSE_FILE=$tmp/compose.yml
cleanup() {
  status=$?
  set +e
  if [ "$status" -ne 0 ]; then
    for c in "$container" $($D ps -aq --filter "label=com.docker.compose.project=$run_id"); do
      $D logs --tail 40 "$c" 2>&1 | sed "s/^/[$c] /" >&2 || true
    done
  fi
  if [ -f "$COMPOSE_FILE" ]; then docker-compose down -v --remove-orphans >/dev/null 2>&1; fi
  $D rm -f "$container" >/dev/null 2>&1
  $D volume rm "$volume" >/dev/null 2>&1
  rm -rf "$tmp"
  exit "$status"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# A free loopback port that is not the default 8080, so that a check fixed to 8080 fails.
free_port() {
  python3 -c 'import socket
while True:
    s = socket.socket(); s.bind(("127.0.0.1", 0)); p = s.getsockname()[1]; s.close()
    if p != 8080: print(p); break'
}

# Bounded poll: runs "$@" every 0.2 s until it succeeds, for at most $1 seconds.
wait_for() {
  local limit=$1 what=$2
  shift 2
  local until=$((SECONDS + limit))
  until "$@" >/dev/null 2>&1; do
    [ "$SECONDS" -lt "$until" ] || fail "$what: not within ${limit} s"
    sleep 0.2
  done
}

not_second() { [ "$(date -u +%s)" != "$1" ]; }
# Healthy, and the last check probed the given port (not a fixed one that something else on
# the host might answer).
healthy_on() {
  [ "$(health_of "$1")" = healthy ] &&
    $D inspect --format '{{range .State.Health.Log}}{{.Output}}{{end}}' "$1" |
    sed '/^$/d' | tail -n 1 | grep -qxF "http://127.0.0.1:$2/readyz: 200"
}
health_of() { $D inspect --format '{{if .State.Health}}{{.State.Health.Status}}{{end}}' "$1"; }
ready() { curl -fsS --max-time 2 "http://127.0.0.1:$1/readyz"; }

# The running container's server process, from the host's side: uids and gids from /proc.
check_unprivileged() {
  local pid uids gids
  pid=$($D inspect --format '{{.State.Pid}}' "$1")
  uids=$(awk '/^Uid:/ {print $2, $3, $4, $5}' "/proc/$pid/status")
  gids=$(awk '/^Gid:/ {print $2, $3, $4, $5}' "/proc/$pid/status")
  [ "$uids" = "10001 10001 10001 10001" ] || fail "$1 runs with uids $uids, not 10001"
  [ "$gids" = "10001 10001 10001 10001" ] || fail "$1 runs with gids $gids, not 10001"
  [ "$($D exec "$1" id -un)" = gyrocal ] || fail "docker exec in $1 is not the gyrocal user"
}

# --- build ----------------------------------------------------------------------------------
phase "build $tag"
phase_start=$SECONDS
DOCKER_BUILDKIT=1 $D build --network host -q -t "$tag" . >/dev/null
build_s=$((SECONDS - phase_start))
[ "$($D image inspect --format '{{.Config.User}}' "$tag")" = gyrocal:gyrocal ] ||
  fail "the image's user is not gyrocal:gyrocal"
if $D run --rm --network host --entrypoint sh "$tag" -c 'command -v curl'; then
  fail "curl is in the runtime image; the health check is gyrocal probe"
fi
apt_leftovers=$($D run --rm --network host --entrypoint find "$tag" /var/lib/apt/lists /var/cache/apt -type f)
[ -z "$apt_leftovers" ] || fail "package lists or cache left in the image: $apt_leftovers"

# --- run, check, upload, fetch ------------------------------------------------------------
phase "run on a free port"
phase_start=$SECONDS
port=$(free_port)
listen=127.0.0.1:$port
base=http://$listen
$D volume create "$volume" >/dev/null
run_container() {
  $D run -d --name "$container" --network host -v "$volume:/data" \
    -e GYROCAL_LISTEN="$listen" --health-interval 1s --health-start-period 0s "$tag" >/dev/null
}
run_container
wait_for 60 "GET $base/readyz" ready "$port"
check_unprivileged "$container"
key_mode=$($D exec "$container" stat -c '%a %U' /data/gyrocal-signing.key)
[ "$key_mode" = "600 gyrocal" ] || fail "signing key: mode and owner '$key_mode', not '600 gyrocal'"

token=$($D exec "$container" gyrocal token create --role admin --name smoke-admin | tail -n 1)
case $token in gyc_*) ;; *) fail "token create printed '$token'" ;; esac
auth="Authorization: Bearer $token"
$D exec "$container" gyrocal simulate --seed 7 >"$tmp/session.csv"
code=$(curl -sS -o "$tmp/upload.json" -w '%{http_code}' -H "$auth" -H 'content-type: text/csv' \
  --data-binary "@$tmp/session.csv" "$base/api/v1/devices/SMOKE-1/sessions")
[ "$code" = 201 ] || fail "upload answered $code: $(head -c 500 "$tmp/upload.json")"
fetch() {
  curl -fsS -D "$tmp/$1.headers" -o "$tmp/$1.json" -H "$auth" \
    "$base/api/v1/devices/SMOKE-1/coefficients"
}
etag_of() { awk 'tolower($1) == "etag:" {print $2}' "$tmp/$1.headers" | tr -d '\r'; }
version_of() { python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["version"])' "$tmp/$1.json"; }
fetch before
etag_before=$(etag_of before)
version_before=$(version_of before)
if [ -z "$etag_before" ] || [ "$version_before" != 1 ]; then
  fail "fetch: version '$version_before', etag '$etag_before'"
fi
curl -fsS -o "$tmp/key-before.json" "$base/api/v1/signing-key"
wait_for 60 "health of $container on port $port" healthy_on "$container" "$port"

# --- graceful stop --------------------------------------------------------------------------
phase "docker stop"
$D stop --time 30 "$container" >/dev/null
exit_code=$($D inspect --format '{{.State.ExitCode}}' "$container")
[ "$exit_code" = 0 ] || fail "exit code $exit_code after docker stop, not 0"
$D logs "$container" >"$tmp/first.log" 2>&1
grep -q '"shutting down"' "$tmp/first.log" || fail "the log does not say it is shutting down"
if grep -Eq 'panicked|"level":"ERROR"' "$tmp/first.log"; then
  fail "errors in the log: $(grep -E 'panicked|"level":"ERROR"' "$tmp/first.log" | head -n 3)"
fi
$D rm "$container" >/dev/null

# --- restart on the same volume -----------------------------------------------------------
phase "restart on the same data"
run_container
wait_for 60 "GET $base/readyz after the restart" ready "$port"
fetch after
[ "$(version_of after)" = "$version_before" ] || fail "version $(version_of after) after the restart"
[ "$(etag_of after)" = "$etag_before" ] || fail "ETag $(etag_of after) after the restart, was $etag_before"
code=$(curl -sS -o /dev/null -w '%{http_code}' -H "$auth" -H "If-None-Match: $etag_before" \
  "$base/api/v1/devices/SMOKE-1/coefficients")
[ "$code" = 304 ] || fail "If-None-Match with the old ETag answered $code, not 304"
curl -fsS -o "$tmp/key-after.json" "$base/api/v1/signing-key"
cmp -s "$tmp/key-before.json" "$tmp/key-after.json" || fail "the signing key changed on restart"
wait_for 60 "health of the restarted container on port $port" healthy_on "$container" "$port"
check_unprivileged "$container"
$D stop --time 30 "$container" >/dev/null
$D rm "$container" >/dev/null
run_s=$((SECONDS - phase_start))

# --- compose --------------------------------------------------------------------------------
phase "docker-compose.yml"
phase_start=$SECONDS
export GYROCAL_SMOKE_PORT
GYROCAL_SMOKE_PORT=$(free_port)
export GYROCAL_SMOKE_BACKUPS=$tmp/backups
install -d -m 0700 -o 10001 -g 10001 "$GYROCAL_SMOKE_BACKUPS"
# The merged configuration without `ports` (see docker-compose.smoke.yml).
env -u COMPOSE_FILE docker-compose -f docker-compose.yml -f docker-compose.smoke.yml config |
  "$compose_python" -c 'import sys, yaml
config = yaml.safe_load(sys.stdin)
for service in config["services"].values():
    service.pop("ports", None)
yaml.safe_dump(config, sys.stdout)' >"$COMPOSE_FILE"
# The build as documented (BuildKit through the docker CLI); every layer is cached by now.
COMPOSE_DOCKER_CLI_BUILD=1 DOCKER_BUILDKIT=1 docker-compose build >"$tmp/compose-build.log" 2>&1 ||
  fail "docker-compose build: $(tail -n 20 "$tmp/compose-build.log")"
docker-compose up -d 2>"$tmp/compose-up.log" || fail "docker-compose up: $(cat "$tmp/compose-up.log")"
service=$(docker-compose ps -q gyrocal)
[ -n "$service" ] || fail "docker-compose started no gyrocal container"
wait_for 60 "GET /readyz through compose" ready "$GYROCAL_SMOKE_PORT"
wait_for 60 "health of the compose service" healthy_on "$service" "$GYROCAL_SMOKE_PORT"
check_unprivileged "$service"
# The backup lines of docker-compose.yml's header, run as written, twice (a new second for a
# new dated name).
mapfile -t backup_lines < <(sed -n 's/^#   \(docker-compose exec .* \(backup\|cp\) .*\)$/\1/p' docker-compose.yml)
[ "${#backup_lines[@]}" = 2 ] || fail "expected two backup lines in docker-compose.yml's header"
for run in 1 2; do
  second=$(date -u +%s)
  wait_for 5 "a new second" not_second "$second"
  for line in "${backup_lines[@]}"; do
    out=$(eval "$line") || fail "backup run $run: '$line' failed: $out"
    case $line in *" backup "*) case $out in *"integrity ok"*) ;; *) fail "backup run $run: $out" ;; esac ;; esac
  done
done
backups=$(find "$GYROCAL_SMOKE_BACKUPS" -name 'gyrocal-*.db' | wc -l)
[ "$backups" = 2 ] || fail "$backups backup files in ./backups after two runs, not 2"
[ -f "$GYROCAL_SMOKE_BACKUPS/gyrocal-signing.key" ] || fail "the signing key was not backed up"
if docker-compose exec -T gyrocal sh -c 'ls /data' | grep -q '^gyrocal-2'; then
  fail "a backup was left in the database's volume"
fi
docker-compose stop >/dev/null
[ "$($D inspect --format '{{.State.ExitCode}}' "$service")" = 0 ] || fail "compose service exit code"
docker-compose down -v >/dev/null 2>&1
compose_s=$((SECONDS - phase_start))

# --- PostgreSQL, two replicas, nginx -------------------------------------------------------
phase "docker-compose.postgres.yml"
phase_start=$SECONDS
export COMPOSE_FILE=$tmp/compose-postgres.yml
export GYROCAL_PG_PASSWORD=smoke-$$-$RANDOM
export GYROCAL_SMOKE_PG_PORT GYROCAL_SMOKE_PORT_1 GYROCAL_SMOKE_PORT_2 GYROCAL_SMOKE_NGINX_PORT
GYROCAL_SMOKE_PG_PORT=$(free_port)
GYROCAL_SMOKE_PORT_1=$(free_port)
GYROCAL_SMOKE_PORT_2=$(free_port)
GYROCAL_SMOKE_NGINX_PORT=$(free_port)
env -u COMPOSE_FILE docker-compose -f docker-compose.postgres.yml -f docker-compose.postgres-smoke.yml config |
  "$compose_python" -c 'import sys, yaml
config = yaml.safe_load(sys.stdin)
for service in config["services"].values():
    service.pop("ports", None)
yaml.safe_dump(config, sys.stdout)' >"$COMPOSE_FILE"
# The image is the one built above (gyrocal:smoke); the stand-ins are the engine's.
docker-compose up -d --no-build 2>"$tmp/compose-up.log" || fail "docker-compose up: $(cat "$tmp/compose-up.log")"
for p in "$GYROCAL_SMOKE_PORT_1" "$GYROCAL_SMOKE_PORT_2" "$GYROCAL_SMOKE_NGINX_PORT"; do
  wait_for 90 "GET /readyz on port $p" ready "$p"
done
for n in 1 2; do
  service=$(docker-compose ps -q "gyrocal-$n")
  port_var=GYROCAL_SMOKE_PORT_$n
  wait_for 60 "health of gyrocal-$n" healthy_on "$service" "${!port_var}"
  check_unprivileged "$service"
done
token=$(docker-compose exec -T gyrocal-1 gyrocal token create --role admin --name smoke-admin | tail -n 1)
case $token in gyc_*) ;; *) fail "token create printed '$token'" ;; esac
auth="Authorization: Bearer $token"
one=http://127.0.0.1:$GYROCAL_SMOKE_PORT_1
two=http://127.0.0.1:$GYROCAL_SMOKE_PORT_2
front=http://127.0.0.1:$GYROCAL_SMOKE_NGINX_PORT
code=$(curl -sS -o "$tmp/upload.json" -w '%{http_code}' -H "$auth" -H 'content-type: text/csv' \
  --data-binary "@$tmp/session.csv" "$one/api/v1/devices/SMOKE-PG/sessions")
[ "$code" = 201 ] || fail "upload through gyrocal-1 answered $code: $(head -c 500 "$tmp/upload.json")"
fetch_from() {
  curl -fsS -D "$tmp/$2.headers" -o "$tmp/$2.json" -H "$auth" "$1/api/v1/devices/SMOKE-PG/coefficients"
}
fetch_from "$two" pg-two
fetch_from "$one" pg-one
fetch_from "$front" pg-front
[ "$(version_of pg-two)" = 1 ] || fail "gyrocal-2 serves version $(version_of pg-two), not 1"
[ -n "$(etag_of pg-two)" ] && [ "$(etag_of pg-two)" = "$(etag_of pg-one)" ] ||
  fail "ETags differ between the replicas: $(etag_of pg-one) and $(etag_of pg-two)"
[ "$(etag_of pg-front)" = "$(etag_of pg-one)" ] || fail "nginx serves ETag $(etag_of pg-front)"
cmp -s "$tmp/pg-one.json" "$tmp/pg-two.json" || fail "the replicas sign different bytes"
code=$(curl -sS -o /dev/null -w '%{http_code}' -H "$auth" -H "If-None-Match: $(etag_of pg-one)" \
  "$two/api/v1/devices/SMOKE-PG/coefficients")
[ "$code" = 304 ] || fail "gyrocal-2 answered $code to gyrocal-1's ETag, not 304"
docker-compose stop >/dev/null
for n in 1 2; do
  [ "$($D inspect --format '{{.State.ExitCode}}' "$(docker-compose ps -q "gyrocal-$n")")" = 0 ] ||
    fail "gyrocal-$n exit code after stop"
done
docker-compose down -v >/dev/null 2>&1
postgres_s=$((SECONDS - phase_start))

echo "docker-smoke: ok in $((SECONDS - started)) s (engine ${engine_s} s, build ${build_s} s," \
  "run/stop/restart ${run_s} s, compose ${compose_s} s, postgres compose ${postgres_s} s)"
