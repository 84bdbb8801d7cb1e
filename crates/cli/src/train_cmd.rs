//! `indrive train`, `indrive eval`: the learner from the command line.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use indrive_agent::agent::Agent;
use indrive_agent::checkpoint::read_checkpoint;
use indrive_agent::config::{native_bf16, Algo, Config, Precision};
use indrive_agent::evaluate::{evaluate_side_by_side, EpisodeEnd, EvalResult, EVAL_WORLDS};
use indrive_agent::train::{train, Summary, TrainOptions, WorldUse};
use indrive_world::env::{DrivingEnv, Env, Town, WorldConfig};
use indrive_world::repeat::ActionRepeat;
use indrive_world::task::Task;
use indrive_world::video::GifRecorder;

use crate::map_cmd::{json_line, load_map};

#[derive(Clone, Copy, ValueEnum)]
pub enum AlgoArg {
    Dreamerv3,
    Dreamerv2,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum DeviceArg {
    /// CUDA when a GPU is there, else the CPU
    Auto,
    Cpu,
    Cuda,
}

impl DeviceArg {
    pub fn device(self) -> Result<tch::Device> {
        Ok(match self {
            DeviceArg::Auto => {
                // Without libtorch's CUDA library there is no GPU to find: the CPU then.
                let _ = crate::cuda::load_cuda();
                tch::Device::cuda_if_available()
            }
            DeviceArg::Cpu => tch::Device::Cpu,
            DeviceArg::Cuda => {
                if let Err(e) = crate::cuda::load_cuda() {
                    bail!("--device cuda: libtorch's CUDA library did not load: {e}");
                }
                if !tch::Cuda::is_available() {
                    bail!("--device cuda: no CUDA device is available");
                }
                tch::Device::Cuda(0)
            }
        })
    }
}

/// The flags every command that trains shares: overrides of its configuration, the
/// device, and how it reports.
#[derive(Args)]
pub struct RunFlags {
    /// Override a configuration key: --set model.deter=512 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    #[arg(long, value_enum, default_value = "auto")]
    pub device: DeviceArg,
    /// Print the figures as one JSON object on the last line, and no progress bar
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct TrainArgs {
    #[arg(long, value_enum, default_value = "dreamerv3")]
    algo: AlgoArg,
    /// lf (lane following), ca (collision avoidance) or lfca (both)
    #[arg(long, default_value = "lf")]
    task: String,
    /// An .xodr file or a built-in town
    #[arg(long, default_value = "town-seen")]
    map: String,
    /// tiny, cpu or paper
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// Environment steps to reach in total
    #[arg(long)]
    steps: u64,
    #[arg(long)]
    logdir: PathBuf,
    /// Continue the run in --logdir (its saved configuration is used)
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    run: RunFlags,
}

#[derive(Args)]
pub struct EvalArgs {
    /// A --logdir of `indrive train`
    #[arg(long)]
    from: PathBuf,
    #[arg(long, default_value = "lf")]
    task: String,
    #[arg(long, default_value = "town-seen")]
    map: String,
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write an episode as an animated GIF (the first unless --video-episode says)
    #[arg(long)]
    video: Option<PathBuf>,
    /// Which episode --video writes, counted from 0 as --ends numbers its rows (with the
    /// same --episodes and --seed it is the episode of that row, step for step)
    #[arg(long, default_value_t = 0)]
    video_episode: u64,
    /// Write the model's open-loop predictions beside what really happened as a GIF
    /// (10 observed steps, then up to 90 imagined)
    #[arg(long)]
    dream: Option<PathBuf>,
    /// Write a Markdown table of what the model believes each acceleration does: from the
    /// states of 20 greedy episodes (one every 10 decisions, and apart every one closing in
    /// on the car ahead or before a bend), the imagination horizon with each value held, the model's speed,
    /// return and chance of going on beside the car's physics and what really happened;
    /// then the same for each steer value, with the policy's steer and the model's best
    #[arg(long)]
    probe: Option<PathBuf>,
    /// Write one CSV row per episode: how it ended, after how many metres and seconds,
    /// where (road, lane, s, offset and heading against the lane), at what speed, and the
    /// lane's turn there with the car's side of the bend
    #[arg(long)]
    ends: Option<PathBuf>,
    /// task: the task actor-critic; explore: the frozen exploration policy of an
    /// `indrive explore` run (zero-shot in the first sense)
    #[arg(long, value_enum, default_value = "task")]
    policy: Policy,
    /// Act by samples of the policy, as it acts in training, instead of its most likely
    /// action (a binned policy's greedy action can differ from all it samples: a steer
    /// that alternates left and right when sampled holds its likelier side when greedy)
    #[arg(long)]
    sample: bool,
    #[arg(long, value_enum, default_value = "auto")]
    device: DeviceArg,
    #[arg(long)]
    json: bool,
}

/// Which policy of a run drives.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Policy {
    Task,
    Explore,
}

pub fn parse_task(t: &str) -> Result<Task> {
    Task::parse(t).with_context(|| format!("--task must be lf, ca or lfca, got '{t}'"))
}

/// The world the learner's configuration asks for: its `[env.world]`, checked.
pub fn world_config(cfg: &Config) -> Result<WorldConfig> {
    let world = cfg.env.world.clone();
    world
        .check()
        .map_err(|e| anyhow::anyhow!("env.world: {e}"))?;
    Ok(world)
}

/// One world of `town` as the agent of `cfg` sees it: `wcfg`'s world, each decision held
/// for the run's action repeat; a training world's stalls come after `env.train_stall_seconds` where that is set, counting only
/// standing free where `env.train_stall_free_only` asks for it.
pub fn agent_world(
    town: &Arc<Town>,
    wcfg: &WorldConfig,
    cfg: &Config,
    purpose: WorldUse,
) -> Result<ActionRepeat<DrivingEnv>> {
    let wcfg = WorldConfig {
        stall_seconds: if purpose == WorldUse::Training && cfg.env.train_stall_seconds > 0.0 {
            cfg.env.train_stall_seconds
        } else {
            wcfg.stall_seconds
        },
        stall_free_only: cfg.env.train_stall_free_only && purpose == WorldUse::Training,
        ..wcfg.clone()
    };
    let world = DrivingEnv::new(Arc::clone(town), wcfg)?;
    Ok(ActionRepeat::new(world, cfg.env.action_repeat)?)
}

pub fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = Arc::clone(&stop);
    // Ctrl-C, SIGTERM and SIGHUP ask the loop to stop; it checkpoints before it exits.
    let _ = ctrlc::set_handler(move || {
        eprintln!("\nindrive: stop asked for: stopping after this step, writing a checkpoint");
        s.store(true, Ordering::SeqCst);
    });
    stop
}

