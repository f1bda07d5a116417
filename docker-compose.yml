# gyrocal with its database and signing key on a named volume.
# `docker compose up -d`; backup: `docker compose exec gyrocal gyrocal backup /data/backup.db`.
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
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/readyz"]
      interval: 15s
      timeout: 3s
      start_period: 10s
      retries: 3
    stop_signal: SIGTERM
    # Time for in-flight uploads to finish before SIGKILL.
    stop_grace_period: 60s

volumes:
  gyrocal-data:
