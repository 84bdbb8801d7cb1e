//! Marks the integration tests that read `../shared` (CARLA's maps and their readings) as
//! ignored where that folder is absent, so that `cargo test` lists them as ignored rather
//! than passed. Under CI (CI=true) they are never ignored: there its absence fails them.

use std::path::PathBuf;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(shared_absent)");
    println!("cargo::rerun-if-env-changed=CI");
    println!("cargo::rerun-if-env-changed=INDRIVE_SHARED");
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let shared = std::env::var_os("INDRIVE_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest.join("../../../shared"));
    let maps = shared.join("maps");
    // A path that does not exist is looked at again on every build, so a folder that
    // appears later un-ignores the tests.
    println!("cargo::rerun-if-changed={}", maps.display());
    let ci = std::env::var("CI").is_ok_and(|v| v == "true");
    if !ci && !maps.is_dir() {
        println!("cargo::rustc-cfg=shared_absent");
    }
}
