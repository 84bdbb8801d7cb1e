//! `indrive report DIR...`: experiments of one plan run with different seeds, merged into
//! one report: each Table II figure as the mean over seeds and its range, the
//! exploration's coverage likewise, and the arms' curves of success (`seeds_curves`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use indrive_world::task::Task;

use crate::experiment_plan::{Plan, Row, MODELS};
use crate::map_cmd::json_line;
use crate::report::read_rows;

#[derive(Args)]
pub struct ReportArgs {
    /// Experiment folders (`indrive experiment --logdir`) of one plan, one seed each
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// The merged report (Markdown); its numbers go to a CSV beside it
    #[arg(long, short, default_value = "report-seeds.md")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

/// One experiment folder: its plan without the seed, the seed, its rows and coverage.
struct Experiment {
    dir: PathBuf,
    plan: Plan,
    seed: String,
    rows: Vec<Row>,
    coverage: serde_json::Value,
}

fn read_experiment(dir: &Path) -> Result<Experiment> {
    let path = dir.join("plan.toml");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "{}: not an experiment folder (no readable plan.toml)",
            dir.display()
        )
    })?;
    let mut plan: Plan =
        toml::from_str(&text).with_context(|| format!("{}: not a plan", path.display()))?;
    // The seed is the one thing that may differ; 0 is the training default.
    let mut seed = "0".to_string();
    plan.sets.retain(|s| match s.strip_prefix("train.seed=") {
        Some(v) => {
            seed = v.to_string();
            false
        }
        None => true,
    });
    let coverage = std::fs::read_to_string(dir.join("explore/coverage.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    Ok(Experiment {
        dir: dir.to_path_buf(),
        plan,
        seed,
        rows: read_rows(dir)?,
        coverage,
    })
}

/// Mean, least and greatest of `v` (not empty).
pub(crate) fn spread(v: &[f64]) -> (f64, f64, f64) {
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (mean, lo, hi)
}

/// "mean (least-greatest)" with `digits` decimals; "-" for no values.
fn cell(v: &[f64], digits: usize) -> String {
    if v.is_empty() {
        return "-".into();
    }
    let (m, lo, hi) = spread(v);
    if v.len() == 1 {
        format!("{m:.digits$}")
    } else {
        format!("{m:.digits$} ({lo:.digits$}-{hi:.digits$})")
    }
}

/// The merged Markdown and CSV of experiments that share a plan.
fn merge(exps: &[Experiment]) -> (String, String) {
    let plan = &exps[0].plan;
    let seeds: Vec<&str> = exps.iter().map(|e| e.seed.as_str()).collect();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# InDRiVE experiment: `{}` preset, {} seeds\n",
        plan.name,
        exps.len()
    );
    let _ = writeln!(
        md,
        "Seeds {} (folders {}). Each figure is the mean over the seeds whose experiment has it, \
         with the least and the greatest in brackets; `seeds` says how many have it. Seen town \
         `{}`, unseen town `{}` (evaluation only); {} episodes per agent, town and seed. m per \
         success and m/s per success: the mean distance of the successful episodes and their \
         speed, over the seeds that had one (a success that creeps drives little, slowly).\n",
        seeds.join(", "),
        exps.iter()
            .map(|e| format!("`{}`", e.dir.display()))
            .collect::<Vec<_>>()
            .join(", "),
        plan.seen,
        plan.unseen,
        plan.eval_episodes
    );
    let mut csv = String::from(
        "model,task,town,seeds,success_mean,success_min,success_max,infraction_mean,infraction_min,infraction_max,distance_mean,distance_min,distance_max,overridden_decisions,success_distance_mean,success_distance_min,success_distance_max,success_speed_mean,success_speed_min,success_speed_max\n",
    );
    for task in Task::ALL {
        let t = task.short();
        if !plan.tasks.iter().any(|x| x == t) {
            continue;
        }
        let _ = writeln!(md, "## {}\n", t.to_uppercase());
        let _ = writeln!(
            md,
            "| model | seeds | SR seen | IR seen | m driven seen | m per success seen | m/s per success seen | SR unseen | IR unseen | m driven unseen | m per success unseen | m/s per success unseen | overridden |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        );
        for (key, name) in MODELS {
            let of = |town: &str| -> Vec<&Row> {
                exps.iter()
                    .filter_map(|e| {
                        e.rows
                            .iter()
                            .find(|r| r.model == key && r.task == t && r.town == town)
                    })
                    .collect()
            };
            let (s, u) = (of("seen"), of("unseen"));
            if s.is_empty() && u.is_empty() {
                continue;
            }
            let vals = |rows: &[&Row], f: fn(&Row) -> f64| -> Vec<f64> {
                rows.iter().map(|r| f(r)).collect()
            };
            let per_success = |rows: &[&Row]| -> Vec<f64> {
                rows.iter()
                    .filter_map(|r| r.success.map(|d| d.metres))
                    .collect()
            };
            let speed_of_success = |rows: &[&Row]| -> Vec<f64> {
                rows.iter()
                    .filter_map(|r| r.success.map(|d| d.speed_m_s))
                    .collect()
            };
            let overridden: u64 = s.iter().chain(&u).map(|r| r.overridden_decisions).sum();
            let _ = writeln!(
                md,
                "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {overridden} |",
                s.len().max(u.len()),
                cell(&vals(&s, |r| r.success_rate), 1),
                cell(&vals(&s, |r| r.infraction_rate), 1),
                cell(&vals(&s, |r| r.mean_distance_m), 0),
                cell(&per_success(&s), 0),
                cell(&speed_of_success(&s), 1),
                cell(&vals(&u, |r| r.success_rate), 1),
                cell(&vals(&u, |r| r.infraction_rate), 1),
                cell(&vals(&u, |r| r.mean_distance_m), 0),
                cell(&per_success(&u), 0),
                cell(&speed_of_success(&u), 1),
            );
            for (town, rows) in [("seen", &s), ("unseen", &u)] {
                if rows.is_empty() {
                    continue;
                }
                let (sm, slo, shi) = spread(&vals(rows, |r| r.success_rate));
                let (im, ilo, ihi) = spread(&vals(rows, |r| r.infraction_rate));
                let (dm, dlo, dhi) = spread(&vals(rows, |r| r.mean_distance_m));
                let over: u64 = rows.iter().map(|r| r.overridden_decisions).sum();
                let triple = |v: Vec<f64>| {
                    if v.is_empty() {
                        ",,".to_string()
                    } else {
                        let (m, lo, hi) = spread(&v);
                        format!("{m},{lo},{hi}")
                    }
                };
                let succ = triple(per_success(rows));
                let speed = triple(speed_of_success(rows));
                let _ = writeln!(
                    csv,
                    "{key},{t},{town},{},{sm},{slo},{shi},{im},{ilo},{ihi},{dm},{dlo},{dhi},{over},{succ},{speed}",
                    rows.len()
                );
            }
        }
        let _ = writeln!(md);
    }
    let _ = writeln!(md, "## Exploration coverage of the seen town, per world\n");
    let _ = writeln!(
        md,
        "| driver | seeds | lane length driven (%) | distinct junction turns |\n|---|---|---|---|"
    );
    for (key, name) in [("explore", "curiosity"), ("random", "random actions")] {
        let get = |k: &str, scale: f64| -> Vec<f64> {
            exps.iter()
                .filter_map(|e| e.coverage[key][k].as_f64().map(|x| x * scale))
                .collect()
        };
        let share = get("coverage/lane_share", 100.0);
        let _ = writeln!(
            md,
            "| {name} | {} | {} | {} |",
            share.len(),
            cell(&share, 1),
            cell(&get("coverage/junction_turns", 1.0), 1)
        );
    }
    (md, csv)
}

pub fn run(a: ReportArgs) -> Result<()> {
    let exps = a
        .dirs
        .iter()
        .map(|d| read_experiment(d))
        .collect::<Result<Vec<_>>>()?;
    let first = &exps[0];
    for e in &exps[1..] {
        if e.plan != first.plan {
            bail!(
                "{} holds another plan than {} (only the seed may differ): merge experiments of one preset and one set of --set options",
                e.dir.display(),
                first.dir.display()
            );
        }
    }
    let mut by_seed: BTreeMap<&str, &Path> = BTreeMap::new();
    for e in &exps {
        if let Some(other) = by_seed.insert(&e.seed, &e.dir) {
            bail!(
                "{} and {} both hold seed {}: give each seed once",
                other.display(),
                e.dir.display(),
                e.seed
            );
        }
    }
    if exps.iter().all(|e| e.rows.is_empty()) {
        bail!("none of the folders holds an evaluated agent yet (results/ is empty)");
    }
    if let Some(parent) = a.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {} for the report", parent.display()))?;
    }
    let (mut md, csv) = merge(&exps);
    let tasks: Vec<Task> = Task::ALL
        .into_iter()
        .filter(|t| first.plan.tasks.iter().any(|x| x == t.short()))
        .collect();
    let dirs: Vec<&Path> = exps.iter().map(|e| e.dir.as_path()).collect();
    crate::seeds_curves::write_section(&dirs, &tasks, &a.out, &mut md)?;
    indrive_world::atomic_write(&a.out, md.as_bytes())
        .with_context(|| format!("writing {}", a.out.display()))?;
    let csv_path = a.out.with_extension("csv");
    indrive_world::atomic_write(&csv_path, csv.as_bytes())
        .with_context(|| format!("writing {}", csv_path.display()))?;
    if !a.json {
        println!(
            "report of {} seeds in {} (numbers in {})",
            exps.len(),
            a.out.display(),
            csv_path.display()
        );
    }
    json_line(&serde_json::json!({
        "report": a.out.display().to_string(),
        "csv": csv_path.display().to_string(),
        "seeds": exps.iter().map(|e| e.seed.clone()).collect::<Vec<_>>(),
        "rows": csv.lines().count() - 1,
    }));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment_plan::plan_of;

    /// An experiment folder holding the smoke plan with `seed` and LF rows of DreamerV3
    /// with the given success rates in the seen and unseen towns.
    fn folder(root: &Path, seed: u64, seen: f64, unseen: f64) -> PathBuf {
        let dir = root.join(format!("seed{seed}"));
        std::fs::create_dir_all(dir.join("results")).unwrap();
        let mut plan = plan_of("smoke").unwrap();
        plan.sets.push(format!("train.seed={seed}"));
        std::fs::write(dir.join("plan.toml"), toml::to_string(&plan).unwrap()).unwrap();
        for (town, sr) in [("seen", seen), ("unseen", unseen)] {
            let row = Row {
                id: format!("dreamerv3-lf-{town}"),
                model: "dreamerv3".into(),
                task: "lf".into(),
                town: town.into(),
                map: "m".into(),
                explore_steps: 0,
                task_steps: 100,
                eval_episodes: 50,
                success_rate: sr,
                infraction_rate: 100.0 - sr,
                mean_return: 1.0,
                mean_distance_m: 2.0 * sr,
                task_returns: BTreeMap::new(),
                end_causes: BTreeMap::new(),
                collisions: BTreeMap::new(),
                overridden_decisions: 0,
                success: None,
            };
            std::fs::write(
                dir.join(format!("results/dreamerv3-lf-{town}.json")),
                serde_json::to_string(&row).unwrap(),
            )
            .unwrap();
            // The episode ends: two successes of 100 and 300 m times the seed in the seen
            // town, and one off the road; none succeeds in the unseen town.
            let ends = if town == "seen" {
                format!(
                    "episode,end,metres,seconds\n0,success,{},100.0\n1,off_road,500.0,20.0\n2,success,{},100.0\n",
                    100 * seed,
                    300 * seed
                )
            } else {
                "episode,end,metres,seconds\n0,collision,80.0,12.0\n".to_string()
            };
            std::fs::create_dir_all(dir.join("ends")).unwrap();
            std::fs::write(dir.join(format!("ends/dreamerv3-lf-{town}.csv")), ends).unwrap();
        }
        dir
    }

    #[test]
    fn seeds_merge_into_means_and_ranges() {
        let root = std::env::temp_dir().join(format!("indrive-seeds-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let a = folder(&root, 1, 48.0, 30.0);
        let b = folder(&root, 2, 86.0, 50.0);
        let out = root.join("merged.md");
        let args = |dirs: Vec<PathBuf>| ReportArgs {
            dirs,
            out: out.clone(),
            json: true,
        };
        run(args(vec![a.clone(), b.clone()])).unwrap();
        let md = std::fs::read_to_string(&out).unwrap();
        assert!(md.contains("Seeds 1, 2"), "{md}");
        // SR seen: mean 67 of 48 and 86; m driven seen: 134 of 96 and 172; m per success
        // seen: 200 for seed 1 ((100 + 300) / 2), 400 for seed 2, so 300 (200-400); none
        // in the unseen town. m/s per success seen: 400 m in 200 s for seed 1, 800 m in
        // 200 s for seed 2, so 3.0 (2.0-4.0).
        assert!(
            md.contains("| DreamerV3 from scratch | 2 | 67.0 (48.0-86.0) | 33.0 (14.0-52.0) | 134 (96-172) | 300 (200-400) | 3.0 (2.0-4.0) | 40.0 (30.0-50.0) | 60.0 (50.0-70.0) | 80 (60-100) | - | - | 0 |"),
            "{md}"
        );
        let csv = std::fs::read_to_string(root.join("merged.csv")).unwrap();
        assert!(
            csv.lines().any(
                |l| l == "dreamerv3,lf,seen,2,67,48,86,33,14,52,134,96,172,0,300,200,400,3,2,4"
            ),
            "{csv}"
        );
        assert!(
            csv.lines()
                .any(|l| l == "dreamerv3,lf,unseen,2,40,30,50,60,50,70,80,60,100,0,,,,,,"),
            "{csv}"
        );
        // The same seed twice, another plan, a folder that is no experiment: refused.
        let e = run(args(vec![a.clone(), a.clone()]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("both hold seed 1"), "{e}");
        let mut other = plan_of("smoke").unwrap();
        other.eval_episodes += 1;
        let c = folder(&root, 3, 10.0, 10.0);
        std::fs::write(c.join("plan.toml"), toml::to_string(&other).unwrap()).unwrap();
        let e = run(args(vec![a.clone(), c])).unwrap_err().to_string();
        assert!(e.contains("another plan"), "{e}");
        let e = run(args(vec![root.join("nothing")]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not an experiment folder"), "{e}");
        std::fs::remove_dir_all(&root).ok();
    }
}
