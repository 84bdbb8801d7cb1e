//! Gives freed memory back to the system when it piles up.
//!
//! jemalloc keeps every freed page (`malloc_conf` in main.rs) so that an update reuses
//! warm pages instead of faulting in fresh ones. Kept pages are not always reused: in a
//! cpu-preset lane-following hour (2026-12-16) the resident size went from 1.1 GB at
//! 80,000 steps to 9.5 GB at 142,000, while with a 1 s decay the same run resumed stayed
//! at 0.75 GB (and updated 40% slower). Nothing was live in the difference: it was freed
//! pages that new allocations skipped. A thread here watches the resident size and, when
//! it has grown by `SLACK_MB` since the last purge, hands every arena's unused pages back,
//! at most once per `MIN_GAP`: one round of page faults every few minutes at worst,
//! instead of a process that grows until the machine runs out. (The size right after a
//! purge is what was live at that moment, which may be less than an update's peak, so
//! without the gap a large model would purge, fault its pages back and purge again.)

use std::time::{Duration, Instant};

/// Growth of the resident size, beyond what it was after the last purge, that triggers
/// the next one.
const SLACK_MB: f64 = 512.0;
const EVERY: Duration = Duration::from_secs(20);
const MIN_GAP: Duration = Duration::from_secs(300);

/// The anonymous part of the resident size in MB: what the allocator holds, without the
/// mapped files (libtorch's libraries, which other threads may be loading meanwhile).
fn resident_mb() -> Option<f64> {
    crate::progress::proc_status_mb("RssAnon:")
}

/// Returns every arena's unused dirty and muzzy pages to the system.
pub fn purge() -> bool {
    // MALLCTL_ARENAS_ALL is 4096: "arena.4096.purge" purges all arenas.
    let name = c"arena.4096.purge";
    // SAFETY: a documented mallctl that reads and writes nothing through its pointers.
    let rc = unsafe {
        tikv_jemalloc_sys::mallctl(
            name.as_ptr(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            0,
        )
    };
    rc == 0
}

/// Starts the watching thread (it lives as long as the process).
pub fn watch() {
    let spawned = std::thread::Builder::new()
        .name("memory-purge".into())
        .spawn(|| {
            let Some(mut base) = resident_mb() else {
                return;
            };
            let mut last: Option<Instant> = None;
            loop {
                std::thread::sleep(EVERY);
                let Some(now) = resident_mb() else { return };
                let due = last.is_none_or(|t| t.elapsed() >= MIN_GAP);
                if due && now > base + SLACK_MB {
                    purge();
                    last = Some(Instant::now());
                    base = resident_mb().unwrap_or(now);
                }
            }
        });
    if let Err(e) = spawned {
        eprintln!("indrive: no thread to give freed memory back ({e}); running without");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn freed_pages_stay_until_a_purge_returns_them() {
        // 256 blocks of 1 MB, each page touched, then freed: kept resident by the
        // never-decay setting, returned by the purge.
        let before = resident_mb().unwrap();
        let blocks: Vec<Vec<u8>> = (0..256).map(|i| vec![i as u8 | 1; 1 << 20]).collect();
        let sum: u64 = blocks.iter().map(|b| b[4096] as u64).sum();
        assert!(sum > 0);
        let full = resident_mb().unwrap();
        assert!(full - before > 200.0, "{before:.0} -> {full:.0} MB");
        drop(blocks);
        let freed = resident_mb().unwrap();
        assert!(
            full - freed < 50.0,
            "freed pages kept: {full:.0} -> {freed:.0} MB"
        );
        assert!(purge());
        let purged = resident_mb().unwrap();
        assert!(
            freed - purged > 200.0,
            "{freed:.0} -> {purged:.0} MB after a purge"
        );
    }
}
