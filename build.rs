//! Rebuilds the crate when a migration changes: `sqlx::migrate!` embeds `migrations/` at compile
//! time, and on stable Rust cargo does not see those files otherwise (sqlx's own advice).
fn main() {
    println!("cargo:rerun-if-changed=migrations");
}
