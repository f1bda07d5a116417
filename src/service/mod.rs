//! Use cases. (The dashboard's page data lives in [`dashboard`]; the other use cases are being
//! moved here from `http` on another branch.)

pub mod dashboard;
