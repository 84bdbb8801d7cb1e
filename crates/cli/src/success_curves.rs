//! The report's curves of success rate against task env steps: every arm's in-run
//! evaluations (few-shot adaptation and training from scratch), so that how fast each
//! learns to drive can be seen, not only where it ends.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use indrive_world::task::Task;

use crate::experiment_plan::task_runs;
use crate::report::line_plot;
use crate::run_curves::{eval_points, EvalPoint};

/// Appends the section to `md`, writes DIR/success-TASK.png and DIR/distance-TASK.png for
/// each task that has an in-run evaluation and DIR/success-curves.csv with every point.
pub fn write_section(
    dir: &Path,
    tasks: &[Task],
    explore_steps: u64,
    md: &mut String,
) -> Result<()> {
    writeln!(md, "## Success during task training\n")?;
    let mut csv = String::from("run,task,env_steps,episodes,success_rate,mean_distance_m\n");
    let mut any = false;
    for &task in tasks {
        let t = task.short();
        let (mut series, mut metres) = (Vec::new(), Vec::new());
        for (run, name) in task_runs(task) {
            let metrics = dir.join(&run).join("metrics.jsonl");
            if !metrics.exists() {
                continue;
            }
            let points = eval_points(&metrics)?;
            if points.is_empty() {
                continue;
            }
            for p in &points {
                writeln!(
                    csv,
                    "{run},{t},{},{},{},{:.1}",
                    p.env_steps, p.episodes, p.success_rate, p.mean_distance_m
                )?;
            }
            let along =
                |f: fn(&EvalPoint) -> f64| points.iter().map(|p| (p.env_steps, f(p))).collect();
            series.push((name.to_string(), along(|p| p.success_rate)));
            metres.push((name.to_string(), along(|p| p.mean_distance_m)));
        }
        if series.is_empty() {
            continue;
        }
        any = true;
        plot_pair(
            t,
            &series,
            &metres,
            "in-run evaluations",
            |f| dir.join(f),
            md,
        )?;
    }
    if any {
        writeln!(
            md,
            "Each point is one in-run evaluation in the training town (`train.eval_every`, \
             `train.eval_episodes`), as logged in each run's `metrics.jsonl`; InDRiVE's \
             points come after {explore_steps} exploration steps. Read a success beside its \
             metres per episode: a car that creeps until the step budget runs out succeeds. \
             `success-curves.csv` has every point.\n"
        )?;
    } else {
        writeln!(
            md,
            "No run of this experiment evaluated during training (its plan sets \
             `train.eval_episodes = 0`), so there are no curves of success.\n"
        )?;
    }
    indrive_world::atomic_write(&dir.join("success-curves.csv"), csv.as_bytes())?;
    Ok(())
}

/// One task's curves, as PNGs named by `path_of` (from the file name): success rate and,
/// beside it (a success that stands or creeps shows there), metres per episode, against
/// task env steps; each linked in `md` by its file name.
pub fn plot_pair(
    t: &str,
    success: &[(String, Vec<(f64, f64)>)],
    metres: &[(String, Vec<(f64, f64)>)],
    title: &str,
    path_of: impl Fn(&str) -> std::path::PathBuf,
    md: &mut String,
) -> Result<()> {
    for (file, what, y, s) in [
        (
            format!("success-{t}.png"),
            "success rate",
            "% of episodes",
            success,
        ),
        (
            format!("distance-{t}.png"),
            "metres per episode",
            "m",
            metres,
        ),
    ] {
        let png = path_of(&file);
        line_plot(&png, &format!("{title}: {what}"), "task env steps", y, s)?;
        let name = png.file_name().unwrap_or_default().to_string_lossy();
        writeln!(md, "![{t}]({name})\n")?;
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A run folder `run` in `dir` whose metrics are `lines`.
    pub(crate) fn run_with(dir: &Path, run: &str, lines: &[String]) {
        std::fs::create_dir_all(dir.join(run)).unwrap();
        std::fs::write(dir.join(run).join("metrics.jsonl"), lines.join("\n") + "\n").unwrap();
    }

    /// A metrics row of an in-run evaluation at `steps`.
    pub(crate) fn eval(steps: u64, success: f64, metres: f64) -> String {
        format!(
            r#"{{"env_steps":{steps},"eval":{{"success_rate":{success},"mean_distance_m":{metres},"mean_return":5.0,"episodes":5}}}}"#
        )
    }

    /// A metrics row of updates, not of an evaluation.
    pub(crate) const NOT_AN_EVALUATION: &str = r#"{"env_steps":1000,"updates":10}"#;

    #[test]
    fn each_arms_in_run_evaluations_become_a_curve_and_csv_rows() {
        let dir = std::env::temp_dir().join(format!("indrive-success-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (a, b) = (eval(2000, 20.0, 120.0), eval(4000, 60.0, 120.0));
        run_with(&dir, "indrive-lf", &[NOT_AN_EVALUATION.to_string(), a, b]);
        run_with(&dir, "dreamerv3-lf", &[eval(4000, 0.0, 120.0)]);
        let mut md = String::new();
        write_section(&dir, &[Task::LaneFollowing], 30000, &mut md).unwrap();
        assert!(md.contains("![lf](success-lf.png)"), "{md}");
        assert!(md.contains("![lf](distance-lf.png)"), "{md}");
        assert!(md.contains("after 30000 exploration steps"), "{md}");
        assert!(dir.join("success-lf.png").exists() && dir.join("distance-lf.png").exists());
        let csv = std::fs::read_to_string(dir.join("success-curves.csv")).unwrap();
        let rows: Vec<&str> = csv.lines().collect();
        assert_eq!(
            rows,
            [
                "run,task,env_steps,episodes,success_rate,mean_distance_m",
                "indrive-lf,lf,2000,5,20,120.0",
                "indrive-lf,lf,4000,5,60,120.0",
                "dreamerv3-lf,lf,4000,5,0,120.0",
            ]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn runs_without_in_run_evaluations_say_so() {
        let dir = std::env::temp_dir().join(format!("indrive-nosuccess-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        run_with(&dir, "indrive-lf", &[NOT_AN_EVALUATION.to_string()]);
        let mut md = String::new();
        write_section(&dir, &[Task::LaneFollowing], 30000, &mut md).unwrap();
        assert!(md.contains("no curves of success"), "{md}");
        assert!(!dir.join("success-lf.png").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
