# gyrocal on SQLite, with its database and signing key on a named volume (/data).
#
# Build and start (the build needs BuildKit; Debian's docker-compose 1.29 uses the classic
# builder unless told otherwise, Compose v2 `docker compose` uses BuildKit by default):
#   COMPOSE_DOCKER_CLI_BUILD=1 DOCKER_BUILDKIT=1 docker-compose up -d --build
# First admin token (against the same database, while it runs):
#   docker-compose exec -T gyrocal gyrocal token create --role admin --name ops-alice | tail -n 1
# Backup: each run writes a new dated file to ./backups on the host, outside the database's
# volume. Create the directory once, owned by the container's user (uid 10001):
#   install -d -m 0700 -o 10001 -g 10001 backups
#   docker-compose exec -T gyrocal gyrocal backup /backups/gyrocal-$(date -u +%Y%m%dT%H%M%SZ).db
#   docker-compose exec -T gyrocal cp -p /data/gyrocal-signing.key /backups/
# (With Compose v2, `docker compose` in place of `docker-compose`.) Restore: docs/operations.md.
# scripts/docker-smoke.sh runs this file (with docker-compose.smoke.yml) and the lines above.
services:
  gyrocal:
    build: .
    image: gyrocal:latest
    restart: unless-stopped
    ports:
      - "8080:8080"
    environment:
      GYROCAL_LISTEN: "0.0.0.0:8080"
      GYROCAL_DATABASE: "sqlite:///data/gyrocal.db"
      GYROCAL_SIGNING_KEY: "/data/gyrocal-signing.key"
      GYROCAL_LOG_FORMAT: "json"
      GYROCAL_BODY_LIMIT: "67108864"
      # GYROCAL_FIT_WORKERS: "2"
      # GYROCAL_HTTP_THREADS: "2"
      RUST_LOG: "gyrocal=info"
    volumes:
      - gyrocal-data:/data
      - ./backups:/backups
    healthcheck:
      # GETs /readyz on the address in GYROCAL_LISTEN, whatever its port; exit 0 healthy, 1 not.
      test: ["CMD", "/usr/local/bin/gyrocal", "probe", "--timeout-ms", "2500"]
      interval: 15s
      timeout: 3s
      start_period: 10s
      retries: 3
    stop_signal: SIGTERM
    # Time for in-flight uploads to finish before SIGKILL.
    stop_grace_period: 60s

volumes:
  gyrocal-data:
