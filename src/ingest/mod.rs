//! Parsing and validation of uploaded sessions into step aggregates.
