//! The training loop: vectorised interaction, replay, updates at a train ratio after a
//! prefill, periodic evaluation, metrics (JSONL and TensorBoard), atomic checkpoints every
//! N minutes and on a stop, and `resume` that continues where it stopped.
//!
//! Randomness is a function of the counters: torch is seeded from (seed, env step) before
//! acting and from (seed, update) before updating, replay sampling likewise, so a resumed
//! run draws what the uninterrupted one would have. Worlds restart with fresh episodes on
//! resume (their inner state is not part of a checkpoint).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indrive_world::control::{Controls, ACTION_DIM};
use indrive_world::env::{Action, Env, EnvError, Observation, Step};
use indrive_world::task::Task;
use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use crate::agent::{seed_of, task_index, Agent};
use crate::checkpoint::{
    checkpoint_path, load_actor_critic, load_vars, read_checkpoint, read_run_config,
    save_checkpoint,
};
use crate::config::{Config, WorldModelMode};
use crate::evaluate::{evaluate_side_by_side, EvalResult, Tally, EVAL_WORLDS};
use crate::replay::{Replay, Stored};
use crate::tb::EventWriter;
use crate::update::update;

/// What a run shows while it goes, and what it adds to its metrics rows: the command line
/// draws a progress bar and records the process's memory; the library itself draws
/// nothing and reads nothing of the system.
pub trait Progress: Send + Sync {
    /// A stage of `total` steps (or updates) begins, `done` of them done already.
    fn start(&self, _what: &str, _total: u64, _done: u64) {}
    fn advance(&self, _done: u64) {}
    /// A line of figures about the stage (its rate, its recent return).
    fn message(&self, _text: &str) {}
    fn finish(&self) {}
    /// Something the person running it should know (a part of a run that could not be
    /// kept, how a resume began).
    fn note(&self, _text: &str) {}
    /// Adds figures of its own to a metrics row before the row is written.
    fn annotate(&self, _row: &mut serde_json::Value) {}
}

impl std::fmt::Debug for dyn Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Progress")
    }
}

/// Shows nothing and adds nothing.
pub struct Silent;

impl Progress for Silent {}

impl Silent {
    pub fn shared() -> Arc<dyn Progress> {
        Arc::new(Silent)
    }
}

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub task: Task,
    /// Total environment steps to reach (a resumed run continues up to it).
    pub steps: u64,
    pub logdir: PathBuf,
    pub resume: bool,
    /// What the run shows as it goes (a progress bar) and adds to its metrics rows.
    pub progress: Arc<dyn Progress>,
    /// Phase 1: act with the exploration policy on the intrinsic reward; the task
    /// actor-critic (if configured) learns in imagination beside it.
    pub explore: bool,
    /// Adaptation: the exploration run (its --logdir) whose world model and task
    /// actor-critic this run starts from; `cfg.adapt` says what stays frozen and how many
    /// updates on that run's replay come before the first task step. Pass it on resume too.
    pub init: Option<PathBuf>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub env_steps: u64,
    pub updates: u64,
    pub resumed_from_step: u64,
    pub seconds: f64,
    pub recent_return: f64,
    pub eval: Option<EvalResult>,
    /// A stop (Ctrl-C, SIGTERM, SIGHUP) ended the run before `steps`; its checkpoint is
    /// written, and `--resume` continues it.
    pub stopped: bool,
    /// Seconds the final checkpoint took to write (the replay's unwritten steps included).
    pub checkpoint_seconds: f64,
    /// Decisions after the random prefill whose stored action was not the acting policy's
    /// own sample, over the whole run (resumes included): 0 unless something other than
    /// the policy acted.
    pub overridden_decisions: u64,
}

/// What a world is made for: training worlds may stall sooner
/// (`env.train_stall_seconds`); evaluations always keep the paper's episode ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorldUse {
    Training,
    Evaluation,
}

/// A factory of worlds: the learner knows the Env trait, not what is behind it.
pub type MakeEnv<'a> = dyn Fn(WorldUse) -> Result<Box<dyn Env + Send>> + Sync + 'a;

/// How many of the decisions in `policy` and `stored` (the same worlds' actions, laid out
/// world by world) were stored as other than the policy sampled them.
pub fn overridden(policy: &[f32], stored: &[f32]) -> u64 {
    let dim = ACTION_DIM as usize;
    policy
        .chunks(dim)
        .zip(stored.chunks(dim))
        .filter(|(p, s)| p != s)
        .count() as u64
        + (policy.len().abs_diff(stored.len()) / dim) as u64
}

/// The random actions of the prefill for `n` worlds, uniform in [-1, 1] (DreamerV3's
/// prefill): torch's draw, seeded by the step.
fn prefill_actions(n: usize, device: Device) -> Tensor {
    Tensor::rand([n as i64, ACTION_DIM], (Kind::Float, device)) * 2.0 - 1.0
}

/// Trains an agent with `cfg` on worlds from `make_env`, under `opts.logdir`.
pub fn train(
    cfg: &Config,
    make_env: &MakeEnv,
    opts: &TrainOptions,
    device: Device,
    stop: Arc<AtomicBool>,
) -> Result<Summary> {
    let t0 = Instant::now();
    let progress = opts.progress.as_ref();
    std::fs::create_dir_all(&opts.logdir)
        .with_context(|| format!("creating {}", opts.logdir.display()))?;
    let cfg_path = opts.logdir.join("config.toml");
    let path = checkpoint_path(&opts.logdir);
    let cfg = if opts.resume {
        read_run_config(&opts.logdir).context("--resume")?
    } else {
        if path.exists() {
            bail!(
                "{} holds a run already: pass --resume to continue it, or choose another --logdir",
                opts.logdir.display()
            );
        }
        indrive_world::atomic_write(&cfg_path, cfg.to_toml().as_bytes())?;
        indrive_world::atomic_write(&opts.logdir.join(TASK_FILE), opts.task.short().as_bytes())?;
        cfg.clone()
    };
    let tc = &cfg.train;
    let mut envs: Vec<Box<dyn Env + Send>> = (0..tc.envs)
        .map(|_| make_env(WorldUse::Training))
        .collect::<Result<_>>()?;
    let spec = envs[0].spec();
    let bev = &cfg.env.world.bev;
    if spec.size != bev.size || spec.frames != bev.frames {
        bail!(
            "the worlds give {}x{} views of {} frames, the configuration wants {}x{} of {}",
            spec.size,
            spec.size,
            spec.frames,
            bev.size,
            bev.size,
            bev.frames
        );
    }
    let image_len = spec.frames * spec.size * spec.size;
    // The initial weights from the run's seed, not from whatever drew from torch's
    // generator before (another run in the same process, a test beside this one).
    tch::manual_seed(seed_of(tc.seed, 0, 0));
    let mut agent = Agent::new(&cfg, spec.frames, spec.size, device);
    if opts.explore {
        agent = agent.with_explorer();
    }
    if opts.init.is_some() && cfg.adapt.world_model == WorldModelMode::Frozen {
        agent.freeze_world_model();
    }
    let replay_dir = opts.logdir.join("replay");
    let (mut env_steps, mut updates, mut episodes) = (0u64, 0u64, 0u64);
    let mut overridden_decisions = 0u64;
    // The agent goes on from a checkpoint, or starts afresh (a new run, or one stopped
    // before its first checkpoint).
    let from_checkpoint = opts.resume && path.exists();
    let mut replay = if opts.resume {
        // A run killed before it wrote a step has no replay folder yet: `load` makes it.
        let replay = Replay::load(tc.envs, tc.replay_capacity, image_len, replay_dir)?;
        for note in replay.dropped() {
            progress.note(note);
        }
        if from_checkpoint {
            let named = read_checkpoint(&path).context("--resume")?;
            agent.load_tensors(&named, &path.display().to_string())?;
            let c =
                Vec::<i64>::try_from(named.get("counters").context("checkpoint lacks counters")?)?;
            (env_steps, updates, episodes) = (c[0] as u64, c[1] as u64, c[2] as u64);
            overridden_decisions = c.get(3).copied().unwrap_or(0) as u64;
            restore_worlds(&mut envs, &named, &path, progress)?;
        } else {
            // Stopped before its first checkpoint (killed): the agent starts afresh from
            // the run's configuration, and the steps every world had taken count as taken,
            // so that the updates they are owed run first.
            let counts = replay.counts();
            let decisions = counts.iter().map(|c| c.0).min().unwrap_or(0);
            env_steps = decisions * tc.envs as u64;
            episodes = counts.iter().map(|c| c.1).sum();
            progress.note(&format!(
                "--resume: {} has no checkpoint; the agent starts afresh from its config.toml and keeps the replay's {} steps ({decisions} decisions of each of {} worlds counted)",
                opts.logdir.display(),
                replay.len(),
                tc.envs
            ));
        }
        replay
    } else {
        Replay::new(tc.envs, tc.replay_capacity, image_len, Some(replay_dir))?
    };
    let resumed_from = env_steps;
    let ti = task_index(opts.task);
    if let (Some(init), false) = (&opts.init, from_checkpoint) {
        adapt_offline(&mut agent, init, opts.task, opts.progress.as_ref(), &stop)?;
        save_checkpoint(&agent, [0, 0, 0, 0], &[], &replay, &opts.logdir)?;
    }
    if opts.resume {
        // Rows a stop left past the point the run goes on from would be written again.
        keep_rows_up_to(&opts.logdir.join("metrics.jsonl"), env_steps)?;
    }
    let mut metrics_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(opts.logdir.join("metrics.jsonl"))?;
    let mut tb = EventWriter::create(&opts.logdir.join("tb"))?;
    let n = envs.len();
    let mut obs: Vec<Observation> = envs
        .iter_mut()
        .enumerate()
        .map(|(i, e)| {
            // The schedule of weather and traffic counts the steps of all the worlds.
            e.set_clock(env_steps);
            e.reset(seed_of(tc.seed, 1, episodes + i as u64) as u64)
        })
        .collect();
    episodes += n as u64;
    for (i, o) in obs.iter().enumerate() {
        replay.add(i, Stored::first_of(o))?;
    }
    let mut first = vec![true; n];
    let mut state = agent.wm.initial(n as i64);
    let mut prev = Tensor::zeros([n as i64, ACTION_DIM], (Kind::Float, device));
    let mut running = vec![0.0f64; n];
    let mut recent: Vec<f64> = Vec::new();
    let mut last_metrics = BTreeMap::new();
    let mut last_eval = None;
    let mut last_ckpt = Instant::now();
    let per_update = (tc.batch * tc.seq) as f64;
    // Adapting, the few task steps are the policy's own and updates begin as soon as one
    // batch of data is there; from scratch, random actions fill the prefill.
    let controls = agent.controls();
    let (prefill, random_steps) = if opts.init.is_some() {
        ((tc.batch * tc.seq) as u64, 0)
    } else {
        let p = tc.prefill.max((tc.batch * tc.seq) as u64);
        (p, p)
    };
    progress.start("steps", opts.steps, env_steps);
    let mut next_eval = (env_steps / tc.eval_every.max(1) + 1) * tc.eval_every.max(1);
    let mut next_log = (env_steps / tc.log_every.max(1) + 1) * tc.log_every.max(1);
    let (mut log_steps, mut log_t) = (env_steps, Instant::now());
    let mut log_updates = updates;
    // The wall-clock since the last log row spent in updates and in evaluations: the rest
    // is acting, stepping the worlds and writing the replay.
    let (mut log_update_s, mut log_eval_s) = (0.0f64, 0.0f64);
    // The training steps since the last log row, counted as evaluations count theirs: how
    // the episodes ended and the red lights run, what the policy does wrong as it learns.
    let mut log_tally = Tally::default();
    while env_steps < opts.steps && !stop.load(Ordering::SeqCst) {
        tch::manual_seed(seed_of(tc.seed, 2, env_steps));
        // Every world's decisions so far: the counter of the action holds.
        let decision = env_steps / n as u64;
        let (s, mut a) = agent.act(&state, &prev, &obs, &first, false, decision);
        let sampled = (env_steps >= random_steps)
            .then(|| Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu)))
            .transpose()?;
        if env_steps < random_steps {
            // Drawn uniformly, then moved onto the policy's values when it is binned, so
            // the model learns from the actions the policy can take.
            a = agent.acting().snap(&prefill_actions(n, device));
        }
        let av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu))?;
        if let Some(p) = &sampled {
            overridden_decisions += overridden(p, &av);
        }
        let steps = step_worlds(&mut envs, &av, &obs, &controls);
        let mut next_first = vec![false; n];
        for (i, st) in steps.into_iter().enumerate() {
            let st = st?;
            let r = &st.rewards;
            running[i] += r.get(opts.task);
            log_tally.add(i, None, &st);
            let done = st.end.is_some();
            replay.add(
                i,
                Stored {
                    image: st.obs.bev.clone(),
                    vector: st.obs.vector,
                    action: [av[2 * i], av[2 * i + 1]],
                    rewards: [r.lf as f32, r.ca as f32, r.lfca as f32],
                    first: false,
                    last: done,
                    terminal: st.terminated,
                    infraction: st.end.is_some_and(|e| e.is_infraction()),
                },
            )?;
            obs[i] = st.obs;
            if done {
                recent.push(running[i]);
                if recent.len() > 20 {
                    recent.remove(0);
                }
                running[i] = 0.0;
                envs[i].set_clock(env_steps + n as u64);
                obs[i] = envs[i].reset(seed_of(tc.seed, 1, episodes) as u64);
                episodes += 1;
                let o = &obs[i];
                replay.add(i, Stored::first_of(o))?;
                next_first[i] = true;
            }
        }
        first = next_first;
        state = s;
        // The action that led to each world's observation; zero where a new episode began.
        let keep: Vec<f32> = first.iter().map(|&f| if f { 0.0 } else { 1.0 }).collect();
        prev = &a * Tensor::from_slice(&keep).to_device(device).unsqueeze(-1);
        env_steps += n as u64;
        progress.advance(env_steps);
        // Exploring, data come in chunks: updates run after each chunk's steps.
        let chunk = if opts.explore {
            cfg.explore.collect_chunk.max(1)
        } else {
            1
        };
        let chunk_done = chunk == 1 || env_steps % chunk < n as u64 || env_steps >= opts.steps;
        if env_steps >= prefill && chunk_done {
            let due = ((env_steps - prefill) as f64 * tc.train_ratio / per_update) as u64 + 1;
            // Ctrl-C is heard between updates too: a chunk's updates can take minutes. The
            // updates left over run after the first step of the resumed run.
            let clock = Instant::now();
            while updates < due && !stop.load(Ordering::SeqCst) {
                last_metrics = update(&mut agent, &replay, tc.seed, updates, ti)?;
                updates += 1;
            }
            log_update_s += clock.elapsed().as_secs_f64();
        }
        if env_steps >= next_eval && tc.eval_episodes > 0 {
            next_eval += tc.eval_every.max(1);
            let clock = Instant::now();
            let mut eval_envs = (0..tc.eval_episodes.min(EVAL_WORLDS))
                .map(|_| make_env(WorldUse::Evaluation))
                .collect::<Result<Vec<_>>>()?;
            let res = evaluate_side_by_side(
                &agent,
                &mut eval_envs,
                opts.task,
                tc.eval_episodes,
                seed_of(tc.seed, 3, env_steps) as u64,
                true,
                &mut |_, _| {},
            )?;
            tb.scalars(
                env_steps as i64,
                [
                    ("eval/success_rate", res.success_rate),
                    ("eval/infraction_rate", res.infraction_rate),
                    ("eval/return", res.mean_return),
                ],
            )?;
            writeln!(
                metrics_file,
                "{}",
                serde_json::json!({"env_steps": env_steps, "eval": res})
            )?;
            last_eval = Some(res);
            log_eval_s += clock.elapsed().as_secs_f64();
        }
        if env_steps >= next_log {
            next_log += tc.log_every.max(1);
            let dt = log_t.elapsed().as_secs_f64().max(1e-9);
            let fps = (env_steps - log_steps) as f64 / dt;
            let ups = (updates - log_updates) as f64 / dt;
            (log_steps, log_t, log_updates) = (env_steps, Instant::now(), updates);
            let ret = if recent.is_empty() {
                f64::NAN
            } else {
                recent.iter().sum::<f64>() / recent.len() as f64
            };
            let mut row = serde_json::json!({"env_steps": env_steps, "updates": updates, "episodes": episodes, "steps_per_s": fps, "updates_per_s": ups, "return": ret,
                "overridden_decisions": overridden_decisions,
                "time/update_share": log_update_s / dt, "time/eval_share": log_eval_s / dt,
                "time/other_share": 1.0 - (log_update_s + log_eval_s) / dt});
            (log_update_s, log_eval_s) = (0.0, 0.0);
            progress.annotate(&mut row);
            for (k, v) in &last_metrics {
                row[k] = (*v).into();
            }
            let tally = std::mem::take(&mut log_tally);
            for (k, v) in tally.end_causes {
                row[format!("train/end/{k}")] = v.into();
            }
            row["train/red_lights_run"] = tally.red_lights_run.into();
            // What the worlds report (coverage of the town), averaged over the worlds.
            let mut stats: BTreeMap<&str, f64> = BTreeMap::new();
            for e in &envs {
                for (k, v) in e.stats() {
                    *stats.entry(k).or_default() += v / n as f64;
                }
            }
            for (k, v) in &stats {
                row[*k] = (*v).into();
            }
            last_metrics.extend(stats.iter().map(|(k, v)| (k.to_string(), *v)));
            writeln!(metrics_file, "{row}")?;
            let mut scal: Vec<(&str, f64)> = vec![
                ("train/return", ret),
                ("train/steps_per_s", fps),
                ("train/updates_per_s", ups),
            ];
            scal.extend(last_metrics.iter().map(|(k, v)| (k.as_str(), *v)));
            tb.scalars(env_steps as i64, scal)?;
            progress.message(&format!("{ups:.2} upd/s, return {ret:.1}"));
        }
        if last_ckpt.elapsed().as_secs_f64() > tc.checkpoint_minutes * 60.0 {
            save_checkpoint(
                &agent,
                [
                    env_steps as i64,
                    updates as i64,
                    episodes as i64,
                    overridden_decisions as i64,
                ],
                &memories(&envs),
                &replay,
                &opts.logdir,
            )?;
            last_ckpt = Instant::now();
        }
    }
    let clock = Instant::now();
    save_checkpoint(
        &agent,
        [
            env_steps as i64,
            updates as i64,
            episodes as i64,
            overridden_decisions as i64,
        ],
        &memories(&envs),
        &replay,
        &opts.logdir,
    )?;
    let checkpoint_seconds = clock.elapsed().as_secs_f64();
    progress.finish();
    let recent_return = if recent.is_empty() {
        f64::NAN
    } else {
        recent.iter().sum::<f64>() / recent.len() as f64
    };
    Ok(Summary {
        env_steps,
        updates,
        resumed_from_step: resumed_from,
        seconds: t0.elapsed().as_secs_f64(),
        recent_return,
        eval: last_eval,
        stopped: env_steps < opts.steps,
        checkpoint_seconds,
        overridden_decisions,
    })
}

/// Steps every world, side by side, by its decision in `values` (the policy's values,
/// laid out world by world), which `controls` turns into the world's action with the
/// world's last observation.
pub fn step_worlds(
    envs: &mut [Box<dyn Env + Send>],
    values: &[f32],
    obs: &[Observation],
    controls: &Controls,
) -> Vec<Result<Step, EnvError>> {
    let actions: Vec<Action> = values
        .chunks(ACTION_DIM as usize)
        .zip(obs)
        .map(|(a, o)| controls.action(a, &o.vector))
        .collect();
    envs.par_iter_mut()
        .zip(&actions)
        .map(|(e, act)| e.step(act))
        .collect()
}

/// What each world keeps over a run (`Env::memory`), for a checkpoint.
fn memories(envs: &[Box<dyn Env + Send>]) -> Vec<Vec<u8>> {
    envs.iter().map(|e| e.memory()).collect()
}

/// Gives each world back what the checkpoint at `path` kept of it. A checkpoint written
/// before worlds kept anything leaves them as new, and says so.
fn restore_worlds(
    envs: &mut [Box<dyn Env + Send>],
    named: &std::collections::HashMap<String, Tensor>,
    path: &Path,
    progress: &dyn Progress,
) -> Result<()> {
    for (i, e) in envs.iter_mut().enumerate() {
        match named.get(&format!("world/{i}")) {
            Some(t) => {
                let bytes = Vec::<u8>::try_from(t)
                    .with_context(|| format!("{}: world/{i} is not bytes", path.display()))?;
                e.restore_memory(&bytes)
                    .map_err(|m| anyhow::anyhow!("{}: world/{i}: {m}", path.display()))?;
            }
            None if !e.memory().is_empty() => {
                progress.note(&format!(
                    "{} keeps nothing of world {i}: its coverage counts from here",
                    path.display()
                ));
            }
            None => {}
        }
    }
    Ok(())
}

