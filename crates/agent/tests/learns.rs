//! End to end: a tiny DreamerV3 learns the toy task, and a resumed run continues exactly.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use indrive_agent::agent::Agent;
use indrive_agent::config::{Algo, Config};
use indrive_agent::evaluate::evaluate;
use indrive_agent::toy::CentreEnv;
use indrive_agent::train::{train, Silent, TrainOptions, WorldUse};
use indrive_world::env::Env;
use indrive_world::task::Task;
use tch::Device;

fn cfg(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::build("tiny", Algo::Dreamerv3, &sets).unwrap()
}

fn make(_: WorldUse) -> anyhow::Result<Box<dyn Env + Send>> {
    Ok(Box::new(CentreEnv::default()))
}

/// torch's random generator is one per process and training reseeds it from its counters;
/// tests running side by side would reseed it under each other and make every outcome a
/// matter of thread timing. They take turns instead, so each run of a test is the same.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

/// An exploration run of `c` in `dir` up to `steps` env steps.
fn explore(
    c: &Config,
    dir: &std::path::Path,
    steps: u64,
    resume: bool,
) -> indrive_agent::train::Summary {
    let opts = TrainOptions {
        task: Task::LaneFollowing,
        steps,
        logdir: dir.to_path_buf(),
        resume,
        progress: Silent::shared(),
        explore: true,
        init: None,
    };
    train(
        c,
        &make,
        &opts,
        Device::Cpu,
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap()
}

fn logdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("indrive-learns-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn tiny_dreamer_improves_the_return() {
    let _turn = serial();
    tch::set_num_threads(2);
    let c = cfg(&["train.envs=4", "train.eval_episodes=0", "train.prefill=400"]);
    // The untrained policy's return, measured the same way as the trained one's.
    let before = {
        tch::manual_seed(0);
        let agent = Agent::new(&c, 1, 16, Device::Cpu);
        let mut env = CentreEnv::default();
        evaluate(&agent, &mut env, Task::LaneFollowing, 20, 7, &mut |_, _| {})
            .unwrap()
            .mean_return
    };
    let dir = logdir("improves");
    let opts = TrainOptions {
        task: Task::LaneFollowing,
        steps: 4000,
        logdir: dir.clone(),
        resume: false,
        progress: Silent::shared(),
        explore: false,
        init: None,
    };
    let s = train(
        &c,
        &make,
        &opts,
        Device::Cpu,
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    assert!(s.updates > 500, "{} updates", s.updates);
    // Every training episode's end is counted once, in the first log row after it; a row's
    // `episodes` counts those begun, the 4 under way among them.
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let rows: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let ended: u64 = rows
        .iter()
        .flat_map(|r| r.as_object().unwrap().iter())
        .filter(|(k, _)| k.starts_with("train/end/"))
        .map(|(_, v)| v.as_u64().unwrap())
        .sum();
    let last = rows.iter().rev().find(|r| r["episodes"].is_u64()).unwrap();
    assert_eq!(Some(ended + 4), last["episodes"].as_u64());
    // Evaluate the saved agent.
    let mut agent = Agent::new(&c, 1, 16, Device::Cpu);
    let named = tch::Tensor::read_safetensors(dir.join("checkpoint.safetensors"))
        .unwrap()
        .into_iter()
        .collect();
    agent.load_tensors(&named, "checkpoint").unwrap();
    let mut env = CentreEnv::default();
    let after = evaluate(&agent, &mut env, Task::LaneFollowing, 20, 7, &mut |_, _| {})
        .unwrap()
        .mean_return;
    eprintln!(
        "return before {before:.1}, after {after:.1} ({} updates in {:.0} s)",
        s.updates, s.seconds
    );
    assert!(
        after > before + 10.0,
        "return before {before:.1}, after {after:.1}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn resume_continues_counters_replay_and_weights() {
    let _turn = serial();
    tch::set_num_threads(2);
    let c = cfg(&[
        "train.envs=2",
        "train.eval_episodes=0",
        "train.prefill=200",
        "train.train_ratio=16.0",
    ]);
    let dir = logdir("resume");
    let run = |steps: u64, resume: bool, stop: bool| {
        let opts = TrainOptions {
            task: Task::LaneFollowing,
            steps,
            logdir: dir.clone(),
            resume,
            progress: Silent::shared(),
            explore: false,
            init: None,
        };
        train(
            &c,
            &make,
            &opts,
            Device::Cpu,
            Arc::new(AtomicBool::new(stop)),
        )
        .unwrap()
    };
    let a = run(400, false, false);
    assert_eq!((a.env_steps, a.resumed_from_step), (400, 0));
    let saved = tch::Tensor::read_safetensors(dir.join("checkpoint.safetensors")).unwrap();
    // A second start without --resume refuses to overwrite the run.
    let opts = TrainOptions {
        task: Task::LaneFollowing,
        steps: 500,
        logdir: dir.clone(),
        resume: false,
        progress: Silent::shared(),
        explore: false,
        init: None,
    };
    assert!(train(
        &c,
        &make,
        &opts,
        Device::Cpu,
        Arc::new(AtomicBool::new(false))
    )
    .is_err());
    // A stop requested at once (Ctrl-C) writes the learner's state back untouched.
    let b = run(800, true, true);
    assert_eq!(
        (b.env_steps, b.resumed_from_step, b.updates),
        (400, 400, a.updates)
    );
    let again = tch::Tensor::read_safetensors(dir.join("checkpoint.safetensors")).unwrap();
    let saved: std::collections::HashMap<_, _> = saved.into_iter().collect();
    for (k, t) in again {
        // The episode counter moves on: a resume starts fresh episodes in every world.
        if k == "counters" {
            continue;
        }
        let s = &saved[&k];
        assert!(
            t.to_kind(tch::Kind::Double)
                .allclose(&s.to_kind(tch::Kind::Double), 0.0, 0.0, false),
            "{k} changed across a resume"
        );
    }
    let c2 = run(800, true, false);
    assert_eq!((c2.env_steps, c2.resumed_from_step), (800, 400));
    assert!(
        c2.updates > a.updates,
        "updates continue from the saved count"
    );
    // What the worlds keep over a run (here each world's step count) went on across the
    // resumes: 400 steps of each of the 2 worlds.
    let done: std::collections::HashMap<_, _> =
        tch::Tensor::read_safetensors(dir.join("checkpoint.safetensors"))
            .unwrap()
            .into_iter()
            .collect();
    for i in 0..2 {
        let bytes = Vec::<u8>::try_from(&done[&format!("world/{i}")]).unwrap();
        assert_eq!(
            u64::from_le_bytes(bytes.try_into().unwrap()),
            400,
            "world {i}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn exploration_trains_the_ensemble_and_resumes() {
    let _turn = serial();
    tch::set_num_threads(2);
    let c = cfg(&[
        "train.envs=2",
        "train.eval_episodes=0",
        "train.prefill=200",
        "train.train_ratio=32.0",
        "explore.collect_chunk=100",
        "explore.ensemble.members=3",
    ]);
    let dir = logdir("explore");
    let run = |steps: u64, resume: bool| explore(&c, &dir, steps, resume);
    let a = run(600, false);
    assert!(a.updates > 50);
    let named: std::collections::HashMap<String, tch::Tensor> =
        tch::Tensor::read_safetensors(dir.join("checkpoint.safetensors"))
            .unwrap()
            .into_iter()
            .collect();
    assert!(
        named.keys().any(|k| k.starts_with("ens/")) && named.keys().any(|k| k.starts_with("xac/"))
    );
    // The ensemble learned: its loss, logged every 100 steps, fell.
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let losses: Vec<f64> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["explore/curiosity_loss"].as_f64())
        .collect();
    assert!(
        losses.len() >= 2 && losses.last().unwrap() < losses.first().unwrap(),
        "{losses:?}"
    );
    let b = run(800, true);
    assert_eq!((b.env_steps, b.resumed_from_step), (800, 600));
    std::fs::remove_dir_all(&dir).ok();
}

/// The variables of a checkpoint under `prefix/`, by name.
fn vars(dir: &std::path::Path, prefix: &str) -> Vec<(String, tch::Tensor)> {
    let mut v: Vec<(String, tch::Tensor)> =
        tch::Tensor::read_safetensors(dir.join("checkpoint.safetensors"))
            .unwrap()
            .into_iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn adaptation_learns_the_reward_head_with_the_world_model_frozen() {
    let _turn = serial();
    tch::set_num_threads(2);
    let sets = [
        "train.eval_episodes=0",
        "train.prefill=200",
        "explore.collect_chunk=100",
        "explore.ensemble.members=2",
        "explore.signal=rnd",
        "adapt.offline_updates=20",
        "train.train_ratio=16.0",
    ];
    let c = cfg(&sets);
    let xdir = logdir("adapt-explore");
    let stop = || Arc::new(AtomicBool::new(false));
    let opts = TrainOptions {
        task: Task::LaneFollowing,
        steps: 400,
        logdir: xdir.clone(),
        resume: false,
        progress: Silent::shared(),
        explore: true,
        init: None,
    };
    train(&c, &make, &opts, Device::Cpu, stop()).unwrap();
    // Zero task steps: the updates in imagination on the exploration data only.
    let fdir = logdir("adapt-fine");
    let mut fopts = TrainOptions {
        steps: 0,
        logdir: fdir.clone(),
        explore: false,
        init: Some(xdir.clone()),
        ..opts.clone()
    };
    let s = train(&c, &make, &fopts, Device::Cpu, stop()).unwrap();
    assert_eq!((s.env_steps, s.updates), (0, 0));
    let ac_updates = |d: &std::path::Path| {
        let v = vars(d, "ac_updates");
        i64::try_from(&v[0].1.get(0)).unwrap()
    };
    // Exploration trained a task actor-critic for lane following in imagination:
    // adaptation to that task goes on from it.
    let explored = ac_updates(&xdir);
    assert!(explored > 0);
    assert_eq!(
        ac_updates(&fdir),
        explored + 20,
        "the task actor-critic went on from exploration's and learnt offline"
    );
    // Another task starts from a new actor-critic.
    let cdir = logdir("adapt-ca");
    let copts = TrainOptions {
        task: Task::CollisionAvoidance,
        logdir: cdir.clone(),
        ..fopts.clone()
    };
    train(&c, &make, &copts, Device::Cpu, stop()).unwrap();
    assert_eq!(ac_updates(&cdir), 20, "a new actor-critic for another task");
    std::fs::remove_dir_all(&cdir).ok();
    // Then task steps: the reward head learns, every other part of the model stays.
    fopts.steps = 300;
    fopts.resume = true;
    let s = train(&c, &make, &fopts, Device::Cpu, stop()).unwrap();
    assert!(s.updates > 0 && ac_updates(&fdir) > 20);
    let (before, after) = (vars(&xdir, "wm/"), vars(&fdir, "wm/"));
    assert_eq!(before.len(), after.len());
    let (mut head_moved, mut others) = (false, 0);
    for ((k, a), (k2, b)) in before.iter().zip(&after) {
        assert_eq!(k, k2);
        if k.starts_with("wm/reward.") {
            head_moved |= !a.equal(b);
        } else {
            assert!(a.equal(b), "{k} changed with the world model frozen");
            others += 1;
        }
    }
    assert!(head_moved && others > 10);
    // Trained instead of frozen: the rest of the model moves too.
    let tdir = logdir("adapt-trained");
    let c2 = cfg(&[&sets[..], &["adapt.world_model=trained"]].concat());
    let topts = TrainOptions {
        steps: 300,
        logdir: tdir.clone(),
        resume: false,
        ..fopts.clone()
    };
    train(&c2, &make, &topts, Device::Cpu, stop()).unwrap();
    let moved = vars(&xdir, "wm/gru")
        .iter()
        .zip(vars(&tdir, "wm/gru"))
        .any(|((_, a), (_, b))| !a.equal(&b));
    assert!(moved, "a trained world model learns on");
    for d in [xdir, fdir, tdir] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn training_and_evaluation_worlds_are_asked_for_as_such() {
    let _turn = serial();
    tch::set_num_threads(2);
    let c = cfg(&[
        "train.envs=2",
        "train.eval_episodes=3",
        "train.eval_every=200",
        "train.prefill=200",
    ]);
    let asked = std::sync::Mutex::new(Vec::new());
    let make_logged = |purpose: WorldUse| {
        asked.lock().unwrap().push(purpose);
        make(purpose)
    };
    let dir = logdir("purposes");
    let opts = TrainOptions {
        task: Task::LaneFollowing,
        steps: 200,
        logdir: dir.clone(),
        resume: false,
        progress: Silent::shared(),
        explore: false,
        init: None,
    };
    train(
        &c,
        &make_logged,
        &opts,
        Device::Cpu,
        Arc::new(AtomicBool::new(false)),
    )
    .unwrap();
    // Two worlds to train in, then three side by side for the evaluation at step 200.
    use WorldUse::{Evaluation, Training};
    assert_eq!(
        *asked.lock().unwrap(),
        [Training, Training, Evaluation, Evaluation, Evaluation]
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// In-run evaluations measure and leave the learning alone: they step their own worlds, and
/// every draw of training reseeds torch's generator from its own counters, so a run with
/// evaluations ends with the same weights as one without (`presets/experiment/quick.toml`
/// turns them on as a measurement).
#[test]
fn in_run_evaluations_leave_the_training_unchanged() {
    let _turn = serial();
    tch::set_num_threads(2);
    let run = |episodes: &str, name: &str| {
        let eval = format!("train.eval_episodes={episodes}");
        let c = cfg(&[
            "train.envs=2",
            &eval,
            "train.eval_every=100",
            "train.prefill=200",
        ]);
        let dir = logdir(name);
        let opts = TrainOptions {
            task: Task::LaneFollowing,
            steps: 300,
            logdir: dir.clone(),
            resume: false,
            progress: Silent::shared(),
            explore: false,
            init: None,
        };
        let summary = train(
            &c,
            &make,
            &opts,
            Device::Cpu,
            Arc::new(AtomicBool::new(false)),
        );
        assert!(summary.unwrap().updates > 0, "the run trains");
        dir
    };
    let (with, without) = (run("2", "evals-on"), run("0", "evals-off"));
    let metrics = std::fs::read_to_string(with.join("metrics.jsonl")).unwrap();
    assert!(
        metrics.contains("\"eval\""),
        "the run with evaluations evaluated"
    );
    let (a, b) = (vars(&with, ""), vars(&without, ""));
    assert_eq!(a.len(), b.len());
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x.equal(y), "{name} differs with in-run evaluations");
    }
    for d in [with, without] {
        std::fs::remove_dir_all(&d).ok();
    }
}

#[test]
fn after_the_prefill_every_exploration_decision_is_the_policys_own() {
    let _turn = serial();
    tch::set_num_threads(2);
    let c = cfg(&[
        "train.envs=2",
        "train.eval_episodes=0",
        "train.prefill=200",
        "train.log_every=100",
    ]);
    let dir = logdir("own-decisions");
    let run = |steps: u64, resume: bool| explore(&c, &dir, steps, resume);
    // Stopped after the prefill and resumed: the count goes on from the checkpoint.
    assert_eq!(run(300, false).overridden_decisions, 0);
    let s = run(500, true);
    assert_eq!((s.env_steps, s.overridden_decisions), (500, 0));
    // Every log row says so, from the first.
    let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    let counts: Vec<u64> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|r| r["overridden_decisions"].as_u64())
        .collect();
    assert_eq!(counts, vec![0; 5]);
    std::fs::remove_dir_all(&dir).ok();
}