/// A run a stop ended early is an error that says how to go on (the exit status is then
/// not 0); a whole run is not.
fn stopped(s: &Summary, logdir: &Path) -> Result<()> {
    if s.stopped {
        bail!(
            "stopped at {} env steps with a checkpoint; the same command with --resume continues {}",
            s.env_steps,
            logdir.display()
        );
    }
    Ok(())
}

/// The configuration that decides the world: on resume the run's own, else `cfg`.
fn run_config(resume: bool, logdir: &std::path::Path, cfg: &Config) -> Result<Config> {
    if !resume {
        return Ok(cfg.clone());
    }
    read_config(logdir).context("--resume")
}

/// On --resume a run goes on with the configuration it began with (DIR/config.toml). A
/// `--set` that would change it is an error rather than dropped unsaid; a key that differs
/// because the preset changed since is said, and the run's value kept.
fn check_resume(resume: bool, logdir: &Path, cfg: &Config, sets: &[String]) -> Result<()> {
    if !resume {
        return Ok(());
    }
    let saved = read_config(logdir).context("--resume")?;
    let path = logdir.join("config.toml");
    let set_keys: Vec<&str> = sets
        .iter()
        .filter_map(|s| s.split_once('=').map(|(k, _)| k.trim()))
        .collect();
    let mut forced = Vec::new();
    for (key, was, now) in saved.differences(cfg) {
        if set_keys.contains(&key.as_str()) {
            forced.push(format!("{key} = {now} (the run's: {was})"));
        } else {
            eprintln!(
                "indrive: --resume: {}: {key} stays {was} as the run began (this command's preset has {now})",
                path.display()
            );
        }
    }
    if !forced.is_empty() {
        bail!(
            "--resume: {}: a resumed run goes on with its own configuration, which --set would change: {}; drop those --set or train into a new --logdir",
            path.display(),
            forced.join(", ")
        );
    }
    Ok(())
}

/// What `train` and `explore` both need: the run's configuration (its precision said), its
/// world's, the town.
fn prepare(
    resume: bool,
    logdir: &std::path::Path,
    cfg: &Config,
    map: &str,
    device: tch::Device,
) -> Result<(Config, WorldConfig, Arc<Town>)> {
    let run_cfg = run_config(resume, logdir, cfg)?;
    say_precision(&run_cfg, device);
    let wcfg = world_config(&run_cfg)?;
    let town = Town::new(load_map(map)?, wcfg.bev.res);
    Ok((run_cfg, wcfg, town))
}

pub fn run_train(a: TrainArgs) -> Result<()> {
    let task = parse_task(&a.task)?;
    let algo = match a.algo {
        AlgoArg::Dreamerv3 => Algo::Dreamerv3,
        AlgoArg::Dreamerv2 => Algo::Dreamerv2,
    };
    let cfg = Config::build(&a.preset, algo, &a.run.sets)?;
    check_resume(a.resume, &a.logdir, &cfg, &a.run.sets)?;
    let device = a.run.device.device()?;
    let opts = TrainOptions {
        task,
        steps: a.steps,
        logdir: a.logdir.clone(),
        resume: a.resume,
        progress: crate::progress::Bar::shared(!a.run.json),
        explore: false,
        init: None,
    };
    let s = train_on(&cfg, &a.map, &opts, device, stop_flag())?;
    // The curves are a view of metrics.jsonl, which is already safe on disk: a failure to
    // draw them is reported, not fatal.
    let curves = crate::run_curves::write(&a.logdir);
    if let Err(e) = &curves {
        eprintln!("indrive: the run's curves were not drawn: {e:#}");
    }
    if !a.run.json {
        if curves.is_ok() {
            println!(
                "curves: eval-success.png, eval-distance.png, return.png, eval.csv in {}",
                a.logdir.display()
            );
        }
        println!(
            "{} env steps ({} resumed), {} updates in {:.0} s; recent return {:.1}",
            s.env_steps, s.resumed_from_step, s.updates, s.seconds, s.recent_return
        );
        if let Some(e) = &s.eval {
            println!(
                "last evaluation: success {:.0}%, infraction {:.0}%, return {:.1}",
                e.success_rate, e.infraction_rate, e.mean_return
            );
        }
        println!(
            "checkpoint, metrics.jsonl and TensorBoard events in {}",
            a.logdir.display()
        );
    }
    json_line(&serde_json::to_value(&s)?);
    stopped(&s, &a.logdir)
}

/// What an evaluation of a run directory is asked for.
pub struct EvalSpec<'a> {
    pub map: &'a str,
    pub task: Task,
    pub episodes: u64,
    pub seed: u64,
    pub policy: Policy,
    /// Sampled actions instead of the greedy ones.
    pub sample: bool,
    pub video: Option<&'a Path>,
    /// The episode the video shows.
    pub video_episode: u64,
    pub dream: Option<&'a Path>,
    pub probe: Option<&'a Path>,
    pub ends: Option<&'a Path>,
}

pub use indrive_agent::checkpoint::read_run_config as read_config;

/// Evaluates the agent saved in `dir` (a --logdir of train, explore or finetune) with the
/// greedy policy (or its samples), and writes the videos asked for.
pub fn evaluate_dir(dir: &Path, spec: &EvalSpec, device: tch::Device) -> Result<EvalResult> {
    if spec.video.is_some() && spec.video_episode >= spec.episodes {
        bail!(
            "--video-episode {}: there are only {} episodes (counted from 0)",
            spec.video_episode,
            spec.episodes
        );
    }
    let cfg = read_config(dir)?;
    let wcfg = world_config(&cfg)?;
    let town = Town::new(load_map(spec.map)?, wcfg.bev.res);
    // Episodes run side by side (the policy acts for all in one batch).
    let mut envs = (0..spec.episodes.clamp(1, EVAL_WORLDS))
        .map(|_| {
            Ok(Box::new(agent_world(
                &town,
                &wcfg,
                &cfg,
                WorldUse::Evaluation,
            )?))
        })
        .collect::<Result<Vec<_>>>()?;
    let env_spec = envs[0].spec();
    let mut agent = Agent::new(&cfg, env_spec.frames, env_spec.size, device);
    if spec.policy == Policy::Explore {
        agent = agent.with_explorer();
    }
    let ck = dir.join("checkpoint.safetensors");
    let named = read_checkpoint(&ck)?;
    if spec.policy == Policy::Explore && !named.contains_key("xnorm") {
        bail!(
            "{}: --policy explore needs a run of `indrive explore`",
            ck.display()
        );
    }
    agent.load_tensors(&named, &ck.display().to_string())?;
    let mut rec = spec.video.map(|_| GifRecorder::new(envs[0].inner()));
    // Called with each episode's world after each of its steps (each decision, with an
    // action repeat); the video keeps its episode's.
    let mut record = |ep: u64, e: &ActionRepeat<DrivingEnv>| {
        if let Some(r) = rec.as_mut().filter(|_| ep == spec.video_episode) {
            r.push(e.inner());
        }
    };
    let res = evaluate_side_by_side(
        &agent,
        &mut envs,
        spec.task,
        spec.episodes,
        spec.seed,
        !spec.sample,
        &mut record,
    )?;
    let env = &mut *envs[0];
    if let Some(path) = spec.dream {
        let pairs = indrive_agent::dream::dream(&agent, env, spec.seed.wrapping_add(99), 10, 90)?;
        let frames: Vec<Vec<Vec<u8>>> = pairs.into_iter().map(|(r, d)| vec![r, d]).collect();
        if frames.is_empty() {
            eprintln!(
                "{}: not written, the episode ended before the dream began",
                path.display()
            );
        } else {
            indrive_world::video::write_side_by_side(path, env_spec.size, &frames)
                .with_context(|| format!("writing {}", path.display()))?;
            eprintln!(
                "wrote {} ({} frames: real left, dreamed right)",
                path.display(),
                frames.len()
            );
        }
    }
    if let Some(path) = spec.probe {
        let bins = &cfg.actor_critic.action_bins;
        let accels = bins
            .get(1)
            .cloned()
            .unwrap_or_else(|| vec![-1.0, -0.5, 0.0, 0.5, 1.0]);
        let steers = bins
            .first()
            .cloned()
            .unwrap_or_else(|| vec![-0.6, -0.3, 0.0, 0.3, 0.6]);
        let horizon = cfg.actor_critic.horizon as usize;
        let probe = indrive_agent::probe::probe_actions(
            &agent,
            env,
            spec.seed.wrapping_add(77),
            20,
            10,
            horizon,
            &accels,
            &steers,
        )?;
        let table = format!(
            "{}\n{}",
            indrive_agent::probe::probe_table(&probe.accel, horizon),
            indrive_agent::probe::steer_table(&probe.steer, horizon)
        );
        std::fs::write(path, &table).with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}:\n{table}", path.display());
    }
    if let Some(path) = spec.ends {
        write_episode_ends(path, &res.episode_ends, &town.map)?;
    }
    if let (Some(path), Some(r)) = (spec.video, rec.as_ref()) {
        r.write(path)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {} ({} frames)", path.display(), r.len());
    }
    Ok(res)
}

pub fn run_eval(a: EvalArgs) -> Result<()> {
    let spec = EvalSpec {
        map: &a.map,
        task: parse_task(&a.task)?,
        episodes: a.episodes,
        seed: a.seed,
        policy: a.policy,
        sample: a.sample,
        video: a.video.as_deref(),
        video_episode: a.video_episode,
        dream: a.dream.as_deref(),
        probe: a.probe.as_deref(),
        ends: a.ends.as_deref(),
    };
    let res = evaluate_dir(&a.from, &spec, a.device.device()?)?;
    if !a.json {
        println!(
            "{} episodes on {}: success {:.1}%, infraction {:.1}%, mean return {:.1}",
            a.episodes, a.map, res.success_rate, res.infraction_rate, res.mean_return
        );
        println!("end causes: {:?}", res.end_causes);
        if !res.collisions.is_empty() {
            println!("collisions with: {:?}", res.collisions);
        }
        println!("red lights run: {}", res.red_lights_run);
        println!(
            "speed: {:.1} m/s on average, {:.1} m/s over the {:.1}% of steps closing in on the car ahead",
            res.mean_speed_m_s,
            res.mean_speed_closing_m_s,
            100.0 * res.closing_share
        );
    }
    json_line(&serde_json::to_value(&res)?);
    Ok(())
}

