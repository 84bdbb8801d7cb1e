//! `indrive experiment`: the paper's protocol from one command. Exploration by curiosity in
//! the seen town; per task, zero-shot (the frozen exploration policy, and a task policy
//! trained in imagination on the logged rewards), few-shot adaptation, DreamerV3 and
//! DreamerV2 from scratch on the same total env steps; every agent evaluated in the seen and
//! the unseen town; then the report.
//!
//! Every stage leaves its result in DIR (a run directory with a `done.json`, an evaluation
//! in `results/ID.json`), so running the same command again continues where it stopped:
//! finished stages are skipped and an interrupted training run resumes from its checkpoint.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use indrive_agent::config::{Algo, Config};
use indrive_agent::evaluate::EvalResult;
use indrive_agent::train::TrainOptions;
use indrive_world::env::Town;
use indrive_world::task::Task;

use crate::experiment_plan::{model_name, plan_of, Plan, Row};
use crate::map_cmd::{json_line, load_map};
use crate::train_cmd::{
    evaluate_dir, finetune_config, parse_task, random_coverage, read_config, read_last_coverage,
    stop_flag, train_on, world_config, EvalSpec, Policy, RunFlags,
};

#[derive(Args)]
pub struct ExperimentArgs {
    /// smoke (minutes), quick (lane following, within 75 minutes), cpu (the whole protocol
    /// on a laptop CPU) or paper (a GPU)
    #[arg(long, default_value = "smoke")]
    preset: String,
    #[arg(long)]
    logdir: PathBuf,
    /// The town agents train in (an .xodr file or a built-in town)
    #[arg(long)]
    seen: Option<String>,
    /// The town they are only evaluated in
    #[arg(long)]
    unseen: Option<String>,
    /// The seed of every training run (`train.seed`); each seed is an experiment of its
    /// own folder, and every seed's agents meet the same evaluation episodes
    #[arg(long)]
    seed: Option<u64>,
    /// Print how long each stage will take on this machine (measured in a few seconds)
    /// and stop there
    #[arg(long)]
    estimate: bool,
    /// Its --set keys override every run's configuration
    #[command(flatten)]
    run: RunFlags,
}

/// Seconds spent per stage, over every invocation (DIR/timing.json).
struct Timing {
    path: PathBuf,
    seconds: BTreeMap<String, f64>,
}

impl Timing {
    fn open(dir: &Path) -> Self {
        let path = dir.join("timing.json");
        let seconds = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
        Timing { path, seconds }
    }
    fn add(&mut self, stage: &str, s: f64) -> Result<()> {
        *self.seconds.entry(stage.to_string()).or_default() += s;
        indrive_world::atomic_write(
            &self.path,
            serde_json::to_string_pretty(&self.seconds)?.as_bytes(),
        )?;
        Ok(())
    }
}

struct Runner<'a> {
    dir: PathBuf,
    plan: &'a Plan,
    device: tch::Device,
    stop: Arc<AtomicBool>,
    timing: Timing,
    quiet: bool,
}

impl Runner<'_> {
    fn say(&self, m: &str) {
        if !self.quiet {
            eprintln!("indrive experiment: {m}");
        }
    }

    fn stopped(&self) -> Result<()> {
        if self.stop.load(Ordering::SeqCst) {
            bail!(
                "stopped; run the same command again to continue from {}",
                self.dir.display()
            );
        }
        Ok(())
    }

    /// Trains the run in `opts.logdir` up to `opts.steps` (resuming it when it has a
    /// checkpoint) unless its done.json says it is finished.
    fn train(&mut self, name: &str, cfg: &Config, opts: TrainOptions) -> Result<()> {
        let steps = opts.steps;
        let done = opts.logdir.join("done.json");
        if done.exists() && read_steps(&done)? >= steps {
            return Ok(());
        }
        // A stage that began goes on, from its checkpoint or, killed before its first,
        // from its configuration and replay.
        let resume = opts.logdir.join("config.toml").exists();
        self.say(&format!(
            "{name}: {} to {steps} steps in {}",
            if resume { "resuming" } else { "training" },
            opts.logdir.display()
        ));
        let t = Instant::now();
        let opts = TrainOptions {
            resume,
            progress: crate::progress::Bar::shared(!self.quiet),
            ..opts
        };
        let s = train_on(
            cfg,
            &self.plan.seen,
            &opts,
            self.device,
            Arc::clone(&self.stop),
        )?;
        self.timing.add(name, t.elapsed().as_secs_f64())?;
        self.stopped()?;
        indrive_world::atomic_write(&done, serde_json::to_string_pretty(&s)?.as_bytes())?;
        Ok(())
    }

    /// Evaluates DIR/`run` in both towns (skipping what results/ already holds).
    #[allow(clippy::too_many_arguments)]
    fn evaluate(
        &mut self,
        model: &str,
        run: &str,
        policy: Policy,
        task: Task,
        explore_steps: u64,
        task_steps: u64,
        video: bool,
    ) -> Result<()> {
        let towns = [
            ("seen", self.plan.seen.clone()),
            ("unseen", self.plan.unseen.clone()),
        ];
        for (k, (town, map)) in towns.into_iter().enumerate() {
            let id = format!("{model}-{}-{town}", task.short());
            let path = self.dir.join("results").join(format!("{id}.json"));
            if path.exists() {
                continue;
            }
            self.say(&format!(
                "evaluating {} on {} ({town}), {} episodes",
                model_name(model),
                task.short(),
                self.plan.eval_episodes
            ));
            let t = Instant::now();
            let videos = self.dir.join("videos");
            std::fs::create_dir_all(&videos)?;
            let (gif, dream) = (
                videos.join(format!("{id}.gif")),
                videos.join(format!("{id}-dream.gif")),
            );
            let with_video = video && self.plan.videos && k == 0;
            let ends_dir = self.dir.join("ends");
            std::fs::create_dir_all(&ends_dir)?;
            let ends = ends_dir.join(format!("{id}.csv"));
            let spec = EvalSpec {
                map: &map,
                task,
                episodes: self.plan.eval_episodes,
                // Every agent meets the same episodes in a town.
                seed: 1000 + k as u64,
                policy,
                sample: false,
                video: with_video.then_some(gif.as_path()),
                video_episode: 0,
                dream: with_video.then_some(dream.as_path()),
                probe: None,
                ends: Some(&ends),
            };
            let r: EvalResult = evaluate_dir(&self.dir.join(run), &spec, self.device)?;
            let row = Row {
                id: id.clone(),
                model: model.to_string(),
                task: task.short().to_string(),
                town: town.to_string(),
                map,
                explore_steps,
                task_steps,
                eval_episodes: r.episodes,
                success_rate: r.success_rate,
                infraction_rate: r.infraction_rate,
                mean_return: r
                    .task_returns
                    .get(task.short())
                    .copied()
                    .unwrap_or(f64::NAN),
                mean_distance_m: r.mean_distance_m,
                task_returns: r.task_returns,
                end_causes: r.end_causes,
                collisions: r.collisions,
                overridden_decisions: self.overridden_behind(model, run)?,
                success: None,
            };
            indrive_world::atomic_write(&path, serde_json::to_string_pretty(&row)?.as_bytes())?;
            self.timing.add("evaluation", t.elapsed().as_secs_f64())?;
            self.stopped()?;
        }
        Ok(())
    }
}

impl Runner<'_> {
    /// `overridden_decisions` summed over the training runs behind the agent of `run`:
    /// itself (a zero-shot copy counts as the run it copies) and, for InDRiVE, the
    /// exploration it started from.
    fn overridden_behind(&self, model: &str, run: &str) -> Result<u64> {
        let own = run.strip_suffix("-zeroshot").unwrap_or(run);
        let mut runs = vec![own];
        if model.starts_with("indrive") && own != "explore" {
            runs.push("explore");
        }
        let mut n = 0;
        for r in runs {
            let done = self.dir.join(r).join("done.json");
            if done.exists() {
                n += read_done(&done)?["overridden_decisions"]
                    .as_u64()
                    .unwrap_or(0);
            }
        }
        Ok(n)
    }
}

fn read_done(done: &Path) -> Result<serde_json::Value> {
    serde_json::from_str(
        &std::fs::read_to_string(done).with_context(|| format!("reading {}", done.display()))?,
    )
    .with_context(|| format!("{}: not JSON", done.display()))
}

fn read_steps(done: &Path) -> Result<u64> {
    Ok(read_done(done)?["env_steps"].as_u64().unwrap_or(0))
}

/// The preset's plan with the command line's towns, seed and `--set` keys.
fn plan_for(a: &ExperimentArgs) -> Result<Plan> {
    let mut plan = plan_of(&a.preset)?;
    if let Some(s) = &a.seen {
        plan.seen = s.clone();
    }
    if let Some(u) = &a.unseen {
        plan.unseen = u.clone();
    }
    // The command line's keys win over the preset's, for the task runs too.
    plan.sets.extend(a.run.sets.iter().cloned());
    if !plan.task_sets.is_empty() {
        plan.task_sets.extend(a.run.sets.iter().cloned());
    }
    if let Some(seed) = a.seed {
        if let Some(set) = plan.sets.iter().find(|s| s.starts_with("train.seed=")) {
            bail!("--seed {seed} and --set {set} both set the seed: give one");
        }
        plan.sets.push(format!("train.seed={seed}"));
    }
    Ok(plan)
}

pub fn run(a: ExperimentArgs) -> Result<()> {
    let plan = plan_for(&a)?;
    let tasks: Vec<Task> = plan
        .tasks
        .iter()
        .map(|t| parse_task(t))
        .collect::<Result<_>>()?;
    // The maps must load before hours go into training.
    let seen_map = load_map(&plan.seen)?;
    load_map(&plan.unseen)?;
    let device = a.run.device.device()?;
    if a.estimate {
        let stages = stage_estimate(&plan, &tasks, seen_map, device)?;
        if !a.run.json {
            print!("{}", crate::experiment_estimate::table(&stages));
        }
        json_line(&serde_json::json!({ "stages": stages }));
        return Ok(());
    }
    let dir = a.logdir.clone();
    std::fs::create_dir_all(dir.join("results"))
        .with_context(|| format!("creating {}", dir.display()))?;
    let plan_path = dir.join("plan.toml");
    if plan_path.exists() {
        let text = std::fs::read_to_string(&plan_path)?;
        let saved: Plan = toml::from_str(&text)
            .with_context(|| format!("{}: not an experiment plan", plan_path.display()))?;
        if saved != plan {
            bail!(
                "{} holds an experiment with another plan ({} preset; see {}): continue it \
                 with the same arguments, or choose another --logdir",
                dir.display(),
                saved.name,
                plan_path.display()
            );
        }
    } else {
        indrive_world::atomic_write(&plan_path, toml::to_string_pretty(&plan)?.as_bytes())?;
    }
    // How long each stage will take, measured once per folder and said before it starts.
    let estimate_path = dir.join("estimate.json");
    if !estimate_path.exists() {
        let stages = stage_estimate(&plan, &tasks, seen_map, device)?;
        indrive_world::atomic_write(
            &estimate_path,
            serde_json::to_string_pretty(&stages)?.as_bytes(),
        )?;
    }
    if !a.run.json {
        let stages: Vec<crate::experiment_estimate::Stage> =
            serde_json::from_str(&std::fs::read_to_string(&estimate_path)?)
                .with_context(|| format!("{}: not an estimate", estimate_path.display()))?;
        eprint!(
            "indrive experiment: the stages on this machine ({}):\n{}",
            estimate_path.display(),
            crate::experiment_estimate::table(&stages)
        );
    }
    let t0 = Instant::now();
    let mut r = Runner {
        dir: dir.clone(),
        plan: &plan,
        device,
        stop: stop_flag(),
        timing: Timing::open(&dir),
        quiet: a.run.json,
    };
    let p = &plan;

    // Phase 1: curiosity only. Beside it, as in Plan2Explore, a task actor-critic learns
    // the first task in imagination on the reward head; the exploration policy never sees
    // that reward. Adaptation to the first task goes on from it, to the others afresh.
    let xcfg = Config::build(&p.agent_preset, Algo::Dreamerv3, &p.sets)?;
    let xdir = dir.join("explore");
    let opts = TrainOptions {
        task: tasks[0],
        steps: p.explore_steps,
        logdir: xdir.clone(),
        resume: false,
        progress: crate::progress::Bar::shared(true),
        explore: true,
        init: None,
    };
    r.train("explore", &xcfg, opts)?;
    let cov = xdir.join("coverage.json");
    if !cov.exists() {
        r.say("coverage of a random driver on the same steps");
        let t = Instant::now();
        let rcfg = read_config(&xdir)?;
        let wcfg = world_config(&rcfg)?;
        let town = Town::new(load_map(&p.seen)?, wcfg.bev.res);
        let every = rcfg.train.log_every.max(1);
        let (random, curve) = random_coverage(&town, &wcfg, &rcfg, p.explore_steps, every)?;
        let v = serde_json::json!({
            "env_steps": p.explore_steps,
            "explore": read_last_coverage(&xdir.join("metrics.jsonl")),
            "random": random,
            "random_curve": curve.iter().map(|(k, m)| serde_json::json!({"env_steps": k, "stats": m})).collect::<Vec<_>>(),
        });
        indrive_world::atomic_write(&cov, serde_json::to_string_pretty(&v)?.as_bytes())?;
        r.timing.add("coverage", t.elapsed().as_secs_f64())?;
    }
    // Zero-shot (a): the frozen exploration policy. It does not know the task, so one
    // evaluation per town serves every task (the rewards of all tasks are logged).
    let first = tasks[0];
    r.evaluate(
        "indrive-zeroshot-explore",
        "explore",
        Policy::Explore,
        first,
        p.explore_steps,
        0,
        false,
    )?;
    for &task in &tasks[1..] {
        for town in ["seen", "unseen"] {
            let id = |t: Task| format!("indrive-zeroshot-explore-{}-{town}", t.short());
            let path = dir.join("results").join(format!("{}.json", id(task)));
            if path.exists() {
                continue;
            }
            let src = dir.join("results").join(format!("{}.json", id(first)));
            let mut row: Row = serde_json::from_str(
                &std::fs::read_to_string(&src)
                    .with_context(|| format!("reading {}", src.display()))?,
            )
            .with_context(|| format!("{}: not a result", src.display()))?;
            // The same episodes under this task's reward.
            row.id = id(task);
            row.task = task.short().to_string();
            row.mean_return = row
                .task_returns
                .get(task.short())
                .copied()
                .unwrap_or(f64::NAN);
            // Its episode ends too, which the report reads for the metres per success.
            let ends = |t: Task| dir.join("ends").join(format!("{}.csv", id(t)));
            if let Ok(bytes) = std::fs::read(ends(first)) {
                indrive_world::atomic_write(&ends(task), &bytes)?;
            }
            indrive_world::atomic_write(&path, serde_json::to_string_pretty(&row)?.as_bytes())?;
        }
    }
    for &task in &tasks {
        let t = task.short();
        // Zero-shot (b), then few-shot: one adaptation run, evaluated at 0 task steps and
        // at the end.
        let run = format!("indrive-{t}");
        let mut fsets = p.task_run_sets();
        fsets.push(format!("adapt.offline_updates={}", p.offline_updates));
        let fcfg = finetune_config(&xdir, &fsets)?;
        let opts = TrainOptions {
            task,
            steps: 0,
            logdir: dir.join(&run),
            resume: false,
            progress: crate::progress::Bar::shared(true),
            explore: false,
            init: Some(xdir.clone()),
        };
        let zs_done = dir.join(&run).join("zeroshot.json");
        if !zs_done.exists() {
            r.train(&format!("{run} (imagination)"), &fcfg, opts.clone())?;
            // A copy of the zero-shot agent, kept for evaluation after few-shot moves on.
            copy_run(&dir.join(&run), &dir.join(format!("{run}-zeroshot")))?;
            indrive_world::atomic_write(&zs_done, b"{}")?;
        }
        r.evaluate(
            "indrive-zeroshot",
            &format!("{run}-zeroshot"),
            Policy::Task,
            task,
            p.explore_steps,
            0,
            false,
        )?;
        let opts = TrainOptions {
            steps: p.finetune_steps,
            ..opts
        };
        r.train(&format!("{run} (few-shot)"), &fcfg, opts)?;
        r.evaluate(
            "indrive-fewshot",
            &run,
            Policy::Task,
            task,
            p.explore_steps,
            p.finetune_steps,
            true,
        )?;
        for (key, algo) in baselines(p) {
            // At InDRiVE's total steps, and where the plan asks, at its task steps alone.
            let mut arms = vec![(key.to_string(), p.scratch_steps())];
            if p.baselines_at_task_steps {
                arms.push((format!("{key}-task"), p.finetune_steps));
            }
            for (model, steps) in arms {
                let run = format!("{model}-{t}");
                let cfg = Config::build(&p.agent_preset, algo, &p.task_run_sets())?;
                let opts = TrainOptions {
                    task,
                    steps,
                    logdir: dir.join(&run),
                    resume: false,
                    progress: crate::progress::Bar::shared(true),
                    explore: false,
                    init: None,
                };
                r.train(&run, &cfg, opts)?;
                r.evaluate(
                    &model,
                    &run,
                    Policy::Task,
                    task,
                    0,
                    steps,
                    model == "dreamerv3",
                )?;
            }
        }
    }
    let t = Instant::now();
    let report = crate::report::write(&dir, &plan, &tasks)?;
    r.timing.add("report", t.elapsed().as_secs_f64())?;
    let v = serde_json::json!({
        "report": report.display().to_string(),
        "seconds": t0.elapsed().as_secs_f64(),
        "rows": crate::report::read_rows(&dir)?.len(),
    });
    if !a.run.json {
        println!("report in {}", report.display());
    }
    json_line(&v);
    Ok(())
}

/// The plan's baselines with their algorithms, in the report's order.
pub fn baselines(p: &Plan) -> Vec<(&'static str, Algo)> {
    [
        ("dreamerv3", Algo::Dreamerv3),
        ("dreamerv2", Algo::Dreamerv2),
    ]
    .into_iter()
    .filter(|(k, _)| p.baselines.iter().any(|b| b == k))
    .collect()
}

/// The plan's stages with their time on this machine, in the seen town's worlds.
fn stage_estimate(
    plan: &Plan,
    tasks: &[Task],
    seen: indrive_world::RoadMap,
    device: tch::Device,
) -> Result<Vec<crate::experiment_estimate::Stage>> {
    let cfg = Config::build(&plan.agent_preset, Algo::Dreamerv3, &plan.sets)?;
    let town = Town::new(seen, cfg.env.world.bev.res);
    crate::experiment_estimate::estimate(plan, tasks, &town, device)
}

/// Copies the files of a run (checkpoint, configuration; not its replay) to `to`.
fn copy_run(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to)?;
    for name in ["config.toml", "checkpoint.safetensors"] {
        let tmp = to.join(format!(".{name}.tmp"));
        std::fs::copy(from.join(name), &tmp)
            .with_context(|| format!("copying {}", from.join(name).display()))?;
        std::fs::File::open(&tmp)?.sync_all()?;
        std::fs::rename(&tmp, to.join(name))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: ExperimentArgs,
    }

    fn plan(args: &[&str]) -> Result<Plan> {
        let cli = Cli::try_parse_from(["experiment", "--logdir", "x"].iter().chain(args))?;
        plan_for(&cli.args)
    }

    #[test]
    fn the_seed_sets_every_runs_seed_and_only_once() {
        let base = plan(&["--preset", "smoke"]).unwrap();
        let seeded = plan(&["--preset", "smoke", "--seed", "3"]).unwrap();
        assert_eq!(seeded.sets.last().unwrap(), "train.seed=3");
        assert_eq!(seeded.sets.len(), base.sets.len() + 1);
        assert_ne!(seeded, base, "a folder of one seed refuses another");
        let e = plan(&["--seed", "3", "--set", "train.seed=4"]).unwrap_err();
        assert!(e.to_string().contains("both set the seed"), "{e}");
    }

    #[test]
    fn the_task_runs_take_their_own_train_ratio_and_the_command_line_wins_for_all() {
        let ratio = |sets: &[String]| {
            Config::build("cpu", Algo::Dreamerv3, sets)
                .unwrap()
                .train
                .train_ratio
        };
        let quick = plan(&["--preset", "quick"]).unwrap();
        assert_eq!(ratio(&quick.sets), 32.0, "the exploration's");
        assert_eq!(
            ratio(&quick.task_run_sets()),
            64.0,
            "few-shot's and DreamerV3's"
        );
        let set = plan(&["--preset", "quick", "--set", "train.train_ratio=8.0"]).unwrap();
        assert_eq!(ratio(&set.sets), 8.0);
        assert_eq!(ratio(&set.task_run_sets()), 8.0);
        // Without task_sets the task runs take the plan's sets.
        let cpu = plan(&["--preset", "cpu"]).unwrap();
        assert!(cpu.task_sets.is_empty());
        assert_eq!(cpu.task_run_sets(), cpu.sets);
    }
}
