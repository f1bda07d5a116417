# For scripts/docker-smoke.sh only, on top of docker-compose.yml: the test's engine has no bridge
# network, so the service shares the host's network and listens on a free loopback port. Host
# networking has no use for `ports`, and docker-compose 1.29 refuses the two together: the
# script drops `ports` from the merged configuration (`docker-compose config`) before `up`.
services:
  gyrocal:
    image: "gyrocal:smoke"
    build:
      context: .
      network: host
    network_mode: host
    environment:
      GYROCAL_LISTEN: "127.0.0.1:${GYROCAL_SMOKE_PORT:?the smoke test sets GYROCAL_SMOKE_PORT}"
    volumes:
      - "${GYROCAL_SMOKE_BACKUPS:?the smoke test sets GYROCAL_SMOKE_BACKUPS}:/backups"
    healthcheck:
      interval: 1s
    restart: "no"
