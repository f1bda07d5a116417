//! gyrocal: calibration of three-axis MEMS gyroscopes from rate-table sessions.
//!
//! The crate is layered so that the layout shows the architecture:
//! - [`calib`]: the calibration math (stage 1, stage 2, metrics, apply, simulator). It does no I/O.
//! - [`ingest`]: parsing and validating uploaded sessions (CSV, JSON) into step aggregates.
//! - [`store`]: persistence behind the [`store::Repository`] interface (SQLite now).
//! - [`service`]: the use cases (upload, refit, versions, sessions, QA, limits, tokens); it owns
//!   the repository, the fit pool, the signer and the signed-body cache.
//! - [`http`]: the REST API (axum): thin handlers (parse, call the service, render), one module
//!   per resource, problem+json errors, OpenAPI.
//! - [`firmware`]: the binary coefficient-set layout for devices; [`signing`]: Ed25519 keys and signatures.
//! - [`auth`]: API tokens and roles (generation, hashing).
//! - [`server`]: configuration, startup and graceful shutdown of the service.
//! - [`cli`]: the command-line front end.
//! - [`qa`]: control-chart statistics (pure); [`service::dashboard`]: the dashboard's use cases;
//!   [`ui`]: the dashboard's pages (server-rendered HTML under `/ui/`).
//! - [`threads`]: short-lived helper threads of the parse and the fit, started on an idle core.

// Checks written `!(a > b)` are meant to fail for NaN as well; that is the point of the negation.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Matrix code reads as the formulas it implements when rows and columns are indices.
#![allow(clippy::needless_range_loop)]

pub mod auth;
pub mod calib;
pub mod cli;
pub mod firmware;
pub mod hex;
pub mod http;
pub mod ingest;
pub mod qa;
pub mod server;
pub mod service;
pub mod signing;
pub mod store;
pub mod threads;
pub mod turns;
pub mod ui;