/// Keeps the rows of a metrics file up to `env_steps` (the point a resumed run goes on
/// from), dropping later ones and a line a stop cut short; rewritten atomically.
fn keep_rows_up_to(path: &Path, env_steps: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v["env_steps"].as_u64())
                .is_some_and(|s| s <= env_steps)
        })
        .collect();
    if kept.len() == text.lines().count() {
        return Ok(());
    }
    let mut out = kept.join("\n");
    if !out.is_empty() {
        out.push('\n');
    }
    indrive_world::atomic_write(path, out.as_bytes())?;
    Ok(())
}

/// The file in a run's folder naming the task its task actor-critic learns (`lf`, `ca`,
/// `lfca`).
pub const TASK_FILE: &str = "task";

/// The task a run's task actor-critic learnt, where its folder says (runs written before
/// the file existed say nothing).
fn run_task(dir: &Path) -> Option<Task> {
    let text = std::fs::read_to_string(dir.join(TASK_FILE)).ok()?;
    Task::parse(text.trim())
}

/// The start of adaptation: the world model of the exploration run in `init`, and its task
/// actor-critic where it trained one in imagination for this task (Plan2Explore's
/// zero-shot policy; otherwise the task actor-critic starts afresh), then
/// `cfg.adapt.offline_updates` updates on that run's replay with its logged rewards of the
/// task: the reward head learns the task, the actor-critic learns it in imagination.
fn adapt_offline(
    agent: &mut Agent,
    init: &Path,
    task: Task,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<()> {
    let ck = checkpoint_path(init);
    let named = read_checkpoint(&ck)?;
    let origin = ck.display().to_string();
    load_vars(&named, &origin, "wm", &agent.wm.vs)?;
    let src = read_run_config(init)?;
    if src.explore.task_actor_critic && run_task(init) == Some(task) {
        load_actor_critic(&named, &origin, "", &mut agent.ac)?;
        progress.note(&format!(
            "the task actor-critic goes on from the one {} trained in imagination",
            init.display()
        ));
    }
    let n = agent.cfg.adapt.offline_updates;
    if n == 0 {
        return Ok(());
    }
    let image_len = (agent.frames * agent.size * agent.size) as usize;
    let replay = Replay::load(
        src.train.envs,
        src.train.replay_capacity,
        image_len,
        init.join("replay"),
    )
    .with_context(|| format!("reading the replay of {}", init.display()))?
    .read_only();
    progress.start("updates in imagination on the exploration data", n, 0);
    let seed = agent.cfg.train.seed;
    for k in 0..n {
        if stop.load(Ordering::SeqCst) {
            bail!("stopped during the offline updates (they start again on the next run)");
        }
        // Counters apart from the online updates' so the two never draw the same batch.
        update(agent, &replay, seed, k | 1 << 62, task_index(task))?;
        progress.advance(k + 1);
    }
    progress.finish();
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_decision_counts_as_overridden_where_any_of_its_values_differs() {
        // Three worlds' two-dimensional actions: the second world's steer was replaced.
        let policy = [0.1f32, 0.5, -0.4, 1.0, 0.0, -1.0];
        let stored = [0.1f32, 0.5, 0.57, 1.0, 0.0, -1.0];
        assert_eq!(super::overridden(&policy, &policy), 0);
        assert_eq!(super::overridden(&policy, &stored), 1);
        assert_eq!(super::overridden(&policy, &[0.0; 6]), 3);
    }

    use super::*;

    #[test]
    fn a_resumed_run_keeps_its_metrics_rows_up_to_where_it_goes_on() {
        let dir = std::env::temp_dir().join(format!("indrive-rows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.jsonl");
        let rows =
            "{\"env_steps\": 100, \"x\": 1}\n{\"env_steps\": 200}\n{\"env_steps\": 300}\n{\"env_st";
        std::fs::write(&path, rows).unwrap();
        keep_rows_up_to(&path, 200).unwrap();
        let back = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            back,
            "{\"env_steps\": 100, \"x\": 1}\n{\"env_steps\": 200}\n"
        );
        // Nothing past the point: the file is left as it is.
        keep_rows_up_to(&path, 200).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), back);
        keep_rows_up_to(&dir.join("absent.jsonl"), 5).unwrap();
        std::fs::remove_dir_all(&dir).ok();
    }
}
