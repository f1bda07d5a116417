# gyrocal: multi-stage build; the runtime image runs as an unprivileged user.
#
# Needs BuildKit (for the cache mounts below); no `# syntax=` line, so nothing is pulled from a
# registry: the engine's built-in front end handles `RUN --mount=type=cache`.
#   DOCKER_BUILDKIT=1 docker build -t gyrocal .
#   COMPOSE_DOCKER_CLI_BUILD=1 DOCKER_BUILDKIT=1 docker-compose build   # Debian's compose 1.29
# Built and run by scripts/docker-smoke.sh (see docs/operations.md, "Container").

FROM rust:1.95-bookworm AS build
WORKDIR /build
# Only what the build reads (the context is limited to the same by .dockerignore): migrations
# are embedded at compile time; benches/ because Cargo.toml names its files.
COPY Cargo.toml Cargo.lock ./
COPY src ./src
COPY migrations ./migrations
COPY benches ./benches
# Crate downloads and compiled dependencies persist between builds in BuildKit's cache.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/build/target \
    cargo build --release --locked --bin gyrocal \
    && install -m 0755 target/release/gyrocal /usr/local/bin/gyrocal

FROM debian:bookworm-slim AS runtime
# No packages: SQLite is compiled into the binary, and the health check is `gyrocal probe`,
# so apt never runs here and leaves no cache or lists behind. A fixed, non-system uid/gid
# (10001, above the system range, so useradd has nothing to warn about) that volume and
# bind-mount owners can rely on; --no-log-init keeps lastlog/faillog from growing a sparse
# entry for that uid.
RUN groupadd --gid 10001 gyrocal \
    && useradd --uid 10001 --gid gyrocal --no-log-init --no-create-home \
       --home-dir /data --shell /usr/sbin/nologin gyrocal \
    && install -d -o gyrocal -g gyrocal -m 0700 /data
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
# `gyrocal probe` reads GYROCAL_LISTEN as `serve` does and GETs /readyz on it (0.0.0.0 is probed
# on loopback), so the check follows the port the container is given. Exit 0 healthy, 1 not.
HEALTHCHECK --interval=15s --timeout=3s --start-period=10s --retries=3 \
    CMD ["/usr/local/bin/gyrocal", "probe", "--timeout-ms", "2500"]
# SIGTERM (docker stop) shuts down gracefully: in-flight requests finish.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/gyrocal"]
CMD ["serve"]
