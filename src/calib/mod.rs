//! The calibration math. Nothing in this module tree reads files, talks to the network or a
//! database: it turns step aggregates into coefficient sets and applies them.
//!
//! Conventions, used everywhere in gyrocal:
//! - Units are deg/s, for rates, raw outputs, biases and corrections alike.
//! - The device model is `raw = bias + M * true`, `M` a row-major 3x3 matrix: `M[i][j]` is the
//!   response of output axis `i` to a true rate on axis `j`. This is the numeric layout printed in
//!   Equation (8) of the paper (its index names in Eq. (4) and Eq. (8) disagree; ours is the matrix
//!   as printed).
//! - Stage 1 correction: `v = M^-1 (raw - bias)`.
//! - Stage 2 correction, per axis: `out = v - (k*v + b)`, with `(k, b)` of the segment holding `v`.
//! - Noise figures (static records, [`noise`]): seconds for averaging times, deg/s for Allan
//!   deviations, datasheet units for the figures (deg/sqrt(h), deg/h, deg/h/sqrt(h)).

pub mod acceptance;
pub mod axis;
pub mod axis_map;
pub mod budget;
pub mod coefficients;
pub mod correction;
pub mod error;
pub mod fit;
pub mod heldout;
pub mod metrics;
pub mod moderated;
pub mod noise;
pub mod sample;
pub mod segment;
pub mod settings;
pub mod simulator;
pub mod stage1;
pub mod stage2;
pub mod steps;
