//! Finding `../shared` (the CARLA maps and their readings) from the tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// This crate's folder. Cargo sets CARGO_MANIFEST_DIR when it runs a test, so the runtime
/// value wins: a test binary reused from another clone sharing the build folder would
/// otherwise look for data in that clone.
fn manifest_dir() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from)
}

/// The shared folder beside the clone, or `INDRIVE_SHARED`. Where it is absent the test
/// says so and is skipped, except under CI (CI=true), where its absence is a failure.
pub fn shared_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("INDRIVE_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest_dir().join("../../../shared"));
    if dir.join("maps").is_dir() {
        return Some(dir);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("../shared is absent under CI: {}", dir.display());
    }
    eprintln!(
        "skipped: {} is absent (set INDRIVE_SHARED to run this test)",
        dir.display()
    );
    None
}

pub fn data_dir() -> PathBuf {
    manifest_dir().join("tests/data")
}
