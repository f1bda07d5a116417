# For scripts/docker-smoke.sh only, on top of docker-compose.postgres.yml: the test's engine has
# no bridge network, so every service shares the host's network, each on a free loopback port
# the script chooses, and the replicas reach PostgreSQL and nginx the replicas on 127.0.0.1.
# Host networking has no use for `ports`, and docker-compose 1.29 refuses the two together: the
# script drops `ports` from the merged configuration (`docker-compose config`) before `up`.
services:
  postgres:
    network_mode: host
    environment:
      # The server's port, and pg_isready's (the health check) with it.
      PGPORT: "${GYROCAL_SMOKE_PG_PORT:?the smoke test sets GYROCAL_SMOKE_PG_PORT}"
    # After the image's own `listen_addresses='*'`: loopback only on the host's network.
    command: ["postgres", "-c", "listen_addresses=127.0.0.1"]
    healthcheck:
      interval: 1s
    restart: "no"

  gyrocal-1:
    image: "gyrocal:smoke"
    network_mode: host
    environment:
      GYROCAL_LISTEN: "127.0.0.1:${GYROCAL_SMOKE_PORT_1:?the smoke test sets GYROCAL_SMOKE_PORT_1}"
      GYROCAL_DATABASE: "postgres://gyrocal:${GYROCAL_PG_PASSWORD}@127.0.0.1:${GYROCAL_SMOKE_PG_PORT}/gyrocal"
    healthcheck:
      interval: 1s
    restart: "no"

  gyrocal-2:
    image: "gyrocal:smoke"
    network_mode: host
    environment:
      GYROCAL_LISTEN: "127.0.0.1:${GYROCAL_SMOKE_PORT_2:?the smoke test sets GYROCAL_SMOKE_PORT_2}"
      GYROCAL_DATABASE: "postgres://gyrocal:${GYROCAL_PG_PASSWORD}@127.0.0.1:${GYROCAL_SMOKE_PG_PORT}/gyrocal"
    healthcheck:
      interval: 1s
    restart: "no"

  nginx:
    network_mode: host
    environment:
      NGINX_PORT: "127.0.0.1:${GYROCAL_SMOKE_NGINX_PORT:?the smoke test sets GYROCAL_SMOKE_NGINX_PORT}"
      GYROCAL_REPLICA_1: "127.0.0.1:${GYROCAL_SMOKE_PORT_1}"
      GYROCAL_REPLICA_2: "127.0.0.1:${GYROCAL_SMOKE_PORT_2}"
    restart: "no"
