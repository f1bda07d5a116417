//! Quality-assurance statistics: pure arithmetic over figures of many versions.

pub mod control;