/// Metres of road (of s) either side of an episode's end over which `ends.csv` measures
/// the lane's turn: 10 m in all, most of a built-in town's corner arc (15.7 m for 90
/// degrees), where 10 m turn 57 degrees.
const TURN_HALF_M: f64 = 5.0;

/// Degrees of lane turn under which `ends.csv` calls the place straight.
const STRAIGHT_DEG: f64 = 10.0;

/// Writes an evaluation's episodes, one CSV row each (`EpisodeEnd::CSV_HEADER`), with the
/// lane's turn where each ended (`RoadMap::lane_turn`) and the car's side of it: inside
/// when it is off the centre towards the turn (a right-hand bend cut), outside otherwise.
fn write_episode_ends(
    path: &Path,
    ends: &[EpisodeEnd],
    map: &indrive_world::RoadMap,
) -> Result<()> {
    let mut csv = format!("{},lane_turn_deg,side\n", EpisodeEnd::CSV_HEADER);
    for e in ends {
        let turn = map
            .lane_turn(e.last.road, e.last.lane, e.last.s, TURN_HALF_M)
            .map(f64::to_degrees);
        let side = match turn {
            Some(t) if t.abs() >= STRAIGHT_DEG => {
                if (t > 0.0) == (e.last.lateral_offset > 0.0) {
                    "inside"
                } else {
                    "outside"
                }
            }
            _ => "",
        };
        let turn = turn.map_or(String::new(), |t| format!("{t:.1}"));
        writeln!(csv, "{},{turn},{side}", e.csv_row())?;
    }
    indrive_world::atomic_write(path, csv.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {} ({} episodes)", path.display(), ends.len());
    Ok(())
}

/// Says what `model.precision = "auto"` chose here, and why, so that two machines' timings
/// of the same command can be told apart.
fn say_precision(cfg: &Config, device: tch::Device) {
    if cfg.model.precision != Precision::Auto {
        return;
    }
    let why = match device {
        tch::Device::Cpu if native_bf16(device) => "this CPU has AVX-512 BF16",
        tch::Device::Cpu => "this CPU has no AVX-512 BF16, where bfloat16 runs emulated",
        _ => "a GPU",
    };
    let chosen = match cfg.model.precision.resolve(device) {
        Precision::Float32 => "float32",
        _ => "bfloat16",
    };
    eprintln!("indrive: model.precision = auto: {chosen} ({why})");
}

/// Trains with `cfg` on worlds of `map` (the run's own configuration decides the world on
/// resume).
pub fn train_on(
    cfg: &Config,
    map: &str,
    opts: &TrainOptions,
    device: tch::Device,
    stop: Arc<AtomicBool>,
) -> Result<Summary> {
    let (run_cfg, wcfg, town) = prepare(opts.resume, &opts.logdir, cfg, map, device)?;
    let make_env = |purpose| -> Result<Box<dyn Env + Send>> {
        Ok(Box::new(agent_world(&town, &wcfg, &run_cfg, purpose)?))
    };
    train(cfg, &make_env, opts, device, stop)
}

#[derive(Args)]
pub struct FinetuneArgs {
    /// The --logdir of an `indrive explore` run
    #[arg(long)]
    from: PathBuf,
    /// lf, ca or lfca
    #[arg(long, default_value = "lf")]
    task: String,
    /// An .xodr file or a built-in town
    #[arg(long, default_value = "town-seen")]
    map: String,
    /// Task steps in the world after the updates in imagination (0: zero-shot only)
    #[arg(long, default_value_t = 10_000)]
    steps: u64,
    #[arg(long)]
    logdir: PathBuf,
    #[arg(long)]
    resume: bool,
    /// Its --set keys override the exploration run's configuration, e.g.
    /// --set adapt.world_model=trained or --set adapt.offline_updates=0
    #[command(flatten)]
    run: RunFlags,
}

/// The configuration of an adaptation run: the exploration run's own, without its
/// weather schedule and without an explorer, with `sets` on top.
pub fn finetune_config(from: &Path, sets: &[String]) -> Result<Config> {
    let base = read_config(from)?;
    let mut all = vec!["env.world.schedule_every=0".to_string()];
    all.extend(sets.iter().cloned());
    Ok(base.with_sets(&all)?)
}

/// Adaptation: the exploration run's world model, updates in imagination on its logged
/// task rewards, then `steps` task steps with the world model frozen (by default).
pub fn run_finetune(a: FinetuneArgs) -> Result<()> {
    let task = parse_task(&a.task)?;
    if !a.from.join("checkpoint.safetensors").exists() {
        bail!(
            "--from {}: no checkpoint.safetensors there (pass the --logdir of `indrive explore`)",
            a.from.display()
        );
    }
    let cfg = finetune_config(&a.from, &a.run.sets)?;
    check_resume(a.resume, &a.logdir, &cfg, &a.run.sets)?;
    let opts = TrainOptions {
        task,
        steps: a.steps,
        logdir: a.logdir.clone(),
        resume: a.resume,
        progress: crate::progress::Bar::shared(!a.run.json),
        explore: false,
        init: Some(a.from.clone()),
    };
    let s = train_on(&cfg, &a.map, &opts, a.run.device.device()?, stop_flag())?;
    if !a.run.json {
        println!(
            "{} task steps ({} resumed), {} updates in {:.0} s; recent return {:.1}",
            s.env_steps, s.resumed_from_step, s.updates, s.seconds, s.recent_return
        );
        println!("checkpoint and metrics in {}", a.logdir.display());
    }
    json_line(&serde_json::to_value(&s)?);
    stopped(&s, &a.logdir)
}

#[derive(Args)]
pub struct ExploreArgs {
    /// An .xodr file or a built-in town
    #[arg(long, default_value = "town-seen")]
    map: String,
    /// Environment steps to reach in total
    #[arg(long)]
    steps: u64,
    #[arg(long)]
    logdir: PathBuf,
    /// tiny, cpu or paper
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// The task whose logged rewards the task actor-critic learns in imagination (the
    /// exploration policy never sees them)
    #[arg(long, default_value = "lf")]
    task: String,
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    run: RunFlags,
}

/// Phase 1: curiosity only. Then the same number of steps by a random driver, for the
/// coverage beside it.
pub fn run_explore(a: ExploreArgs) -> Result<()> {
    let task = parse_task(&a.task)?;
    // The paper's schedule: weather and traffic redrawn every 10k steps, unless set.
    let mut sets = vec!["env.world.schedule_every=10000".to_string()];
    sets.extend(a.run.sets.iter().cloned());
    let cfg = Config::build(&a.preset, Algo::Dreamerv3, &sets)?;
    check_resume(a.resume, &a.logdir, &cfg, &a.run.sets)?;
    let device = a.run.device.device()?;
    let (run_cfg, wcfg, town) = prepare(a.resume, &a.logdir, &cfg, &a.map, device)?;
    let make_env = |purpose| -> Result<Box<dyn Env + Send>> {
        Ok(Box::new(agent_world(&town, &wcfg, &run_cfg, purpose)?))
    };
    let opts = TrainOptions {
        task,
        steps: a.steps,
        logdir: a.logdir.clone(),
        resume: a.resume,
        progress: crate::progress::Bar::shared(!a.run.json),
        explore: true,
        init: None,
    };
    let s = train(&cfg, &make_env, &opts, device, stop_flag())?;
    if s.stopped {
        // The random driver's coverage comes when the exploration is whole.
        json_line(&serde_json::to_value(&s)?);
        return stopped(&s, &a.logdir);
    }
    let (random, _) = random_coverage(&town, &wcfg, &run_cfg, s.env_steps, 0)?;
    let explored = read_last_coverage(&a.logdir.join("metrics.jsonl"));
    let v = serde_json::json!({
        "env_steps": s.env_steps,
        "updates": s.updates,
        "resumed_from_step": s.resumed_from_step,
        "seconds": s.seconds,
        "explore": explored,
        "random": random,
    });
    indrive_world::atomic_write(
        &a.logdir.join("coverage.json"),
        serde_json::to_string_pretty(&v)?.as_bytes(),
    )?;
    if !a.run.json {
        let share =
            |m: &serde_json::Value| m["coverage/lane_share"].as_f64().unwrap_or(f64::NAN) * 100.0;
        let turns =
            |m: &serde_json::Value| m["coverage/junction_turns"].as_f64().unwrap_or(f64::NAN);
        let rv = serde_json::to_value(&random)?;
        println!(
            "{} env steps, {} updates in {:.0} s",
            s.env_steps, s.updates, s.seconds
        );
        println!(
            "coverage per world, curiosity: {:.1}% of lane length, {:.0} junction turns",
            share(&explored),
            turns(&explored)
        );
        println!(
            "coverage per world, random:    {:.1}% of lane length, {:.0} junction turns",
            share(&rv),
            turns(&rv)
        );
    }
    json_line(&v);
    Ok(())
}

/// The random driver's coverage after `steps` decisions in `town` under `wcfg` (the same
/// schedule as exploration's), each held for `cfg`'s action repeat as the explorer's are,
/// and every `every` decisions on the way (0: only the end): in as many worlds as the
/// exploration ran, each taking its share of the steps, averaged over the worlds.
pub type CoverageCurve = Vec<(u64, BTreeMap<&'static str, f64>)>;
pub fn random_coverage(
    town: &Arc<Town>,
    wcfg: &WorldConfig,
    cfg: &Config,
    steps: u64,
    every: u64,
) -> Result<(BTreeMap<&'static str, f64>, CoverageCurve)> {
    // As exploration measures it: the training run's worlds side by side, each taking its
    // share of the steps, the figures averaged over the worlds.
    let n = cfg.train.envs.max(1);
    let seed = cfg.train.seed;
    let mut envs = (0..n)
        .map(|_| agent_world(town, wcfg, cfg, WorldUse::Training))
        .collect::<Result<Vec<_>>>()?;
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
    let mut episodes = 0u64;
    for e in envs.iter_mut() {
        e.reset(episodes);
        episodes += 1;
    }
    let mut curve = Vec::new();
    let per_world = steps / n as u64;
    for j in 1..=per_world {
        let total = j * n as u64;
        for e in envs.iter_mut() {
            let act = indrive_world::driver::random_action(&mut rng);
            if e.step(&act)?.end.is_some() {
                // The worlds' steps together drive the weather and traffic schedule, as in
                // training.
                e.set_clock(total);
                e.reset(episodes);
                episodes += 1;
            }
        }
        if every > 0 && total % every < n as u64 {
            curve.push((total, mean(&envs)));
        }
    }
    Ok((mean(&envs), curve))
}

/// Each world's figures (`Env::stats`) averaged over the worlds.
fn mean<E: Env>(envs: &[E]) -> BTreeMap<&'static str, f64> {
    let mut m: BTreeMap<&'static str, f64> = BTreeMap::new();
    for e in envs {
        for (k, v) in e.stats() {
            *m.entry(k).or_default() += v / envs.len() as f64;
        }
    }
    m
}

/// The last coverage figures the training loop logged.
pub fn read_last_coverage(path: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    for line in text.lines().rev() {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(line) {
            if v.get("coverage/lane_share").is_some() {
                let mut out = serde_json::Map::new();
                for (k, x) in v.as_object().into_iter().flatten() {
                    if k.starts_with("coverage/") {
                        out.insert(k.clone(), x.clone());
                    }
                }
                return serde_json::Value::Object(out);
            }
        }
    }
    serde_json::Value::Null
}

#[cfg(test)]
mod tests {
    use super::*;
    use indrive_world::env::slot;
    use indrive_world::task::RewardParams;

    /// The lane's turn and the car's side of it, on town-seen's road 0, whose lane -1
    /// turns right by 0.1 rad per metre of s from s 77 to 93 m.
    #[test]
    fn the_ends_say_which_side_of_a_bend_the_car_was_on() {
        let end = |s, lateral_offset| EpisodeEnd {
            episode: 3,
            end: indrive_world::task::EndCause::OffRoad,
            metres: 120.0,
            seconds: 30.0,
            red_lights_run: 0,
            last: indrive_world::env::StepInfo {
                road: 0,
                lane: -1,
                s,
                lateral_offset,
                ..Default::default()
            },
        };
        let dir = std::env::temp_dir().join(format!("indrive-ends-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ends.csv");
        let ends = [end(85.0, -0.3), end(85.0, 0.3), end(40.0, -0.3)];
        write_episode_ends(&path, &ends, &load_map("town-seen").unwrap()).unwrap();
        let csv = std::fs::read_to_string(&path).unwrap();
        let tails: Vec<String> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').skip(13).collect::<Vec<_>>().join(","))
            .collect();
        // 10 m of s in the arc: 1 rad to the right. Right of the centre is its inside.
        assert_eq!(tails, ["-57.3,inside", "-57.3,outside", "0.0,"], "{csv}");
        assert!(csv
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("3,off_road,120.0,30.0,0,-1,85.0,"));
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A world of town-unseen made for `purpose` by a run of the tiny preset with `sets`.
    fn world_made(sets: &[String], purpose: WorldUse) -> ActionRepeat<DrivingEnv> {
        let cfg = Config::build("tiny", Algo::Dreamerv3, sets).unwrap();
        let wcfg = world_config(&cfg).unwrap();
        let town = Town::new(load_map("town-unseen").unwrap(), wcfg.bev.res);
        agent_world(&town, &wcfg, &cfg, purpose).unwrap()
    }

    #[test]
    fn only_training_worlds_stall_after_the_training_stall_time() {
        // The world config of a world made with `sets` for `purpose`.
        let cfg = |sets: &[&str], purpose| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            world_made(&sets, purpose).inner().cfg.clone()
        };
        let both = ["env.world.stall_seconds=60", "env.train_stall_seconds=25"];
        assert_eq!(cfg(&both, WorldUse::Training).stall_seconds, 25.0);
        assert_eq!(cfg(&both, WorldUse::Evaluation).stall_seconds, 60.0);
        assert_eq!(cfg(&both[..1], WorldUse::Training).stall_seconds, 60.0);
        let free = ["env.train_stall_free_only=true"];
        assert!(cfg(&free, WorldUse::Training).stall_free_only);
        assert!(!cfg(&free, WorldUse::Evaluation).stall_free_only);
        assert!(!cfg(&[], WorldUse::Training).stall_free_only);
    }

    #[test]
    fn the_infraction_penalty_reaches_the_world() {
        let cfg = Config::build("tiny", Algo::Dreamerv3, &[]).unwrap();
        assert_eq!(
            world_config(&cfg).unwrap().rewards,
            RewardParams::default(),
            "without the key the world keeps its own rewards"
        );
        let sets = ["env.world.rewards.infraction_penalty=25".to_string()];
        let cfg = Config::build("tiny", Algo::Dreamerv3, &sets).unwrap();
        assert_eq!(world_config(&cfg).unwrap().rewards.infraction_penalty, 25.0);
    }

    #[test]
    fn the_driving_state_in_the_vector_follows_the_run_config() {
        for on in [true, false] {
            let mut world = world_made(
                &[format!("env.world.driving_state={on}")],
                WorldUse::Training,
            );
            // The gap to the car ahead is never 0 m with the state on (at most 30 m, at
            // least a car's length of free road at a reset); zeros all with it off.
            let obs = world.reset(3);
            let state = &obs.vector[indrive_world::env::VECTOR_STATE..];
            assert_eq!(state.iter().any(|&x| x != 0.0), on, "{state:?}");
        }
        // The standing clock counts from the first step in a world that starts standing
        // on a clear road (so every reset seed is tried until one does), 0 otherwise.
        for on in [true, false] {
            let mut world = world_made(
                &[format!("env.world.standing_clock={on}")],
                WorldUse::Evaluation,
            );
            let brake = indrive_world::env::Action {
                steer: 0.0,
                throttle: 0.0,
                brake: 1.0,
            };
            let (shown, free) = (0..20u64)
                .find_map(|seed| {
                    world.reset(seed);
                    let shown = world.step(&brake).unwrap().obs.vector[slot::STOOD_FREE];
                    let free = world.inner().stood_free();
                    (free > 0.0).then_some((shown as f64, free))
                })
                .expect("a reset on a clear road in 20 seeds");
            let want = if on { free } else { 0.0 };
            assert!(
                (shown - want).abs() < 1e-5,
                "{shown} s shown, {free} s stood"
            );
        }
    }
}
