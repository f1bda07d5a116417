#!/usr/bin/env bash
# Runs CMD... with a throwaway PostgreSQL cluster: initdb into a temporary directory as the
# `postgres` user, pg_ctl start on a free loopback port (its unix socket in the same directory),
# GYROCAL_TEST_POSTGRES=postgres://postgres@127.0.0.1:PORT/postgres exported, and the cluster
# stopped and removed on exit, whatever CMD does. Installs Debian's postgresql package if the
# binaries are missing. Exits with CMD's status.
#
#   bash scripts/with-postgres.sh cargo test --locked
set -euo pipefail

if [ "$#" -eq 0 ]; then
    echo "usage: $0 CMD [ARGS...]" >&2
    exit 2
fi

# Debian keeps initdb and pg_ctl in a versioned directory, not on PATH.
find_bindir() {
    if [ -n "${PG_BINDIR:-}" ] && [ -x "$PG_BINDIR/initdb" ]; then
        echo "$PG_BINDIR"
        return
    fi
    local dir
    for dir in $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V -r); do
        if [ -x "$dir/initdb" ] && [ -x "$dir/pg_ctl" ]; then
            echo "$dir"
            return
        fi
    done
    if command -v initdb >/dev/null && command -v pg_ctl >/dev/null; then
        dirname "$(command -v initdb)"
    fi
}

bindir=$(find_bindir)
if [ -z "$bindir" ]; then
    echo "== with-postgres: installing Debian's postgresql package" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq postgresql >/dev/null
    bindir=$(find_bindir)
fi
if [ -z "$bindir" ]; then
    echo "with-postgres: no initdb/pg_ctl found, even after installing postgresql" >&2
    exit 1
fi

# initdb refuses to run as root: the cluster belongs to `postgres` (created by the package).
run_as=()
if [ "$(id -u)" -eq 0 ]; then
    id postgres >/dev/null 2>&1 || useradd --system --home-dir /var/lib/postgresql postgres
    run_as=(runuser -u postgres --)
fi

tmp=$(mktemp -d "${TMPDIR:-/tmp}/gyrocal-pg.XXXXXX")
chmod 0755 "$tmp"
data="$tmp/data"
mkdir "$data"
[ "${#run_as[@]}" -eq 0 ] || chown postgres "$tmp" "$data"

cleanup() {
    local status=$?
    "${run_as[@]}" "$bindir/pg_ctl" -D "$data" -m fast -w stop >/dev/null 2>&1 || true
    rm -rf "$tmp"
    exit "$status"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# A free port: bind 0, read what the kernel gave, release it. Another process could take it
# before the server binds; pg_ctl start then fails and says so (no silent wrong cluster).
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')

"${run_as[@]}" "$bindir/initdb" -D "$data" -U postgres --auth=trust --encoding=UTF8 \
    --locale=C.UTF-8 >"$tmp/initdb.log" 2>&1 || { cat "$tmp/initdb.log" >&2; exit 1; }
# fsync off: a throwaway cluster for tests, nothing to keep after a crash.
"${run_as[@]}" "$bindir/pg_ctl" -D "$data" -l "$tmp/postgres.log" -w -t 60 \
    -o "-p $port -k $tmp -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=300" \
    start >/dev/null || { cat "$tmp/postgres.log" >&2; exit 1; }

export GYROCAL_TEST_POSTGRES="postgres://postgres@127.0.0.1:$port/postgres"
echo "== with-postgres: PostgreSQL $("$bindir/postgres" --version | awk '{print $3}') on 127.0.0.1:$port ($data)" >&2
"$@"
