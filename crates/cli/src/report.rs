//! The experiment's report: DIR/report.md with the hyperparameters (like the paper's
//! Table I), success and infraction rates per task, model and town (like Table II), the
//! exploration coverage, reward curves as PNG (like Fig. 2), and CSV files of every number.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use indrive_world::task::Task;
use plotters::prelude::*;

use crate::experiment_plan::{task_runs, Plan, Row, SuccessDrive, MODELS};
use indrive_agent::checkpoint::read_run_config as read_config;

/// DejaVu Sans Mono (Bitstream Vera licence, assets/LICENSE_DEJAVU): the curves carry their
/// own font, since a fresh machine may have none installed.
const FONT: &[u8] = include_bytes!("../assets/DejaVuSansMono.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid font; a failure would only lose the labels.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Every evaluation row under DIR/results, in the report's order.
pub fn read_rows(dir: &Path) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    let rdir = dir.join("results");
    if !rdir.exists() {
        return Ok(rows);
    }
    for e in std::fs::read_dir(&rdir)? {
        let p = e?.path();
        if p.extension().is_some_and(|x| x == "json") {
            let text =
                std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
            let mut row: Row = serde_json::from_str(&text)
                .with_context(|| format!("{}: not a result row", p.display()))?;
            let ends = dir.join("ends").join(format!("{}.csv", row.id));
            if ends.exists() {
                row.success = success_drive(&ends)?;
            }
            rows.push(row);
        }
    }
    let order = |r: &Row| {
        let t = Task::ALL.iter().position(|t| t.short() == r.task);
        let m = MODELS.iter().position(|(k, _)| *k == r.model);
        (t, m, r.town != "seen")
    };
    rows.sort_by_key(order);
    Ok(rows)
}

/// How the successful episodes of an episode-ends CSV (as `indrive eval --ends` writes
/// it) drove, from its `end`, `metres` and `seconds` columns. None where none succeeded.
pub fn success_drive(path: &Path) -> Result<Option<SuccessDrive>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| anyhow!("{}: no `{name}` column in its header", path.display()))
    };
    let (end, metres, seconds) = (column("end")?, column("metres")?, column("seconds")?);
    let (mut m_sum, mut s_sum, mut n) = (0.0, 0.0, 0u64);
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.get(end) != Some(&"success") {
            continue;
        }
        let number = |col: usize, what: &str| -> Result<f64> {
            fields
                .get(col)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| anyhow!("{} line {}: no number of {what}", path.display(), i + 2))
        };
        m_sum += number(metres, "metres")?;
        s_sum += number(seconds, "seconds")?;
        n += 1;
    }
    Ok((n > 0).then(|| SuccessDrive {
        metres: m_sum / n as f64,
        speed_m_s: if s_sum > 0.0 { m_sum / s_sum } else { 0.0 },
    }))
}

/// (env steps, value) of `key` in each line of a run's metrics.jsonl that has it.
pub fn series(metrics: &Path, key: &str) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(metrics).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| Some((v["env_steps"].as_f64()?, v[key].as_f64()?)))
        .collect()
}

/// Line colours that stay apart on white (matplotlib's first four).
const COLOURS: [RGBColor; 4] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
];

