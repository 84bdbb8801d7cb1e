//! `indrive sim ...`: the driving world from the command line.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use indrive_world::driver::random_action;
use indrive_world::env::{
    Action, Autoreset, Density, DrivingEnv, Env, Town, VecEnv, WorldConfig, VECTOR,
};
use indrive_world::sim::weather::Weather;
use indrive_world::task::{EndCause, Task};
use indrive_world::video::GifRecorder;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::map_cmd::{json_line, load_map};

#[derive(Args)]
pub struct SimArgs {
    #[command(subcommand)]
    command: SimCommand,
}

#[derive(Clone, Copy, ValueEnum)]
enum Driver {
    Autopilot,
    Random,
}

#[derive(Args, Clone)]
struct WorldArgs {
    /// Traffic density: empty, light, moderate (the paper's), dense
    #[arg(long, default_value = "moderate")]
    density: String,
    /// Weather: clear, wet, rain, fog, night
    #[arg(long, default_value = "clear")]
    weather: String,
    /// Steps per episode (the success budget)
    #[arg(long, default_value_t = 1000)]
    episode_steps: u64,
}

impl WorldArgs {
    fn config(&self) -> Result<WorldConfig> {
        let density = Density::parse(&self.density).with_context(|| {
            format!(
                "--density must be empty, light, moderate or dense, got '{}'",
                self.density
            )
        })?;
        let weather = Weather::parse(&self.weather).with_context(|| {
            format!(
                "--weather must be clear, wet, rain, fog or night, got '{}'",
                self.weather
            )
        })?;
        if self.episode_steps == 0 {
            bail!("--episode-steps must be at least 1");
        }
        Ok(WorldConfig {
            density,
            weather,
            episode_steps: self.episode_steps,
            ..Default::default()
        })
    }
}

