//! gyrocal: calibration of three-axis MEMS gyroscopes from rate-table sessions.
//!
//! The crate is layered so that the layout shows the architecture:
//! - [`calib`]: the calibration math (stage 1, stage 2, metrics, apply, simulator). It does no I/O.
//! - [`ingest`]: parsing and validating uploaded sessions (CSV, JSON) into step aggregates.
//! - [`cli`]: the command-line front end.

pub mod calib;
pub mod cli;
pub mod ingest;
