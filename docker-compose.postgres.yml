# PostgreSQL 15, two gyrocal replicas on it and nginx in front on port 8080:
#   export GYROCAL_PG_PASSWORD=...      # required; PostgreSQL's password for user gyrocal
#   COMPOSE_DOCKER_CLI_BUILD=1 DOCKER_BUILDKIT=1 docker-compose -f docker-compose.postgres.yml up -d --build
#   docker-compose -f docker-compose.postgres.yml exec -T gyrocal-1 gyrocal token create --role admin --name ops-alice | tail -n 1
# Both replicas sign with the same key: it lives on the shared volume gyrocal-key, created by
# gyrocal-1 on its first start (gyrocal-2 starts once gyrocal-1 is healthy). Back it up once
# (docs/operations.md, "Container"); back up the database with pg_dump:
#   docker-compose -f docker-compose.postgres.yml exec -T postgres pg_dump -U gyrocal --format=custom gyrocal >gyrocal-$(date -u +%Y%m%dT%H%M%SZ).dump
# The replicas keep their caches in step through PostgreSQL's LISTEN/NOTIFY (docs/operations.md,
# "Several replicas"). scripts/docker-smoke.sh brings this file up (with
# docker-compose.postgres-smoke.yml: host networking on free ports), uploads through one replica
# and fetches through the other and through nginx.
x-gyrocal: &gyrocal
  build: .
  image: gyrocal:latest
  restart: unless-stopped
  environment:
    GYROCAL_LISTEN: "0.0.0.0:8080"
    GYROCAL_DATABASE: "postgres://gyrocal:${GYROCAL_PG_PASSWORD:?set GYROCAL_PG_PASSWORD}@postgres:5432/gyrocal"
    GYROCAL_SIGNING_KEY: "/data/gyrocal-signing.key"
    GYROCAL_LOG_FORMAT: "json"
    GYROCAL_BODY_LIMIT: "67108864"
    RUST_LOG: "gyrocal=info"
  volumes:
    # /data holds only the signing key here; the image makes it gyrocal's (uid 10001, 0700).
    - gyrocal-key:/data
  healthcheck:
    # The same check as docker-compose.yml: /readyz on GYROCAL_LISTEN, which fails while
    # PostgreSQL is unreachable.
    test: ["CMD", "/usr/local/bin/gyrocal", "probe", "--timeout-ms", "2500"]
    interval: 15s
    timeout: 3s
    start_period: 10s
    retries: 3
  stop_signal: SIGTERM
  stop_grace_period: 60s

services:
  postgres:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: gyrocal
      POSTGRES_PASSWORD: "${GYROCAL_PG_PASSWORD:?set GYROCAL_PG_PASSWORD}"
      POSTGRES_DB: gyrocal
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      # Over TCP (-h): the image's first start runs a temporary server for its initialisation
      # that listens on the unix socket only, and a check on the socket passes while it runs,
      # moments before that server stops and the real one starts. (gyrocal also waits out a
      # refused connection at start-up, GYROCAL_DATABASE_WAIT, 30 s by default.)
      test: ["CMD", "pg_isready", "-h", "127.0.0.1", "-U", "gyrocal", "-d", "gyrocal"]
      interval: 5s
      timeout: 3s
      retries: 10

  gyrocal-1:
    <<: *gyrocal
    depends_on:
      postgres:
        condition: service_healthy

  gyrocal-2:
    <<: *gyrocal
    depends_on:
      gyrocal-1:
        condition: service_healthy

  nginx:
    image: nginx:stable
    restart: unless-stopped
    ports:
      - "8080:80"
    environment:
      # Where nginx listens and the replicas it spreads requests over.
      NGINX_PORT: "80"
      GYROCAL_REPLICA_1: "gyrocal-1:8080"
      GYROCAL_REPLICA_2: "gyrocal-2:8080"
    depends_on:
      gyrocal-1:
        condition: service_healthy
      gyrocal-2:
        condition: service_healthy
    # The site's configuration, written at start so that this file is the whole deployment
    # (in place of the official image's default.conf, which would take port 80 first).
    # `$$` is a literal `$` for the shell; `\$$` a literal `$` for nginx.
    command:
      - sh
      - -c
      - |
        cat >/etc/nginx/conf.d/default.conf <<NGINX
        upstream gyrocal {
            server $${GYROCAL_REPLICA_1} max_fails=1 fail_timeout=5s;
            server $${GYROCAL_REPLICA_2} max_fails=1 fail_timeout=5s;
            keepalive 32;
        }
        server {
            listen $${NGINX_PORT};
            # gyrocal enforces its own limit (GYROCAL_BODY_LIMIT); nginx must not be smaller.
            client_max_body_size 64m;
            proxy_request_buffering off;
            location / {
                proxy_pass http://gyrocal;
                proxy_http_version 1.1;
                proxy_set_header Connection "";
                proxy_set_header Host \$$host;
                proxy_set_header X-Forwarded-For \$$proxy_add_x_forwarded_for;
                proxy_read_timeout 120s;
                # Failed connections and a replica's 503 (not ready: its database away) go to
                # the other replica; a POST already sent is not repeated (nginx retries
                # non-idempotent methods only if told to).
                proxy_next_upstream error timeout http_502 http_503;
            }
        }
        NGINX
        nginx -t -q && exec nginx -g 'daemon off;'

volumes:
  postgres-data:
  gyrocal-key:
