# syntax=docker/dockerfile:1.7
# gyrocal: multi-stage build; the runtime image runs as an unprivileged user.
# Not built on the development machine (no Docker engine there): written by reading.

FROM rust:1.95-bookworm AS build
WORKDIR /build
# The whole source (see .dockerignore); migrations are embedded at compile time.
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/build/target \
    cargo build --release --locked --bin gyrocal \
    && install -m 0755 target/release/gyrocal /usr/local/bin/gyrocal

FROM debian:bookworm-slim AS runtime
# curl for the healthcheck only; SQLite is compiled into the binary.
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 gyrocal \
    && useradd --system --uid 10001 --gid gyrocal --home-dir /data --shell /usr/sbin/nologin gyrocal \
    && mkdir -p /data && chown gyrocal:gyrocal /data && chmod 0700 /data
COPY --from=build /usr/local/bin/gyrocal /usr/local/bin/gyrocal

# Configuration by environment (see `gyrocal serve --help`).
ENV GYROCAL_LISTEN=0.0.0.0:8080 \
    GYROCAL_DATABASE=sqlite:///data/gyrocal.db \
    GYROCAL_SIGNING_KEY=/data/gyrocal-signing.key \
    GYROCAL_LOG_FORMAT=json \
    RUST_LOG=gyrocal=info

USER gyrocal:gyrocal
WORKDIR /data
VOLUME ["/data"]
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=3s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/readyz || exit 1
# SIGTERM (docker stop) shuts down gracefully: in-flight requests finish.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/gyrocal"]
CMD ["serve"]
