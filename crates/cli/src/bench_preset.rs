//! `indrive bench learner --preset NAME`: one whole update of a preset as training runs
//! it (the replay's batch, the world model, the task actor-critic and, with `--ensemble`,
//! the curiosity ensemble and the exploration actor-critic), timed part by part; the
//! libtorch operations and floating-point work of each part; and the machine's own
//! matrix-product rate, to set the work against.

use std::collections::BTreeMap;
use std::time::Instant;

use anyhow::{bail, Result};
use indrive_agent::agent::Agent;
use indrive_agent::config::{Algo, Config};
use indrive_agent::nn::layers::Compute;
use indrive_agent::profile::{self, OpCount};
use indrive_agent::replay::{Replay, Stored};
use indrive_agent::update::{learner_figures, update};
use indrive_world::env::VECTOR;
use indrive_world::sensor::classes::NUM_CLASSES;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

use crate::map_cmd::json_line;

/// The parts of an update, in the order it runs them.
const PARTS: [&str; 5] = [
    "batch",
    "world_model",
    "curiosity",
    "explore_actor_critic",
    "actor_critic",
];

pub struct PresetBench<'a> {
    pub preset: &'a str,
    pub sets: &'a [String],
    pub ensemble: Option<usize>,
    pub updates: usize,
    pub device: Device,
    pub json: bool,
}

/// A replay of made-up steps shaped as the preset's worlds give them: views of random
/// classes, random driving states and actions, an episode's end now and then.
pub(crate) fn replay_for(cfg: &Config) -> Result<Replay> {
    let bev = &cfg.env.world.bev;
    let image_len = bev.frames * bev.size * bev.size;
    let worlds = cfg.train.envs.max(1);
    let per_world = (4 * cfg.train.seq as usize).max(256);
    let mut replay = Replay::new(worlds, worlds * per_world, image_len, None)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for w in 0..worlds {
        for k in 0..per_world {
            let end = k % 97 == 96;
            let mut vector = [0.0f32; VECTOR];
            for v in vector.iter_mut() {
                *v = rng.gen_range(-1.0..1.0);
            }
            replay.add(
                w,
                Stored {
                    image: (0..image_len)
                        .map(|_| rng.gen_range(0..NUM_CLASSES as u8))
                        .collect(),
                    vector,
                    action: [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)],
                    rewards: [rng.gen_range(-1.0..1.0); 3],
                    first: k == 0 || k % 97 == 0,
                    last: end,
                    terminal: end,
                    infraction: end,
                },
            )?;
        }
    }
    Ok(replay)
}

/// Floating-point operations per second of one square product of `n`, in `kind`, on this
/// machine with libtorch's present thread count: the best of several.
fn matmul_rate(n: i64, kind: Kind, device: Device) -> f64 {
    let a = Tensor::randn([n, n], (kind, device));
    let b = Tensor::randn([n, n], (kind, device));
    let mut best = f64::INFINITY;
    for _ in 0..6 {
        let t = Instant::now();
        let c = a.mm(&b);
        if device.is_cuda() {
            tch::Cuda::synchronize(0);
        }
        drop(std::hint::black_box(c));
        best = best.min(t.elapsed().as_secs_f64());
    }
    2.0 * (n * n * n) as f64 / best
}