#[derive(Subcommand)]
enum SimCommand {
    /// Runs episodes with a driver and reports end causes, success and infraction rates
    Run {
        /// An .xodr file or a built-in town
        map: String,
        #[arg(long, value_enum, default_value = "autopilot")]
        driver: Driver,
        /// lf (lane following), ca (collision avoidance) or lfca (both)
        #[arg(long, default_value = "lf")]
        task: String,
        #[arg(long, default_value_t = 10)]
        episodes: u64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write the first episode as an animated GIF
        #[arg(long)]
        video: Option<PathBuf>,
        #[command(flatten)]
        world: WorldArgs,
        #[arg(long)]
        json: bool,
    },
    /// Steps per second with the full observation, one thread and all threads, beside
    /// highway-env when it is installed
    Bench {
        map: String,
        #[arg(long, default_value_t = 50)]
        vehicles: usize,
        /// Steps of the one-thread run (the all-threads run takes twice as many), taken in
        /// slices in turn with the others
        #[arg(long, default_value_t = 20000)]
        steps: u64,
        /// A Python with highway-env, to measure the peer in the same run (default:
        /// python3 when it can import highway_env)
        #[arg(long)]
        peer_python: Option<PathBuf>,
        /// Steps the peer runs
        #[arg(long, default_value_t = 300)]
        peer_steps: u64,
        /// Worlds stepped side by side in the all-threads run (default: 4 per thread)
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        worlds: Option<u64>,
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: SimArgs) -> Result<()> {
    match args.command {
        SimCommand::Run {
            map,
            driver,
            task,
            episodes,
            seed,
            video,
            world,
            json,
        } => {
            let task = Task::parse(&task)
                .with_context(|| format!("--task must be lf, ca or lfca, got '{task}'"))?;
            sim_run(
                &map,
                driver,
                task,
                episodes,
                seed,
                video,
                world.config()?,
                json,
            )
        }
        SimCommand::Bench {
            map,
            vehicles,
            steps,
            peer_python,
            peer_steps,
            worlds,
            json,
        } => {
            let worlds = worlds.map_or(4 * rayon::current_num_threads().max(1), |w| w as usize);
            let peer = run_peer(peer_python, peer_steps)?;
            sim_bench(&map, vehicles, steps.max(1), worlds, peer, json)
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn sim_run(
    map: &str,
    driver: Driver,
    task: Task,
    episodes: u64,
    seed: u64,
    video: Option<PathBuf>,
    cfg: WorldConfig,
    json: bool,
) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let town = Town::new(load_map(map)?, cfg.bev.res);
    let mut env = DrivingEnv::new(town, cfg)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut recorder = video.as_ref().map(|_| GifRecorder::new(&env));
    let mut causes: BTreeMap<&str, u64> = BTreeMap::new();
    let mut returns = Vec::new();
    let mut collisions: BTreeMap<&str, u64> = BTreeMap::new();
    let mut red_lights_run = 0u64;
    for ep in 0..episodes {
        env.reset(seed.wrapping_mul(7919).wrapping_add(ep));
        let mut ret = 0.0;
        loop {
            let a: Action = match driver {
                Driver::Autopilot => env.autopilot(),
                Driver::Random => random_action(&mut rng),
            };
            let s = env.step(&a)?;
            ret += s.rewards.get(task);
            red_lights_run += s.info.ran_red_light as u64;
            if let Some(with) = s.info.collision {
                *collisions.entry(with.name()).or_default() += 1;
            }
            if ep == 0 {
                if let Some(r) = recorder.as_mut() {
                    r.push(&env);
                }
            }
            if let Some(end) = s.end {
                *causes.entry(end.name()).or_default() += 1;
                returns.push(ret);
                if !json {
                    println!(
                        "episode {ep:3}: {:10} after {:4} steps, return {ret:8.1}, route {:6.0} m",
                        end.name(),
                        s.info.step,
                        s.info.route_progress
                    );
                }
                break;
            }
        }
    }
    let n = episodes as f64;
    let success = *causes.get(EndCause::Success.name()).unwrap_or(&0) as f64 / n * 100.0;
    let infractions: u64 = EndCause::ALL
        .iter()
        .filter(|c| c.is_infraction())
        .map(|c| *causes.get(c.name()).unwrap_or(&0))
        .sum();
    let infraction = infractions as f64 / n * 100.0;
    let mean_return = returns.iter().sum::<f64>() / n;
    if let (Some(path), Some(r)) = (video.as_ref(), recorder.as_ref()) {
        r.write(path)
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {} ({} frames)", path.display(), r.len());
    }
    if !json {
        println!("success rate {success:.1}%, infraction rate {infraction:.1}%, mean return ({}) {mean_return:.1}", task.short());
        println!("collisions with: {collisions:?}; red lights run: {red_lights_run}");
    }
    json_line(&serde_json::json!({
        "map": map,
        "task": task.short(),
        "episodes": episodes,
        "success_rate": success,
        "infraction_rate": infraction,
        "end_causes": causes,
        "collisions": collisions,
        "red_lights_run": red_lights_run,
        "mean_return": mean_return,
    }));
    Ok(())
}

/// One world stepped on the calling thread, its observation written into buffers kept from
/// step to step, as the Python worlds and `VecEnv::step_into` write it.
struct OneWorld {
    env: DrivingEnv,
    rng: ChaCha8Rng,
    view: Vec<u8>,
    vector: Vec<f32>,
}

impl OneWorld {
    fn new(town: &Arc<Town>, cfg: &WorldConfig, seed: u64) -> Result<Self> {
        let mut env = DrivingEnv::new(Arc::clone(town), cfg.clone())?;
        let (mut view, mut vector) = (vec![0u8; env.view_len()], vec![0f32; VECTOR]);
        env.reset_into(seed, &mut view, &mut vector);
        let rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(OneWorld {
            env,
            rng,
            view,
            vector,
        })
    }

    /// Seconds for `steps` steps, each rendering the full observation.
    fn run(&mut self, steps: u64) -> Result<f64> {
        let t0 = Instant::now();
        for _ in 0..steps {
            let a = self
                .env
                .bench_action(rand::Rng::gen_bool(&mut self.rng, 0.5));
            let out = self.env.step_into(&a, &mut self.view, &mut self.vector)?;
            std::hint::black_box((&self.view, &self.vector));
            if out.end.is_some() {
                let seed = rand::Rng::gen(&mut self.rng);
                self.env.reset_into(seed, &mut self.view, &mut self.vector);
            }
        }
        Ok(t0.elapsed().as_secs_f64())
    }
}

/// `n` worlds stepped by `VecEnv` on all the pool's threads.
struct AllWorlds {
    venv: VecEnv,
    view: Vec<u8>,
    vector: Vec<f32>,
    round: u64,
}

impl AllWorlds {
    fn new(town: &Arc<Town>, cfg: &WorldConfig, n: usize) -> Result<Self> {
        let mut venv = VecEnv::new(Arc::clone(town), cfg.clone(), n)?;
        let (mut view, mut vector) = (vec![0u8; n * venv.view_len()], vec![0f32; n * VECTOR]);
        venv.reset_into(0, &mut view, &mut vector);
        Ok(AllWorlds {
            venv,
            view,
            vector,
            round: 0,
        })
    }

    /// Seconds for `rounds` steps of every world.
    fn run(&mut self, rounds: u64) -> Result<f64> {
        let t0 = Instant::now();
        for _ in 0..rounds {
            // The same driver mix as the one-thread run: autopilot every other step.
            let autopilot = self.round.is_multiple_of(2);
            self.round += 1;
            let policy = |e: &mut DrivingEnv, _| e.bench_action(autopilot);
            let out = self.venv.step_into_with(
                policy,
                &mut self.view,
                &mut self.vector,
                Autoreset::NextStep,
            )?;
            std::hint::black_box((out, &self.view, &self.vector));
        }
        Ok(t0.elapsed().as_secs_f64())
    }
}

/// Slices the runs are cut into, taken in turn: a neighbour's burst or a change of clock
/// on a shared machine then slows every run alike, and their ratios hold where runs seconds
/// apart differ by tens of percent.
const BENCH_SLICES: u64 = 40;

/// Steps per second, measured in alternating slices of `steps` steps in all for one world
/// on the calling thread, twice that for `n` worlds on all threads (`VecEnv`), and `steps`
/// per thread for one world per thread stepped by its own thread, sharing nothing but the
/// town (the machine's own ceiling for `VecEnv`, whose threads share its caches, memory
/// and host), their rates summed.
struct BenchRates {
    one: f64,
    all: f64,
    independent: f64,
}

fn bench_rates(
    town: &Arc<Town>,
    cfg: &WorldConfig,
    steps: u64,
    n: usize,
    threads: usize,
) -> Result<BenchRates> {
    let mut one = OneWorld::new(town, cfg, 0)?;
    let mut all = AllWorlds::new(town, cfg, n)?;
    let mut apart = (0..threads as u64)
        .map(|k| OneWorld::new(town, cfg, k + 1))
        .collect::<Result<Vec<_>>>()?;
    let one_steps = (steps / BENCH_SLICES).max(1);
    let all_rounds = (2 * steps / BENCH_SLICES / n as u64).max(1);
    let (mut one_s, mut all_s) = (0.0, 0.0);
    let mut apart_s = vec![0.0; threads];
    // Slice 0 warms the caches and the pool, untimed.
    for slice in 0..=BENCH_SLICES {
        let o = one.run(one_steps)?;
        let a = all.run(all_rounds)?;
        let start = std::sync::Barrier::new(threads);
        let p: Vec<Result<f64>> = std::thread::scope(|s| {
            let runs: Vec<_> = apart
                .iter_mut()
                .map(|w| {
                    let start = &start;
                    s.spawn(move || {
                        start.wait();
                        w.run(one_steps)
                    })
                })
                .collect();
            runs.into_iter()
                .map(|r| {
                    r.join()
                        .unwrap_or_else(|_| bail!("a bench thread panicked"))
                })
                .collect()
        });
        if slice > 0 {
            one_s += o;
            all_s += a;
            for (t, p) in apart_s.iter_mut().zip(p) {
                *t += p?;
            }
        }
    }
    let timed = BENCH_SLICES as f64;
    Ok(BenchRates {
        one: timed * one_steps as f64 / one_s,
        all: timed * (all_rounds * n as u64) as f64 / all_s,
        independent: apart_s.iter().map(|t| timed * one_steps as f64 / t).sum(),
    })
}

fn sim_bench(
    map: &str,
    vehicles: usize,
    steps: u64,
    worlds: usize,
    peer: Option<f64>,
    json: bool,
) -> Result<()> {
    let cfg = WorldConfig {
        cars: Some(vehicles),
        ..Default::default()
    };
    let town = Town::new(load_map(map)?, cfg.bev.res);
    let spec = DrivingEnv::new(Arc::clone(&town), cfg.clone())?.spec();
    let threads = rayon::current_num_threads();
    let BenchRates {
        one,
        all,
        independent,
    } = bench_rates(&town, &cfg, steps, worlds, threads)?;

    let mut v = serde_json::json!({
        "map": map,
        "vehicles": vehicles,
        "observation": format!("{}x{}x{} class ids + {}-vector", spec.frames, spec.size, spec.size, spec.vector),
        "steps_per_s": one,
        "steps_per_s_all_threads": all,
        "worlds": worlds,
        "all_threads_ratio": all / one,
        "steps_per_s_independent": independent,
        "independent_ratio": independent / one,
        "threads": threads,
    });
    if let Some(p) = peer {
        v["highway_env_steps_per_s"] = p.into();
        v["ratio_vs_highway_env"] = (one / p).into();
    }
    if !json {
        println!(
            "map            {map}, {vehicles} cars, observation {}",
            v["observation"].as_str().unwrap_or("")
        );
        println!("one thread     {one:.0} steps/s");
        println!(
            "all threads    {all:.0} steps/s ({worlds} worlds on {threads} threads: {:.2}x one thread)",
            all / one
        );
        println!(
            "independent    {independent:.0} steps/s (one world per thread, nothing shared: {:.2}x one thread, the machine's ceiling)",
            independent / one
        );
        match peer {
            Some(p) => println!(
                "highway-env    {p:.1} steps/s (same run); ratio {:.0}x",
                one / p
            ),
            None => println!(
                "highway-env    not run (pip install highway-env==1.12.1; --peer-python PY)"
            ),
        }
    }
    json_line(&v);
    Ok(())
}

fn run_peer(given: Option<PathBuf>, steps: u64) -> Result<Option<f64>> {
    let py = given.unwrap_or_else(|| PathBuf::from("python3"));
    let ok = Command::new(&py)
        .args(["-c", "import highway_env"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        return Ok(None);
    }
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/bench/peer_sim_rate.py");
    if !script.exists() {
        return Ok(None);
    }
    let out = Command::new(&py)
        .arg(&script)
        .arg(steps.to_string())
        .output()
        .context("running peer_sim_rate.py")?;
    if !out.status.success() {
        bail!(
            "highway-env peer failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    // The peer prints steps_per_s somewhere in its output: take the last number after it.
    let rate = text
        .lines()
        .rev()
        .find_map(|l| {
            let i = l.find("steps_per_s")?;
            l[i + "steps_per_s".len()..]
                .split(|c: char| !(c.is_ascii_digit() || c == '.'))
                .find(|t| !t.is_empty())
                .and_then(|t| t.parse::<f64>().ok())
        })
        .context("the peer printed no steps_per_s")?;
    Ok(Some(rate))
}
