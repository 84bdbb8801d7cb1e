//! What a training run shows on the terminal and adds to its metrics rows: an indicatif
//! progress bar (hidden under `--json`) and the process's resident memory, so that a
//! run's footprint over the hours is on record.

use std::sync::Arc;

use indicatif::{ProgressBar, ProgressStyle};
use indrive_agent::train::Progress;

/// A progress bar over a run's stages, and the memory figures of its rows.
pub struct Bar {
    bar: ProgressBar,
}

impl Bar {
    /// A bar that draws where `shown`, hidden otherwise; the rows get memory figures
    /// either way.
    pub fn shared(shown: bool) -> Arc<dyn Progress> {
        let bar = if shown {
            ProgressBar::new(0)
        } else {
            ProgressBar::hidden()
        };
        Arc::new(Bar { bar })
    }
}

impl Progress for Bar {
    fn start(&self, what: &str, total: u64, done: u64) {
        self.bar.reset();
        self.bar.set_length(total);
        self.bar.set_position(done);
        let template =
            format!("{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {what} {{per_sec}} ETA {{eta}} {{msg}}");
        self.bar.set_style(
            ProgressStyle::with_template(&template)
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
    }

    fn advance(&self, done: u64) {
        self.bar.set_position(done);
    }

    fn message(&self, text: &str) {
        self.bar.set_message(text.to_string());
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }

    fn note(&self, text: &str) {
        self.bar.suspend(|| eprintln!("indrive: {text}"));
    }

    fn annotate(&self, row: &mut serde_json::Value) {
        if let Some((rss, peak)) = resident_memory_mb() {
            row["memory/rss_mb"] = rss.into();
            row["memory/peak_rss_mb"] = peak.into();
        }
    }
}

/// Resident and peak resident memory of this process in MiB (Linux: /proc/self/status).
pub fn resident_memory_mb() -> Option<(f64, f64)> {
    Some((proc_status_mb("VmRSS:")?, proc_status_mb("VmHWM:")?))
}

/// One memory field of /proc/self/status (`"VmRSS:"`, `"RssAnon:"`, ...) in MiB (Linux).
pub fn proc_status_mb(name: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(name))?;
    let kb: f64 = line[name.len()..]
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_os = "linux")]
    fn resident_memory_is_read_and_grows_with_an_allocation() {
        let (before, _) = resident_memory_mb().expect("/proc/self/status");
        // 64 MiB written to, so resident.
        let block = vec![1u8; 64 << 20];
        let (after, peak) = resident_memory_mb().unwrap();
        assert!(after - before > 60.0, "{before} -> {after} MiB");
        assert!(peak >= after && block.iter().all(|&b| b == 1));
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn rows_get_the_memory_figures() {
        let mut row = serde_json::json!({"env_steps": 5});
        Bar::shared(false).annotate(&mut row);
        assert!(row["memory/rss_mb"].as_f64().unwrap() > 0.0, "{row}");
        assert!(row["memory/peak_rss_mb"].as_f64() >= row["memory/rss_mb"].as_f64());
    }
}