/// The median milliseconds of `n` updates of `agent` on `replay`, after one to warm up.
pub(crate) fn time_updates(agent: &mut Agent, replay: &Replay, n: usize) -> Result<f64> {
    let mut times = Vec::new();
    for k in 0..=n {
        let t = Instant::now();
        update(agent, replay, 0, k as u64, 0)?;
        if k > 0 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(median(times))
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(b: PresetBench) -> Result<()> {
    let mut cfg = Config::build(b.preset, Algo::Dreamerv3, b.sets)?;
    if let Some(k) = b.ensemble {
        if k == 0 {
            bail!("--ensemble must be at least 1");
        }
        cfg.explore.ensemble.members = k;
        cfg.explore.task_actor_critic = true;
    }
    let bev = cfg.env.world.bev;
    tch::manual_seed(0);
    let mut agent = Agent::new(&cfg, bev.frames, bev.size, b.device);
    if b.ensemble.is_some() {
        agent = agent.with_explorer();
    }
    let replay = replay_for(&cfg)?;
    let threads = tch::get_num_threads();
    let mut totals = Vec::new();
    let mut parts: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    // The first updates' losses and statistics, on the same seeded batches every call: two
    // builds whose learners compute the same give the same figures, to float rounding.
    let mut figures = Vec::new();
    for k in 0..b.updates + 2 {
        let t = Instant::now();
        let m = update(&mut agent, &replay, 0, k as u64, 0)?;
        if b.device.is_cuda() {
            tch::Cuda::synchronize(0);
        }
        if k < 2 {
            figures.push(learner_figures(&m));
        }
        if k >= 2 {
            totals.push(t.elapsed().as_secs_f64() * 1e3);
            for p in PARTS {
                if let Some(ms) = m.get(&format!("time/{p}_ms")) {
                    parts.entry(p).or_default().push(*ms);
                }
            }
        }
    }
    // One more update with every operation counted, on one thread so that none is
    // counted twice; its time is not reported.
    tch::set_num_threads(1);
    let counted = profile::count(|| update(&mut agent, &replay, 0, 1_000, 0));
    tch::set_num_threads(threads);
    let (result, counted) = counted?;
    result?;
    let compute = cfg.model.precision.compute(b.device);
    let kind = if compute == Compute::Float32 {
        Kind::Float
    } else {
        Kind::BFloat16
    };
    let rate_f32 = matmul_rate(1024, Kind::Float, b.device);
    let rate_bf16 = matmul_rate(1024, Kind::BFloat16, b.device);
    let rate = if kind == Kind::Float {
        rate_f32
    } else {
        rate_bf16
    };
    let ops: BTreeMap<&str, OpCount> = counted
        .parts
        .iter()
        .filter_map(|(n, c)| PARTS.iter().find(|p| *p == n).map(|p| (*p, *c)))
        .collect();
    let total_ms = median(totals);
    let mut rows = Vec::new();
    for p in PARTS {
        let (Some(times), Some(c)) = (parts.get(p), ops.get(p)) else {
            continue;
        };
        let ms = median(times.clone());
        let floor_ms = c.flops() as f64 / rate * 1e3;
        rows.push(serde_json::json!({
            "part": p, "ms": ms, "ops": c.ops(), "forward_ops": c.forward_ops,
            "backward_nodes": c.backward_nodes, "backward_ops": c.backward_ops,
            "gflop": c.flops() as f64 / 1e9, "floor_ms": floor_ms,
        }));
    }
    let flops = counted.total.flops() as f64;
    let floor_ms = flops / rate * 1e3;
    // Every operation by name, the most time first; the text output shows the first 15.
    let by_name: Vec<_> = counted
        .by_name
        .iter()
        .map(|o| serde_json::json!({"op": o.name, "calls": o.calls, "ms": o.ms}))
        .collect();
    let v = serde_json::json!({
        "preset": b.preset, "sets": b.sets, "ensemble": b.ensemble,
        "batch": cfg.train.batch, "seq": cfg.train.seq, "view": bev.size, "frames": bev.frames,
        "precision": format!("{compute:?}"), "threads": threads, "device": format!("{:?}", b.device),
        "update_ms": total_ms, "updates": b.updates,
        "ops": counted.total.ops(), "gflop": flops / 1e9,
        "matmul_gflops_f32": rate_f32 / 1e9, "matmul_gflops_bf16": rate_bf16 / 1e9,
        "floor_ms": floor_ms, "update_over_floor": total_ms / floor_ms,
        "parts": rows, "ops_by_name": by_name, "figures": figures,
    });
    if !b.json {
        println!(
            "learner update, preset {} (batch {} x {}, view {} x {} x {} frame(s), {:?}, {threads} thread(s)){}: {total_ms:.1} ms (median of {})",
            b.preset,
            cfg.train.batch,
            cfg.train.seq,
            bev.size,
            bev.size,
            bev.frames,
            compute,
            b.ensemble
                .map(|k| format!(", ensemble of {k}"))
                .unwrap_or_default(),
            b.updates
        );
        println!(
            "{:<22} {:>9} {:>8} {:>9} {:>9} {:>9} {:>9}",
            "part", "ms", "ops", "forward", "bw nodes", "GFLOP", "floor ms"
        );
        for r in &rows {
            println!(
                "{:<22} {:>9.1} {:>8} {:>9} {:>9} {:>9.3} {:>9.2}",
                r["part"].as_str().unwrap_or(""),
                r["ms"].as_f64().unwrap_or(f64::NAN),
                r["ops"],
                r["forward_ops"],
                r["backward_nodes"],
                r["gflop"].as_f64().unwrap_or(f64::NAN),
                r["floor_ms"].as_f64().unwrap_or(f64::NAN)
            );
        }
        println!(
            "{:<22} {:>9.1} {:>8} {:>9} {:>9} {:>9.3} {:>9.2}",
            "whole update",
            total_ms,
            counted.total.ops(),
            counted.total.forward_ops,
            counted.total.backward_nodes,
            flops / 1e9,
            floor_ms
        );
        println!(
            "matrix products here: {:.0} GFLOP/s float32, {:.0} GFLOP/s bfloat16 (1024 x 1024); the update takes {:.1}x its floor",
            rate_f32 / 1e9,
            rate_bf16 / 1e9,
            total_ms / floor_ms
        );
        println!(
            "operations with the most time (counted on one thread, counting's cost included):"
        );
        for o in counted.by_name.iter().take(15) {
            println!("  {:>8.1} ms {:>6} calls  {}", o.ms, o.calls, o.name);
        }
    }
    json_line(&v);
    Ok(())
}
