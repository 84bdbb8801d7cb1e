//! indrive's driving world: OpenDRIVE roads and the lane graph (`map`), rendering (`render`).
//!
//! This crate builds and tests without the learning code.

pub mod control;
pub mod coverage;
pub mod driver;
pub mod env;
pub mod map;
pub mod render;
pub mod repeat;
pub mod sensor;
pub mod sim;
pub mod task;
pub mod video;

pub use map::RoadMap;

use std::io::Write;
use std::path::Path;

/// Writes a file so that it is either whole or absent: temporary file, fsync, rename.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    };
    // The error names the file: "No such file or directory" alone says nothing. A write
    // that failed (a full disk) leaves no partial temporary file behind.
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        std::io::Error::new(e.kind(), format!("writing {}: {e}", path.display()))
    })
}
