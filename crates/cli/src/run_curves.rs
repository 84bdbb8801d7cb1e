//! The curves of one training run, from its metrics.jsonl: the periodic evaluations'
//! success rate and metres per episode, and the training episodes' return, as PNG, and the
//! evaluations as CSV (DIR/eval.csv).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use crate::report::{line_plot, series};

#[derive(clap::Args)]
pub struct PlotArgs {
    /// A --logdir of `indrive train` (or `explore`, `finetune`)
    #[arg(long)]
    from: PathBuf,
}

pub fn run(args: PlotArgs) -> Result<()> {
    for f in write(&args.from)? {
        println!("wrote {}", f.display());
    }
    Ok(())
}

/// One periodic evaluation: env steps, updates so far, and its numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPoint {
    pub env_steps: f64,
    pub updates: f64,
    pub success_rate: f64,
    pub mean_distance_m: f64,
    pub mean_return: f64,
    pub episodes: f64,
}

/// The evaluations logged in `metrics` (lines with an "eval" object), with the update
/// count of the last line before each.
pub fn eval_points(metrics: &Path) -> Result<Vec<EvalPoint>> {
    let text = std::fs::read_to_string(metrics)
        .with_context(|| format!("reading {}", metrics.display()))?;
    let mut out = Vec::new();
    let mut updates = 0.0;
    for (k, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("{} line {}: not JSON", metrics.display(), k + 1))?;
        if let Some(u) = v["updates"].as_f64() {
            updates = u;
        }
        let e = &v["eval"];
        if e.is_object() {
            let num = |key: &str| {
                e[key].as_f64().with_context(|| {
                    format!(
                        "{} line {}: eval has no number {key}",
                        metrics.display(),
                        k + 1
                    )
                })
            };
            out.push(EvalPoint {
                env_steps: v["env_steps"].as_f64().with_context(|| {
                    format!("{} line {}: no env_steps", metrics.display(), k + 1)
                })?,
                updates,
                success_rate: num("success_rate")?,
                mean_distance_m: num("mean_distance_m")?,
                mean_return: num("mean_return")?,
                episodes: num("episodes")?,
            });
        }
    }
    Ok(out)
}

/// Writes DIR/eval.csv, DIR/eval-success.png, DIR/eval-distance.png and DIR/return.png;
/// returns their paths.
pub fn write(dir: &Path) -> Result<Vec<PathBuf>> {
    let metrics = dir.join("metrics.jsonl");
    let points = eval_points(&metrics)?;
    let mut csv =
        String::from("env_steps,updates,episodes,success_rate,mean_distance_m,mean_return\n");
    for p in &points {
        writeln!(
            csv,
            "{},{},{},{},{:.2},{:.3}",
            p.env_steps, p.updates, p.episodes, p.success_rate, p.mean_distance_m, p.mean_return
        )?;
    }
    let csv_path = dir.join("eval.csv");
    indrive_world::atomic_write(&csv_path, csv.as_bytes())?;
    let mut written = vec![csv_path];
    let name = dir
        .file_name()
        .map_or_else(|| "run".to_string(), |n| n.to_string_lossy().into_owned());
    let eval = |f: fn(&EvalPoint) -> f64| -> Vec<(f64, f64)> {
        points.iter().map(|p| (p.env_steps, f(p))).collect()
    };
    for (file, title, y, pts) in [
        (
            "eval-success.png",
            "evaluation: success rate",
            "% of episodes",
            eval(|p| p.success_rate),
        ),
        (
            "eval-distance.png",
            "evaluation: distance per episode",
            "m",
            eval(|p| p.mean_distance_m),
        ),
        (
            "return.png",
            "training episodes: return",
            "return",
            series(&metrics, "return"),
        ),
    ] {
        let path = dir.join(file);
        line_plot(&path, title, "env steps", y, &[(name.clone(), pts)])?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluations_are_read_with_the_updates_before_them() {
        let dir = std::env::temp_dir().join(format!("indrive-curves-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let lines = [
            r#"{"env_steps":1000,"updates":0,"return":-3.0}"#,
            r#"{"env_steps":2000,"updates":40,"return":-1.0}"#,
            r#"{"env_steps":2000,"eval":{"success_rate":20.0,"mean_distance_m":55.5,"mean_return":12.0,"episodes":5}}"#,
            r#"{"env_steps":3000,"updates":80,"return":4.0}"#,
            r#"{"env_steps":3000,"eval":{"success_rate":40.0,"mean_distance_m":99.0,"mean_return":30.0,"episodes":5}}"#,
        ];
        std::fs::write(dir.join("metrics.jsonl"), lines.join("\n")).unwrap();
        let pts = eval_points(&dir.join("metrics.jsonl")).unwrap();
        assert_eq!(pts.len(), 2);
        assert_eq!((pts[0].env_steps, pts[0].updates), (2000.0, 40.0));
        assert_eq!((pts[1].success_rate, pts[1].mean_distance_m), (40.0, 99.0));
        let files = write(&dir).unwrap();
        assert_eq!(files.len(), 4);
        for f in &files {
            assert!(std::fs::metadata(f).unwrap().len() > 0, "{}", f.display());
        }
        let csv = std::fs::read_to_string(dir.join("eval.csv")).unwrap();
        assert_eq!(csv.lines().nth(2), Some("3000,80,5,40,99.00,30.000"));
        // A line that is not JSON is named.
        std::fs::write(dir.join("metrics.jsonl"), "{\"env_steps\":1}\nnot json\n").unwrap();
        let e = eval_points(&dir.join("metrics.jsonl")).unwrap_err();
        assert!(format!("{e:#}").contains("line 2"), "{e:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
