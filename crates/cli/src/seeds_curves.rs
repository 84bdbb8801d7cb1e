//! The merged report's curves of success against task env steps: each arm's in-run
//! evaluations, at each step the mean over the seeds that evaluated there, with the least
//! and the greatest beside it in a CSV, so that how fast each arm learns to drive can be
//! read over seeds and not from one.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Result;
use indrive_world::task::Task;

use crate::experiment_plan::task_runs;
use crate::run_curves::eval_points;
use crate::seeds_report::spread;
use crate::success_curves::plot_pair;

/// One arm's in-run evaluations over the seeds: env steps -> (success %, metres) per seed.
type BySteps = BTreeMap<u64, Vec<(f64, f64)>>;

/// `out` with `-suffix` after its stem: the files that go beside the merged report.
fn beside(out: &Path, suffix: &str) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "report".into());
    out.with_file_name(format!("{stem}-{suffix}"))
}

/// Appends the section to `md` for the experiment folders `dirs` (one seed each) and
/// `tasks`, and writes beside the merged report `out` (OUT-STEM-success-TASK.png,
/// -distance-TASK.png and -success-curves.csv) for each task with an in-run evaluation.
pub fn write_section(dirs: &[&Path], tasks: &[Task], out: &Path, md: &mut String) -> Result<()> {
    writeln!(md, "## Success during task training, over seeds\n")?;
    let mut csv = String::from(
        "run,task,env_steps,seeds,success_mean,success_min,success_max,distance_mean,distance_min,distance_max\n",
    );
    let mut any = false;
    for &task in tasks {
        let t = task.short();
        let (mut series, mut metres) = (Vec::new(), Vec::new());
        for (run, name) in task_runs(task) {
            let mut by_steps = BySteps::new();
            for dir in dirs {
                let metrics = dir.join(&run).join("metrics.jsonl");
                if !metrics.exists() {
                    continue;
                }
                for p in eval_points(&metrics)? {
                    by_steps
                        .entry(p.env_steps as u64)
                        .or_default()
                        .push((p.success_rate, p.mean_distance_m));
                }
            }
            if by_steps.is_empty() {
                continue;
            }
            let (mut s, mut m) = (Vec::new(), Vec::new());
            for (steps, seeds) in &by_steps {
                let (sm, slo, shi) = spread(&seeds.iter().map(|x| x.0).collect::<Vec<_>>());
                let (dm, dlo, dhi) = spread(&seeds.iter().map(|x| x.1).collect::<Vec<_>>());
                writeln!(
                    csv,
                    "{run},{t},{steps},{},{sm:.1},{slo:.1},{shi:.1},{dm:.1},{dlo:.1},{dhi:.1}",
                    seeds.len()
                )?;
                s.push((*steps as f64, sm));
                m.push((*steps as f64, dm));
            }
            series.push((name.to_string(), s));
            metres.push((name.to_string(), m));
        }
        if series.is_empty() {
            continue;
        }
        any = true;
        let title = format!("in-run evaluations, mean over {} seeds", dirs.len());
        plot_pair(t, &series, &metres, &title, |f| beside(out, f), md)?;
    }
    let csv_path = beside(out, "success-curves.csv");
    let csv_name = csv_path.file_name().unwrap_or_default().to_string_lossy();
    if any {
        writeln!(
            md,
            "Each point is the mean over the seeds of one in-run evaluation in the training \
             town at that step (`train.eval_every`, `train.eval_episodes`); `{csv_name}` \
             has every point with the seeds' least and greatest. A success reads beside its \
             metres per episode: a car that creeps until the step budget runs out succeeds.\n"
        )?;
    } else {
        writeln!(
            md,
            "No run of these experiments evaluated during training, so there are no curves \
             of success.\n"
        )?;
    }
    indrive_world::atomic_write(&csv_path, csv.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::success_curves::tests::{eval, run_with, NOT_AN_EVALUATION};

    #[test]
    fn seeds_evaluations_merge_into_means_and_ranges_at_each_step() {
        let root = std::env::temp_dir().join(format!("indrive-seedcurves-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let (a, b) = (root.join("s0"), root.join("s1"));
        run_with(
            &a,
            "indrive-lf",
            &[eval(2500, 20.0, 100.0), eval(5000, 60.0, 150.0)],
        );
        run_with(
            &b,
            "indrive-lf",
            &[eval(2500, 40.0, 50.0), eval(5000, 0.0, 250.0)],
        );
        // One seed's DreamerV3 only: its points count one seed.
        run_with(&a, "dreamerv3-lf", &[eval(5000, 0.0, 10.0)]);
        let out = root.join("merged.md");
        let mut md = String::new();
        write_section(&[&a, &b], &[Task::LaneFollowing], &out, &mut md).unwrap();
        assert!(md.contains("![lf](merged-success-lf.png)"), "{md}");
        assert!(md.contains("![lf](merged-distance-lf.png)"), "{md}");
        assert!(root.join("merged-success-lf.png").exists());
        assert!(root.join("merged-distance-lf.png").exists());
        let csv = std::fs::read_to_string(root.join("merged-success-curves.csv")).unwrap();
        let rows: Vec<&str> = csv.lines().skip(1).collect();
        assert_eq!(
            rows,
            [
                "indrive-lf,lf,2500,2,30.0,20.0,40.0,75.0,50.0,100.0",
                "indrive-lf,lf,5000,2,30.0,0.0,60.0,200.0,150.0,250.0",
                "dreamerv3-lf,lf,5000,1,0.0,0.0,0.0,10.0,10.0,10.0",
            ]
        );
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn seeds_without_in_run_evaluations_say_so() {
        let root =
            std::env::temp_dir().join(format!("indrive-seednocurves-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let a = root.join("s0");
        run_with(&a, "indrive-lf", &[NOT_AN_EVALUATION.to_string()]);
        let mut md = String::new();
        write_section(&[&a], &[Task::LaneFollowing], &root.join("m.md"), &mut md).unwrap();
        assert!(md.contains("no curves of success"), "{md}");
        assert!(!root.join("m-success-lf.png").exists());
        std::fs::remove_dir_all(&root).unwrap();
    }
}