/// A line chart of named series, written as PNG.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    register_font();
    let pts = series.iter().flat_map(|(_, s)| s.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 1.0f64, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if y0 > y1 {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    let err = |e: &dyn std::fmt::Debug| anyhow!("drawing {}: {e:?}", path.display());
    let root = BitMapBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(14)
        .margin_right(40)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| err(&e))?;
    for (k, (name, s)) in series.iter().enumerate() {
        let color = COLOURS[k % COLOURS.len()].to_rgba();
        chart
            .draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        // Markers too: a run logged once is a single point, which a line would not show.
        chart
            .draw_series(s.iter().map(|&p| Circle::new(p, 3, color.filled())))
            .map_err(|e| err(&e))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// "car ahead 3, parked car 1": what the collisions of a row were with.
fn by_collider(collisions: &std::collections::BTreeMap<String, u64>) -> String {
    collisions
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A row's metres per successful episode, or "-" where none succeeded.
fn success_cell(r: &Row) -> String {
    r.success.map_or("-".into(), |d| format!("{:.0}", d.metres))
}

/// A row's speed over its successful episodes (m/s), or "-" where none succeeded.
fn success_speed_cell(r: &Row) -> String {
    r.success
        .map_or("-".into(), |d| format!("{:.1}", d.speed_m_s))
}

/// Table I's train ratio: the exploration's, and where `task_sets` changes it, the task
/// runs' beside it.
fn train_ratios(plan: &Plan, explore: f64) -> Result<String> {
    let task = indrive_agent::config::Config::build(
        &plan.agent_preset,
        indrive_agent::config::Algo::Dreamerv3,
        &plan.task_run_sets(),
    )?
    .train
    .train_ratio;
    Ok(if task == explore {
        explore.to_string()
    } else {
        format!("{explore} (exploration) / {task} (task runs)")
    })
}

fn pct(x: f64) -> String {
    format!("{x:.1}")
}

/// Writes report.md, results.csv, curves.csv, coverage.csv and the PNGs under `dir`.
pub fn write(dir: &Path, plan: &Plan, tasks: &[Task]) -> Result<PathBuf> {
    let rows = read_rows(dir)?;
    let mut md = String::new();
    let xdir = dir.join("explore");
    let xcfg = read_config(&xdir)?;
    writeln!(md, "# InDRiVE experiment: `{}` preset\n", plan.name)?;
    writeln!(
        md,
        "Seen town (training): `{}`; unseen town (evaluation only; settings are chosen in \
         `town-seen` and `town-val`): `{}`. Exploration: {} env \
         steps without task reward; few-shot adaptation: {} task steps after {} updates in \
         imagination on the exploration data; DreamerV3 and DreamerV2 from scratch: {} task \
         steps (the same total). Every agent is evaluated greedily on the same {} episodes \
         per town.\n",
        plan.seen,
        plan.unseen,
        plan.explore_steps,
        plan.finetune_steps,
        plan.offline_updates,
        plan.scratch_steps(),
        plan.eval_episodes
    )?;

    // Table I.
    let m = &xcfg.model;
    let ac = &xcfg.actor_critic;
    let o = &xcfg.optim;
    let tc = &xcfg.train;
    let x = &xcfg.explore;
    writeln!(md, "## Table I: hyperparameters\n")?;
    writeln!(md, "| parameter | value |\n|---|---|")?;
    let table: Vec<(&str, String)> = vec![
        ("agent preset", plan.agent_preset.clone()),
        (
            "observation",
            format!(
                "{0} x {0} bird's-eye view at {3} m per pixel ({2} m across), {1} frame(s), 11 \
                 classes; a vector of {4}: {5}",
                xcfg.env.world.bev.size,
                xcfg.env.world.bev.frames,
                xcfg.env.world.bev.size as f64 * xcfg.env.world.bev.res,
                xcfg.env.world.bev.res,
                indrive_world::env::VECTOR,
                indrive_world::env::slot::NAMES.join(", ")
            ),
        ),
        ("traffic density", xcfg.env.world.density.name().to_string()),
        (
            "episode length (steps of 0.1 s)",
            xcfg.env.world.episode_steps.to_string(),
        ),
        (
            "weather / traffic redrawn every (steps)",
            xcfg.env.world.schedule_every.to_string(),
        ),
        ("RSSM deterministic size", m.deter.to_string()),
        (
            "RSSM stochastic (groups x classes)",
            format!("{} x {}", m.stoch, m.classes),
        ),
        ("MLP units x layers", format!("{} x {}", m.units, m.layers)),
        ("CNN depth", m.cnn_depth.to_string()),
        (
            "batch size x sequence length",
            format!("{} x {}", tc.batch, tc.seq),
        ),
        ("train ratio", train_ratios(plan, tc.train_ratio)?),
        ("prefill (random steps)", tc.prefill.to_string()),
        ("imagination horizon", ac.horizon.to_string()),
        (
            "discount gamma / lambda",
            format!("{} / {}", ac.gamma, ac.lambda),
        ),
        ("entropy scale", ac.entropy.to_string()),
        (
            "learning rate: world model / actor / critic",
            format!("{:e} / {:e} / {:e}", o.model_lr, o.actor_lr, o.critic_lr),
        ),
        ("intrinsic signal", x.signal.name().to_string()),
        ("ensemble members K", x.ensemble.members.to_string()),
        ("intrinsic reward scale", x.ensemble.scale.to_string()),
        ("extrinsic weight alpha (exploration)", x.alpha.to_string()),
        (
            "steering penalty / threshold delta",
            format!("{} / {}", x.steer_penalty, x.steer_delta),
        ),
        (
            "data collected per round (steps)",
            x.collect_chunk.to_string(),
        ),
        (
            "world model during adaptation",
            format!("{:?}", xcfg.adapt.world_model).to_lowercase(),
        ),
        ("exploration steps", plan.explore_steps.to_string()),
        ("few-shot task steps", plan.finetune_steps.to_string()),
        ("from-scratch task steps", plan.scratch_steps().to_string()),
    ];
    for (k, v) in table {
        writeln!(md, "| {k} | {v} |")?;
    }
    writeln!(
        md,
        "\nWhat phase 1 learns from: after the {} random steps of the prefill, every action is \
         the exploration policy's own sample (the `overridden` column of Table II counts any \
         other). The exploration actor is paid the intrinsic reward, in units of its mean \
         over each update's imagined steps, and the steering penalty only (alpha = {}); its \
         returns go on past an imagined end at a typical state's value, as a new episode \
         follows (non-episodic, as RND's intrinsic returns). The \
         world model's reward head learns the first task's ({}) logged reward during \
         exploration, as in Plan2Explore, and a task actor-critic learns that task in \
         imagination beside the exploration policy, which never sees that reward. Zero-shot \
         in imagination and few-shot adaptation on that task go on from it; on the other \
         tasks they start from a new actor-critic, after updates on the logged rewards.",
        tc.prefill,
        x.alpha,
        plan.tasks.first().map(String::as_str).unwrap_or("lf")
    )?;

    let first = tasks.first().copied().unwrap_or(Task::LaneFollowing);
    let mut run_cfgs = vec![("explore".to_string(), xcfg.clone())];
    for (run, _) in task_runs(first) {
        if dir.join(&run).join("config.toml").exists() {
            let cfg = read_config(&dir.join(&run))?;
            run_cfgs.push((run, cfg));
        }
    }
    let runs: Vec<(&str, &_)> = run_cfgs.iter().map(|(r, c)| (r.as_str(), c)).collect();
    writeln!(
        md,
        "\nEvery setting in which a run differs from DreamerV3's defaults, as the run's \
         `config.toml` in this folder holds it (exploration, InDRiVE's adaptation and the runs \
         from scratch on {}; those of the other tasks differ only in the task):\n\n{}",
        first.short(),
        crate::settings_table::settings_table(&runs)
    )?;

    // Table II.
    writeln!(md, "\n## Table II: success and infraction rates\n")?;
    writeln!(
        md,
        "SR: episodes that reach their step budget with no infraction (%); IR: episodes ended by \
         a collision, wrong-way driving or leaving the road (%); stalls end an episode too and \
         count in neither. Return: mean episode return under the task's reward; m driven: mean \
         distance per episode; m per success and m/s per success: mean distance of the \
         successful episodes and their speed (a success that creeps drives little, slowly). Overridden: decisions after the random prefill, in the training \
         runs behind the agent, whose action was not its policy's own sample.\n"
    )?;
    for &task in tasks {
        writeln!(md, "### {}\n", task_title(task))?;
        writeln!(
            md,
            "| model | exploration steps | task steps | eval episodes | SR seen | IR seen | return seen | m driven seen | m per success seen | m/s per success seen | SR unseen | IR unseen | return unseen | m driven unseen | m per success unseen | m/s per success unseen | overridden | end causes (seen; unseen) |"
        )?;
        writeln!(
            md,
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        )?;
        for (key, name) in MODELS {
            let get = |town: &str| {
                rows.iter()
                    .find(|r| r.model == key && r.task == task.short() && r.town == town)
            };
            let (s, u) = (get("seen"), get("unseen"));
            let Some(any) = s.or(u) else { continue };
            let cell = |r: Option<&Row>, f: fn(&Row) -> String| r.map_or("-".into(), f);
            let causes = |r: &Row| {
                r.end_causes
                    .iter()
                    .map(|(k, v)| match k.as_str() {
                        "collision" if !r.collisions.is_empty() => {
                            format!("{k} {v} ({})", by_collider(&r.collisions))
                        }
                        _ => format!("{k} {v}"),
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            writeln!(
                md,
                "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {}; {} |",
                any.explore_steps,
                any.task_steps,
                any.eval_episodes,
                cell(s, |r| pct(r.success_rate)),
                cell(s, |r| pct(r.infraction_rate)),
                cell(s, |r| format!("{:.1}", r.mean_return)),
                cell(s, |r| format!("{:.0}", r.mean_distance_m)),
                cell(s, success_cell),
                cell(s, success_speed_cell),
                cell(u, |r| pct(r.success_rate)),
                cell(u, |r| pct(r.infraction_rate)),
                cell(u, |r| format!("{:.1}", r.mean_return)),
                cell(u, |r| format!("{:.0}", r.mean_distance_m)),
                cell(u, success_cell),
                cell(u, success_speed_cell),
                any.overridden_decisions,
                cell(s, causes),
                cell(u, causes),
            )?;
        }
        writeln!(md)?;
    }

    // Coverage.
    writeln!(md, "## Exploration coverage of the seen town\n")?;
    let cov_path = xdir.join("coverage.json");
    let cov: serde_json::Value = std::fs::read_to_string(&cov_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    let share =
        |v: &serde_json::Value| v["coverage/lane_share"].as_f64().unwrap_or(f64::NAN) * 100.0;
    let turns = |v: &serde_json::Value| v["coverage/junction_turns"].as_f64().unwrap_or(f64::NAN);
    writeln!(
        md,
        "Both drivers are measured alike: in {} worlds side by side, each taking its share of \
         the steps, the figures averaged over the worlds. A 5 m stretch of lane counts once a \
         car drove into it within an episode; where an episode puts a car down does not count, \
         so a driver that crashes and respawns covers only what it drove.\n",
        xcfg.train.envs
    )?;
    writeln!(
        md,
        "| driver | steps | lane length driven per world (%) | distinct junction turns per world |\n|---|---|---|---|"
    )?;
    writeln!(
        md,
        "| curiosity ({}) | {} | {:.1} | {:.0} |",
        xcfg.explore.signal.name(),
        plan.explore_steps,
        share(&cov["explore"]),
        turns(&cov["explore"])
    )?;
    writeln!(
        md,
        "| random actions | {} | {:.1} | {:.0} |\n",
        plan.explore_steps,
        share(&cov["random"]),
        turns(&cov["random"])
    )?;
    let explored = series(&xdir.join("metrics.jsonl"), "coverage/lane_share");
    let random: Vec<(f64, f64)> = cov["random_curve"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| {
                    Some((
                        p["env_steps"].as_f64()?,
                        p["stats"]["coverage/lane_share"].as_f64()?,
                    ))
                })
                .collect()
        })
        .unwrap_or_default();
    let pct_of = |s: &[(f64, f64)]| s.iter().map(|&(x, y)| (x, y * 100.0)).collect::<Vec<_>>();
    let cov_series = vec![
        (
            format!("curiosity ({})", xcfg.explore.signal.name()),
            pct_of(&explored),
        ),
        ("random actions".to_string(), pct_of(&random)),
    ];
    line_plot(
        &dir.join("coverage.png"),
        "Coverage of the seen town during exploration",
        "env steps",
        "lane length driven (%)",
        &cov_series,
    )?;
    writeln!(md, "![coverage](coverage.png)\n")?;
    let mut csv = String::from("driver,env_steps,lane_share\n");
    for (name, s) in &cov_series {
        for (x, y) in s {
            writeln!(csv, "{name},{x},{}", y / 100.0)?;
        }
    }
    indrive_world::atomic_write(&dir.join("coverage.csv"), csv.as_bytes())?;

    // Curves (Fig. 2).
    writeln!(md, "## Reward curves during task training\n")?;
    writeln!(
        md,
        "Mean return of the last 20 training episodes against task env steps. InDRiVE's curve \
         starts after {} exploration steps without task reward.\n",
        plan.explore_steps
    )?;
    let mut curves = String::from("run,task,env_steps,return\n");
    for &task in tasks {
        let t = task.short();
        let mut s = Vec::new();
        for (run, name) in &task_runs(task) {
            let pts = series(&dir.join(run).join("metrics.jsonl"), "return");
            // A baseline the plan does not train has no curve.
            if pts.is_empty() && !dir.join(run).exists() {
                continue;
            }
            for (x, y) in &pts {
                writeln!(curves, "{run},{t},{x},{y}")?;
            }
            s.push((name.to_string(), pts));
        }
        let png = format!("curves-{t}.png");
        line_plot(
            &dir.join(&png),
            &format!("{}: training return", task_title(task)),
            "task env steps",
            "episode return",
            &s,
        )?;
        writeln!(md, "![{t}]({png})\n")?;
    }
    indrive_world::atomic_write(&dir.join("curves.csv"), curves.as_bytes())?;
    crate::success_curves::write_section(dir, tasks, plan.explore_steps, &mut md)?;

    // Every number as CSV.
    let mut csv = String::from(
        "model,task,town,map,explore_steps,task_steps,eval_episodes,success_rate,infraction_rate,mean_return,mean_distance_m,overridden_decisions,end_causes,success_distance_m,success_speed_m_s\n",
    );
    for r in &rows {
        let causes: Vec<String> = r
            .end_causes
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.model,
            r.task,
            r.town,
            r.map,
            r.explore_steps,
            r.task_steps,
            r.eval_episodes,
            r.success_rate,
            r.infraction_rate,
            r.mean_return,
            r.mean_distance_m,
            r.overridden_decisions,
            causes.join(";"),
            r.success.map_or(String::new(), |d| d.metres.to_string()),
            r.success.map_or(String::new(), |d| d.speed_m_s.to_string()),
        )?;
    }
    indrive_world::atomic_write(&dir.join("results.csv"), csv.as_bytes())?;

    // Videos and time.
    let vdir = dir.join("videos");
    let mut gifs: Vec<String> = std::fs::read_dir(&vdir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".gif"))
                .collect()
        })
        .unwrap_or_default();
    gifs.sort();
    if !gifs.is_empty() {
        writeln!(md, "## Videos\n")?;
        writeln!(
            md,
            "First evaluation episode in the seen town (`*-dream.gif`: the world model's \
             open-loop prediction, right, beside what happened, left).\n"
        )?;
        for g in &gifs {
            writeln!(md, "- [{g}](videos/{g})")?;
        }
        writeln!(md)?;
    }
    let timing: BTreeMap<String, f64> = std::fs::read_to_string(dir.join("timing.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    writeln!(md, "## Wall-clock\n\n| stage | minutes |\n|---|---|")?;
    for (k, v) in &timing {
        writeln!(md, "| {k} | {:.1} |", v / 60.0)?;
    }
    writeln!(
        md,
        "| total | {:.1} |\n\nFiles: `results.csv` (every evaluation), `curves.csv`, \
         `coverage.csv`; each run's `metrics.jsonl` and TensorBoard events are in its folder.",
        timing.values().sum::<f64>() / 60.0
    )?;
    let path = dir.join("report.md");
    indrive_world::atomic_write(&path, md.as_bytes())?;
    Ok(path)
}

fn task_title(t: Task) -> &'static str {
    match t {
        Task::LaneFollowing => "Lane following (LF)",
        Task::CollisionAvoidance => "Collision avoidance (CA)",
        Task::Both => "Lane following and collision avoidance (LF+CA)",
    }
}

#[cfg(test)]
mod tests {
    use super::{by_collider, success_drive, train_ratios, SuccessDrive};
    use std::collections::BTreeMap;

    #[test]
    fn collisions_read_by_what_was_hit() {
        let c = BTreeMap::from([("parked car".to_string(), 1), ("car ahead".to_string(), 3)]);
        assert_eq!(by_collider(&c), "car ahead 3, parked car 1");
    }

    #[test]
    fn metres_and_speed_per_success_count_the_successful_episodes_only() {
        let dir = std::env::temp_dir().join(format!("indrive-ends-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        // The columns in another order than `eval --ends` writes them: found by name.
        // Successes of 120.5 m in 100 s and 79.5 m in 50 s: 100 m each on average, and
        // 200 m in 150 s together; the collision's 400 m in 20 s count in neither.
        let ok = file(
            "ok.csv",
            "metres,episode,end,seconds\n120.5,0,success,100\n400,1,collision,20\n79.5,2,success,50\n",
        );
        let d = success_drive(&ok).unwrap().unwrap();
        assert_eq!(d.metres, 100.0);
        assert!((d.speed_m_s - 200.0 / 150.0).abs() < 1e-12, "{d:?}");
        let none = file("none.csv", "episode,end,metres,seconds\n0,off_road,12,3\n");
        assert_eq!(success_drive(&none).unwrap(), None::<SuccessDrive>);
        let bad = file(
            "bad.csv",
            "episode,end,metres,seconds\n0,success,12,100\n1,success,far,100\n",
        );
        let e = success_drive(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.csv line 3") && e.contains("metres"), "{e}");
        let slow = file(
            "slow.csv",
            "episode,end,metres,seconds\n0,success,12,long\n",
        );
        let e = success_drive(&slow).unwrap_err().to_string();
        assert!(
            e.contains("slow.csv line 2") && e.contains("seconds"),
            "{e}"
        );
        let no_column = file("cols.csv", "episode,end,metres\n0,success,3\n");
        let e = success_drive(&no_column).unwrap_err().to_string();
        assert!(
            e.contains("cols.csv") && e.contains("no `seconds` column"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn table_one_gives_the_task_runs_train_ratio_where_it_differs() {
        let mut plan = crate::experiment_plan::plan_of("quick").unwrap();
        assert_eq!(
            train_ratios(&plan, 32.0).unwrap(),
            "32 (exploration) / 64 (task runs)"
        );
        plan.task_sets.clear();
        assert_eq!(train_ratios(&plan, 32.0).unwrap(), "32");
    }
}
