//! The episode that `python/tests/test_parity.py` replays through the Python binding: the
//! world under fixed actions, step by step, as the Rust API gives it. The file is checked
//! in; this test fails when the world's behaviour and the file part (`INDRIVE_BLESS=1`
//! rewrites it), so the Python test always compares against the Rust of the same commit.

use std::path::PathBuf;

use indrive_world::control::Controls;
use indrive_world::env::{DrivingEnv, Env, Observation, Town, WorldConfig};
use indrive_world::map::towns;
use serde_json::{json, Value};

/// A checksum of a view that numpy computes alike: the sum of each byte times
/// (its index mod 65521, plus 1), wrapping at 2^64.
fn view_sum(bev: &[u8]) -> u64 {
    bev.iter().enumerate().fold(0u64, |acc, (i, &v)| {
        acc.wrapping_add(v as u64 * (i as u64 % 65521 + 1))
    })
}

fn observed(o: &Observation) -> Value {
    json!({ "view_sum": view_sum(&o.bev).to_string(), "vector": o.vector.to_vec() })
}

/// The actions: a weave of the steering and a pull on the throttle that lets off and
/// brakes, so that the episode turns, speeds up and slows down.
fn action(t: usize) -> [f32; 2] {
    let steer = [0.0f32, 0.04, 0.08, 0.04, 0.0, -0.04, -0.08, -0.04][(t / 5) % 8];
    let accel = [0.8f32, 0.8, 0.8, 0.3, -0.4, 0.6][(t / 20) % 6];
    [steer, accel]
}

fn trace() -> Value {
    let settings = json!({
        "map": "town-seen", "task": "lf", "density": "moderate", "weather": "clear",
        "image": 64, "frames": 2, "meters_per_pixel": 0.25, "episode_steps": 300,
        "cruise_speed": 0.0,
    });
    let mut cfg = WorldConfig {
        episode_steps: 300,
        ..WorldConfig::default()
    };
    cfg.bev.size = 64;
    cfg.bev.frames = 2;
    let town = Town::new(towns::load("town-seen").unwrap(), cfg.bev.res);
    let mut env = DrivingEnv::new(town, cfg).unwrap();
    let controls = Controls::pedals();
    let seed = 42u64;
    let first = env.reset(seed);
    let mut speed = first.vector[0];
    let mut steps = Vec::new();
    for t in 0.. {
        let a = action(t);
        let s = env.step(&controls.action(&a, &[speed])).unwrap();
        speed = s.obs.vector[0];
        steps.push(json!({
            "action": a.to_vec(),
            "observation": observed(&s.obs),
            "rewards": { "lf": s.rewards.lf, "ca": s.rewards.ca, "lfca": s.rewards.lfca },
            "terminated": s.terminated,
            "truncated": s.truncated,
            "end": s.end.map(|e| e.name()),
        }));
        if s.end.is_some() {
            break;
        }
    }
    json!({ "settings": settings, "seed": seed, "first": observed(&first), "steps": steps })
}

#[test]
fn the_python_bindings_trace_is_this_worlds_episode() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../python/tests/data/trace.json");
    let text = serde_json::to_string_pretty(&trace()).unwrap() + "\n";
    if std::env::var("INDRIVE_BLESS").is_ok_and(|v| v == "1") {
        std::fs::write(&path, &text).unwrap();
    }
    let stored = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        stored == text,
        "{} differs from the world's episode; rewrite it with INDRIVE_BLESS=1 cargo test -p \
         indrive-world --test python_trace",
        path.display()
    );
    let steps = serde_json::from_str::<Value>(&stored).unwrap()["steps"]
        .as_array()
        .unwrap()
        .len();
    assert!(steps > 50, "the episode should last a while: {steps} steps");
}
