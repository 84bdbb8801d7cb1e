//! The learner's numbers on a fixed batch: the first update of small agents (the `cpu`
//! preset's settings with an exploration ensemble; DreamerV2 on the `tiny` preset) must
//! give the losses, returns and gradient norms in `tests/data/update_numbers.json` to
//! float tolerance. A change that is meant to compute the same update faster keeps this
//! test green; one that changes what the learner computes rewrites the file on purpose
//! (`INDRIVE_BLESS=1 cargo test -p indrive-agent --test update_numbers`).
//!
//! Only numbers computed before any weight changes in a way that a sample depends on are
//! compared: a weight that differs in its last bit can turn a categorical draw to another
//! class, after which the numbers part by percents. So the world model's numbers come from
//! an update of a learning world model, and the actor-critics' from one of a frozen world
//! model (whose reward head alone learns, which no draw depends on). Every optimiser's
//! epsilon is raised to 1e-3 here: Adam's first step is about the sign of each gradient
//! element, and where an element is within float rounding of 0 its sign is noise.

use std::collections::BTreeMap;
use std::path::PathBuf;

use indrive_agent::agent::Agent;
use indrive_agent::config::{Algo, Config};
use indrive_agent::replay::{Replay, Stored};
use indrive_agent::update::update;
use indrive_world::env::VECTOR;
use tch::Device;

/// A replay of made-up steps: views, states, actions and rewards that vary along the
/// stream, two episodes ended by an infraction and one by a stall.
fn replay(image_len: usize) -> Replay {
    let mut replay = Replay::new(2, 10_000, image_len, None).unwrap();
    for w in 0..2usize {
        for k in 0..240u32 {
            let x = ((k + 7 * w as u32) % 23) as f32 / 23.0;
            let end = matches!(k, 70 | 150 | 210);
            let mut vector = [0.0f32; VECTOR];
            for (i, v) in vector.iter_mut().enumerate() {
                *v = ((i as f32 + 1.0) * x).sin();
            }
            replay
                .add(
                    w,
                    Stored {
                        image: (0..image_len)
                            .map(|i| ((i as u32 * 3 + k) % 11) as u8)
                            .collect(),
                        vector,
                        action: [x * 2.0 - 1.0, 1.0 - x],
                        rewards: [x, -x, 0.5 * x],
                        first: k == 0 || matches!(k, 71 | 151 | 211),
                        last: end,
                        terminal: end,
                        infraction: k != 210 && end,
                    },
                )
                .unwrap();
        }
    }
    replay
}

fn numbers(
    name: &str,
    preset: &str,
    algo: Algo,
    sets: &[&str],
    explore: bool,
    frozen: bool,
) -> BTreeMap<String, f64> {
    let eps = [
        "optim.model_eps=1e-3",
        "optim.actor_eps=1e-3",
        "optim.critic_eps=1e-3",
        "explore.ensemble.eps=1e-3",
    ];
    let sets: Vec<String> = sets.iter().chain(&eps).map(|s| s.to_string()).collect();
    let cfg = Config::build(preset, algo, &sets).unwrap();
    let bev = cfg.env.world.bev;
    tch::manual_seed(0);
    let mut agent = Agent::new(&cfg, bev.frames, bev.size, Device::Cpu);
    if explore {
        agent = agent.with_explorer();
    }
    if frozen {
        agent.freeze_world_model();
    }
    let replay = replay(bev.frames * bev.size * bev.size);
    let m: BTreeMap<String, f64> = update(&mut agent, &replay, 11, 0, 0).unwrap();
    let keep = |k: &str| {
        if k.starts_with("time/") {
            false
        } else if frozen {
            !k.starts_with("wm/") || k.starts_with("wm/reward")
        } else {
            k.starts_with("wm/")
        }
    };
    let out: BTreeMap<String, f64> = m.into_iter().filter(|(k, _)| keep(k)).collect();
    for (key, v) in &out {
        assert!(v.is_finite(), "{name}: {key} = {v}");
    }
    out
}

#[test]
fn updates_compute_the_recorded_numbers() {
    // One thread: the same reductions in the same order on every run.
    tch::set_num_threads(1);
    let small = [
        "model.deter=64",
        "model.units=64",
        "model.stoch=8",
        "model.classes=8",
        "model.cnn_depth=8",
        "model.precision=float32",
        "env.world.bev.size=16",
        "env.world.bev.res=2.0",
        "train.batch=4",
        "explore.ensemble.members=3",
        "explore.task_actor_critic=true",
    ];
    let mut got = BTreeMap::new();
    for (name, preset, algo, sets, frozen) in [
        ("cpu_world_model", "cpu", Algo::Dreamerv3, &small[..], false),
        ("cpu_behaviour", "cpu", Algo::Dreamerv3, &small[..], true),
        (
            "dreamerv2_world_model",
            "tiny",
            Algo::Dreamerv2,
            &[][..],
            false,
        ),
        (
            "dreamerv2_behaviour",
            "tiny",
            Algo::Dreamerv2,
            &[][..],
            true,
        ),
    ] {
        got.insert(
            name,
            numbers(name, preset, algo, sets, preset == "cpu", frozen),
        );
    }
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/update_numbers.json");
    if std::env::var("INDRIVE_BLESS").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&got).unwrap()).unwrap();
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap();
    let want: BTreeMap<String, BTreeMap<String, f64>> = serde_json::from_str(&text).unwrap();
    for (name, values) in &got {
        let w = &want[*name];
        let (keys, recorded): (Vec<_>, Vec<_>) = (values.keys().collect(), w.keys().collect());
        assert_eq!(keys, recorded, "{name}: the metrics");
        if std::env::var("INDRIVE_SHOW").is_ok() {
            for (key, a) in values {
                let b = w[key];
                eprintln!("{name} {key}: {:.2e}", (a - b).abs() / b.abs().max(1e-2));
            }
        }
        for (key, a) in values {
            let b = w[key];
            let tol = 1e-4 * b.abs().max(1e-2);
            assert!((a - b).abs() <= tol, "{name}: {key} is {a}, recorded {b}");
        }
    }
}
