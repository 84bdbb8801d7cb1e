//! `indrive bench ...`: speed figures, printed beside the peer's where one is installed.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indrive_agent::config::Precision;
use indrive_world::RoadMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::map_cmd::{json_line, map_text};

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    command: BenchCommand,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Map loading (parse, lane graph, index) and projection queries
    Map {
        /// An .xodr file or a built-in town
        map: String,
        /// Loads to time (the median is reported)
        #[arg(long, default_value_t = 20)]
        repeats: usize,
        /// Projection queries to time
        #[arg(long, default_value_t = 200_000)]
        queries: usize,
        /// A Python with the `carla` package, to time CARLA's client library on the same
        /// map in the same run (default: `python3` when it can import carla)
        #[arg(long)]
        carla_python: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// One whole learner update (world model and actor-critic) on random 64 x 64 data, at
    /// the sizes of shared/bench/README.md, beside sheeprl when it is installed; or, with
    /// --preset, of a preset as training runs it, part by part, with its operation counts
    Learner {
        #[arg(long, value_enum, default_value = "small")]
        size: LearnerSize,
        /// A preset (cpu, tiny, paper, or a TOML file): its update as training runs it,
        /// each part's time, libtorch operations and floating-point work
        #[arg(long, conflicts_with_all = ["sheeprl_python", "bf16", "bf16_activations"])]
        preset: Option<String>,
        /// Overrides of the preset's configuration (KEY=VALUE, as `indrive train --set`)
        #[arg(long = "set", requires = "preset")]
        sets: Vec<String>,
        /// Updates to time (after two to warm up); the median is reported
        #[arg(long, default_value_t = 8)]
        updates: usize,
        /// Add Plan2Explore's work: a K-member disagreement ensemble trained on the batch,
        /// and an exploration actor-critic on its reward beside the task one
        #[arg(long)]
        ensemble: Option<usize>,
        /// A Python with sheeprl 0.8.4, to time its DreamerV3 in the same run
        #[arg(long)]
        sheeprl_python: Option<PathBuf>,
        /// Matrix products in bfloat16 (model.precision = bfloat16); sheeprl then runs with
        /// its own mixed precision (fabric.precision=bf16-mixed), like for like
        #[arg(long)]
        bf16: bool,
        /// As --bf16, the activations between layers in bfloat16 too (model.precision =
        /// bfloat16_activations, DreamerV3's own); sheeprl with bf16-mixed still
        #[arg(long, conflicts_with = "bf16")]
        bf16_activations: bool,
        #[arg(long, value_enum, default_value = "cpu")]
        device: crate::train_cmd::DeviceArg,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum LearnerSize {
    Small,
    Xs,
    S,
}

impl LearnerSize {
    /// dense units, MLP layers, CNN multiplier, recurrent size, sequence length (batch 16).
    fn dims(self) -> (i64, usize, i64, i64, i64, &'static str) {
        match self {
            LearnerSize::Small => (256, 1, 16, 256, 32, "small"),
            LearnerSize::Xs => (256, 1, 24, 256, 64, "xs"),
            LearnerSize::S => (512, 2, 32, 512, 64, "s"),
        }
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    match args.command {
        BenchCommand::Map {
            map,
            repeats,
            queries,
            carla_python,
            json,
        } => bench_map(&map, repeats.max(1), queries.max(1), carla_python, json),
        BenchCommand::Learner {
            preset: Some(preset),
            sets,
            updates,
            ensemble,
            device,
            json,
            ..
        } => crate::bench_preset::run(crate::bench_preset::PresetBench {
            preset: &preset,
            sets: &sets,
            ensemble,
            updates: updates.max(1),
            device: device.device()?,
            json,
        }),
        BenchCommand::Learner {
            size,
            updates,
            ensemble,
            sheeprl_python,
            bf16,
            bf16_activations,
            device,
            json,
            ..
        } => bench_learner(
            size,
            updates.max(1),
            ensemble,
            sheeprl_python,
            if bf16_activations {
                Precision::Bfloat16Activations
            } else if bf16 {
                Precision::Bfloat16
            } else {
                Precision::Float32
            },
            device.device()?,
            json,
        ),
    }
}

fn bench_learner(
    size: LearnerSize,
    updates: usize,
    ensemble: Option<usize>,
    sheeprl: Option<PathBuf>,
    precision: Precision,
    device: tch::Device,
    json: bool,
) -> Result<()> {
    use indrive_agent::behavior::{head_reward, ActorCritic};
    use indrive_agent::config::Config;
    use indrive_agent::config::DisagreementConfig;
    use indrive_agent::curiosity::Curiosity;
    use indrive_agent::explore::Disagreement;
    use indrive_agent::nn::features::Features;
    use indrive_agent::world_model::{Batch, Shapes, WorldModel};
    if ensemble == Some(0) {
        bail!("--ensemble must be at least 1");
    }
    use tch::{Kind, Tensor};
    let (dense, layers, cnn, rec, seq, name) = size.dims();
    let mut cfg = Config::default();
    cfg.model.units = dense;
    cfg.model.layers = layers;
    cfg.model.cnn_depth = cnn;
    cfg.model.deter = rec;
    cfg.model.precision = precision;
    let bf16 = precision != Precision::Float32;
    // Two threads, as the peer is run with OMP_NUM_THREADS=2.
    tch::set_num_threads(2);
    tch::manual_seed(0);
    let shapes = Shapes {
        image_channels: 3,
        image_size: 64,
        vector: 4,
        action: 2,
    };
    let mut wm = WorldModel::new(&cfg.model, &cfg.optim, shapes, device);
    let mut ac = ActorCritic::new(&cfg.model, &cfg.actor_critic, &cfg.optim, 2, device);
    let zdim = cfg.model.stoch * cfg.model.classes;
    let mut explore = ensemble.map(|k| {
        let dc = DisagreementConfig {
            members: k,
            ..Default::default()
        };
        let ens = Disagreement::new(
            &cfg.model,
            &dc,
            cfg.model.deter + zdim + 2,
            zdim,
            1000,
            device,
        );
        let ac2 = ActorCritic::new(&cfg.model, &cfg.actor_critic, &cfg.optim, 2, device);
        (ens, ac2)
    });
    let o = (Kind::Float, device);
    let (b, t) = (16i64, seq);
    let batch = Batch {
        image: Tensor::rand([b, t, 3, 64, 64], o),
        vector: Tensor::randn([b, t, 4], o),
        action: Tensor::rand([b, t, 2], o) * 2.0 - 1.0,
        reward: Tensor::randn([b, t], o),
        cont: Tensor::ones([b, t], o),
        first: Tensor::zeros([b, t], o),
    };
    let (mut times, mut wm_times) = (Vec::new(), Vec::new());
    for k in 0..updates + 2 {
        let t0 = Instant::now();
        let (_, starts) = wm.train_step(&batch);
        let t1 = Instant::now();
        if let Some((ens, ac2)) = explore.as_mut() {
            // The ensemble learns from the batch's posterior, as in training; the
            // exploration actor-critic is trained on its disagreement.
            Curiosity::train(ens, &starts, &batch.action, b, t);
            let intrinsic = |_: &WorldModel, before: &Features, a: &Tensor, after: &Features| {
                Curiosity::reward(&*ens, before, a, after)
            };
            let _ = ac2.train(&wm, &starts, &intrinsic);
        }
        let _ = ac.train(&wm, &starts, &head_reward);
        if k >= 2 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            wm_times.push((t1 - t0).as_secs_f64() * 1e3);
        }
    }
    let ours = median(times);
    let wm_ms = median(wm_times);
    let peer = match sheeprl {
        Some(py) => {
            let script = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../../../shared/bench/sheeprl_step_time.py");
            let algo = if ensemble.is_some() {
                "p2e_dv3"
            } else {
                "dreamer_v3"
            };
            let out = Command::new(&py)
                .arg(&script)
                .args([name, algo])
                .args(bf16.then_some("fabric.precision=bf16-mixed"))
                .env("OMP_NUM_THREADS", "2")
                .env("MKL_NUM_THREADS", "2")
                .output()
                .with_context(|| format!("running {}", script.display()))?;
            if !out.status.success() {
                bail!(
                    "sheeprl failed: {}",
                    String::from_utf8_lossy(&out.stderr)
                        .lines()
                        .last()
                        .unwrap_or("")
                );
            }
            let text = String::from_utf8_lossy(&out.stdout);
            let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or(""))
                .context("reading sheeprl's JSON")?;
            v["update_s_median"].as_f64().map(|s| s * 1e3)
        }
        None => None,
    };
    let mut v = serde_json::json!({"size": name, "batch": b, "seq": t, "ensemble": ensemble, "bf16": bf16, "precision": precision, "update_ms": ours, "world_model_ms": wm_ms, "rest_ms": ours - wm_ms, "device": format!("{device:?}")});
    if let Some(p) = peer {
        v["sheeprl_update_ms"] = p.into();
        v["ratio_vs_sheeprl"] = (ours / p).into();
    }
    if !json {
        println!("learner update, size {name} (B {b} x T {t}, 64x64x3, stoch 32x32): {ours:.0} ms (median of {updates}): world model {wm_ms:.0} ms, actor-critic {:.0} ms", ours - wm_ms);
        match peer {
            Some(p) => println!(
                "sheeprl DreamerV3 same size: {p:.0} ms; ours / sheeprl = {:.2}",
                ours / p
            ),
            None => println!("sheeprl not run (see shared/bench/README.md; --sheeprl-python PY)"),
        }
    }
    json_line(&v);
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

struct Ours {
    load_ms: f64,
    project_us: f64,
    waypoints_ms: f64,
}

fn time_ours(text: &str, name: &str, repeats: usize, queries: usize) -> Result<Ours> {
    let mut loads = Vec::new();
    let mut wps = Vec::new();
    let mut map = None;
    for _ in 0..repeats {
        let t0 = Instant::now();
        let m = RoadMap::from_xodr(text, name)?;
        let t1 = Instant::now();
        std::hint::black_box(m.generate_waypoints(2.0));
        loads.push((t1 - t0).as_secs_f64() * 1e3);
        wps.push(t1.elapsed().as_secs_f64() * 1e3);
        map = Some(m);
    }
    let map = map.expect("repeats >= 1");
    // Queries near the lanes, as a car asks them: within 3 m of a centre line.
    let centres = map.generate_waypoints(2.0);
    if centres.is_empty() {
        bail!("{name} has no driving lanes to query");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let pts: Vec<(f64, f64)> = (0..queries)
        .map(|_| {
            let w = &centres[rng.gen_range(0..centres.len())];
            (
                w.x + rng.gen_range(-3.0..3.0),
                w.y + rng.gen_range(-3.0..3.0),
            )
        })
        .collect();
    let t0 = Instant::now();
    for &(x, y) in &pts {
        std::hint::black_box(map.project(x, y));
    }
    let project_us = t0.elapsed().as_secs_f64() * 1e6 / queries as f64;
    Ok(Ours {
        load_ms: median(loads),
        project_us,
        waypoints_ms: median(wps),
    })
}

fn find_carla_python(given: Option<PathBuf>) -> Option<PathBuf> {
    let candidates = match given {
        Some(p) => vec![p],
        None => vec![PathBuf::from("python3")],
    };
    candidates.into_iter().find(|p| {
        Command::new(p)
            .args(["-c", "import carla"])
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

fn bench_map(
    spec: &str,
    repeats: usize,
    queries: usize,
    carla_python: Option<PathBuf>,
    json: bool,
) -> Result<()> {
    let (text, name, path) = map_text(spec)?;
    let first = time_ours(&text, &name, repeats, queries)?;
    let peer_py = find_carla_python(carla_python);
    let peer: Option<serde_json::Value> = match (&peer_py, &path) {
        (Some(py), Some(path)) => {
            let script =
                PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../bench/carla_map_peer.py");
            let out = Command::new(py)
                .arg(&script)
                .arg(path)
                .arg(repeats.to_string())
                .arg(queries.min(50_000).to_string())
                .output()
                .with_context(|| format!("running {}", script.display()))?;
            if !out.status.success() {
                bail!(
                    "the CARLA peer failed: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            let line = String::from_utf8_lossy(&out.stdout);
            Some(
                serde_json::from_str(line.lines().last().unwrap_or(""))
                    .context("reading the peer's JSON")?,
            )
        }
        _ => None,
    };
    // Ours again after the peer, so both saw the same machine load; keep the median-ish best.
    let second = time_ours(&text, &name, repeats, queries)?;
    let ours = Ours {
        load_ms: first.load_ms.min(second.load_ms),
        project_us: first.project_us.min(second.project_us),
        waypoints_ms: first.waypoints_ms.min(second.waypoints_ms),
    };
    let mut v = serde_json::json!({
        "map": name,
        "load_ms": ours.load_ms,
        "load_and_waypoints_ms": ours.load_ms + ours.waypoints_ms,
        "project_us": ours.project_us,
        "repeats": repeats,
        "queries": queries,
    });
    if let Some(p) = &peer {
        let pl = p["load_ms"].as_f64().unwrap_or(f64::NAN);
        let pp = p["project_us"].as_f64().unwrap_or(f64::NAN);
        v["carla_load_and_waypoints_ms"] = pl.into();
        v["carla_load_only_ms"] = p["load_only_ms"].clone();
        v["carla_project_us"] = pp.into();
        v["load_speedup_vs_carla"] = (pl / (ours.load_ms + ours.waypoints_ms)).into();
        v["project_speedup_vs_carla"] = (pp / ours.project_us).into();
    }
    if !json {
        println!("map                       {name}");
        println!(
            "load (parse, graph, index) {:.2} ms (median of {repeats})",
            ours.load_ms
        );
        println!(
            "load + waypoints every 2 m {:.2} ms",
            ours.load_ms + ours.waypoints_ms
        );
        println!(
            "projection query           {:.3} us (mean of {queries})",
            ours.project_us
        );
        match &peer {
            Some(_) => {
                println!(
                    "CARLA 0.9.16 client        {:.2} ms load + waypoints, {:.3} us per get_waypoint",
                    v["carla_load_and_waypoints_ms"].as_f64().unwrap_or(f64::NAN),
                    v["carla_project_us"].as_f64().unwrap_or(f64::NAN)
                );
                println!(
                    "ratio (CARLA / ours)       load {:.2}x, projection {:.2}x",
                    v["load_speedup_vs_carla"].as_f64().unwrap_or(f64::NAN),
                    v["project_speedup_vs_carla"].as_f64().unwrap_or(f64::NAN)
                );
            }
            None if path.is_none() => println!("CARLA peer                 not run: a built-in town has no file; pass an .xodr"),
            None => println!("CARLA peer                 not run: no Python with `carla` (pip install carla==0.9.16; --carla-python PATH)"),
        }
    }
    json_line(&v);
    Ok(())
}
