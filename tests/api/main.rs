//! The integration tests, one binary with a module per area (as zero-to-production and the
//! Rust package registry's backend do): one link of the crate and its dependencies instead of
//! one per file. `tests/ingest_memory.rs` and `tests/cli_memory.rs` stay binaries of their own,
//! because each measures the peak RSS of its own process or of its children.

mod support;

mod api_acceptance;
mod api_auth;
mod api_concurrency;
mod api_connections;
mod api_control;
mod api_dashboard;
mod api_dashboard_edges;
mod api_errors;
mod api_ingest_fuzz;
mod api_labels;
mod api_lifecycle;
mod api_observability;
mod api_openapi;
mod api_qa;
mod api_signed_routes;
mod api_signing;
mod api_store;
mod api_tokens;
mod api_ui_limits;
mod backup;
mod cli;
mod cli_probe;
mod cli_token;
mod connection_limits;
mod engine;
mod fault_sigkill;
mod fault_soak;
mod feed_bound;
mod fit_fuzz;
mod ingest_fuzz;
mod ingest_session;
mod log_backpressure;
mod migrate_db;
mod noise;
mod paper;
mod policy;
mod postgres_backend;
mod replicas;
mod service_cache;
mod shutdown;
mod stage2_classes;
mod store_corrupt;
mod upload_limits;
mod upload_zstd;
