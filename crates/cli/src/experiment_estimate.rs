//! How long each stage of an experiment will take on this machine, measured before it
//! starts: a few updates of each kind of run the plan trains (on a replay of made-up steps
//! shaped as its worlds give them) and a few decisions of its worlds side by side (the
//! policy acting for all, then their steps), scaled by the updates and steps each stage
//! has. Evaluations are counted as if every episode ran
//! its whole budget, so their figure is an upper bound.

use std::time::Instant;

use anyhow::Result;
use indrive_agent::agent::Agent;
use indrive_agent::config::{Algo, Config, WorldModelMode};
use indrive_agent::evaluate::EVAL_WORLDS;
use indrive_agent::train::{step_worlds, WorldUse};
use indrive_world::env::{Env, Town};
use indrive_world::task::Task;

use crate::bench_preset::{replay_for, time_updates};
use crate::experiment_plan::Plan;
use crate::train_cmd::{agent_world, world_config};

/// One stage: what it runs and how long it should take here.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Stage {
    pub name: String,
    pub env_steps: u64,
    pub updates: u64,
    pub seconds: f64,
}

/// Updates a run of `steps` env steps makes at `cfg`'s train ratio after `prefill` steps
/// (as the training loop counts them).
fn updates(cfg: &Config, steps: u64, prefill: u64) -> u64 {
    let per_update = (cfg.train.batch * cfg.train.seq) as f64;
    if steps <= prefill {
        return 0;
    }
    ((steps - prefill) as f64 * cfg.train.train_ratio / per_update) as u64 + 1
}

/// Seconds of one decision of `n` worlds side by side: the policy of an untrained agent of
/// `cfg` acting for all of them in one batch, then the worlds' steps.
fn decision_seconds(
    town: &std::sync::Arc<Town>,
    cfg: &Config,
    n: usize,
    device: tch::Device,
) -> Result<f64> {
    let wcfg = world_config(cfg)?;
    let mut envs = (0..n)
        .map(|_| {
            agent_world(town, &wcfg, cfg, WorldUse::Training)
                .map(|e| Box::new(e) as Box<dyn Env + Send>)
        })
        .collect::<Result<Vec<_>>>()?;
    let mut obs: Vec<_> = envs
        .iter_mut()
        .enumerate()
        .map(|(k, e)| e.reset(k as u64))
        .collect();
    let bev = cfg.env.world.bev;
    tch::manual_seed(0);
    let agent = Agent::new(cfg, bev.frames, bev.size, device);
    let controls = agent.controls();
    let mut state = agent.wm.initial(n as i64);
    let mut prev = tch::Tensor::zeros([n as i64, 2], (tch::Kind::Float, device));
    let mut first = vec![true; n];
    let decisions = 20;
    let t = Instant::now();
    for d in 0..decisions {
        let (s, a) = agent.act(&state, &prev, &obs, &first, true, d);
        let av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(tch::Device::Cpu))?;
        let steps = step_worlds(&mut envs, &av, &obs, &controls);
        for (i, st) in steps.into_iter().enumerate() {
            let st = st?;
            first[i] = st.end.is_some();
            obs[i] = if first[i] {
                envs[i].reset((d as usize * n + i) as u64)
            } else {
                st.obs
            };
        }
        (state, prev) = (s, a);
    }
    Ok(t.elapsed().as_secs_f64() / decisions as f64)
}

/// Milliseconds per update of an agent of `cfg` (exploring, or with its world model
/// frozen as adaptation runs it).
fn update_ms(cfg: &Config, explore: bool, frozen: bool, device: tch::Device) -> Result<f64> {
    let bev = cfg.env.world.bev;
    tch::manual_seed(0);
    let mut agent = Agent::new(cfg, bev.frames, bev.size, device);
    if explore {
        agent = agent.with_explorer();
    }
    if frozen {
        agent.freeze_world_model();
    }
    let replay = replay_for(cfg)?;
    time_updates(&mut agent, &replay, 2)
}

/// The stages of `plan` for `tasks`, in the order the experiment runs them, with the
/// seconds each should take on this machine.
pub fn estimate(
    plan: &Plan,
    tasks: &[Task],
    town: &std::sync::Arc<Town>,
    device: tch::Device,
) -> Result<Vec<Stage>> {
    let xcfg = Config::build(&plan.agent_preset, Algo::Dreamerv3, &plan.sets)?;
    let v3 = Config::build(&plan.agent_preset, Algo::Dreamerv3, &plan.task_run_sets())?;
    let v2 = Config::build(&plan.agent_preset, Algo::Dreamerv2, &plan.task_run_sets())?;
    // Exploration's update: the world model, the curiosity signal, both actor-critics.
    let explore_ms = update_ms(&xcfg, true, false, device)?;
    let adapt_ms = update_ms(
        &v3,
        false,
        v3.adapt.world_model == WorldModelMode::Frozen,
        device,
    )?;
    let v3_ms = update_ms(&v3, false, false, device)?;
    let v2_ms = update_ms(&v2, false, false, device)?;
    let n = v3.train.envs.max(1);
    let step_s = decision_seconds(town, &v3, n, device)?;
    let eval_worlds = plan.eval_episodes.clamp(1, EVAL_WORLDS) as usize;
    let eval_step_s = decision_seconds(town, &v3, eval_worlds, device)?;
    let decisions = v3.env.world.episode_steps as f64 / v3.env.action_repeat.max(1) as f64;
    // Both towns, every episode at its whole budget, side by side in groups.
    let eval_s =
        2.0 * (plan.eval_episodes as f64 / eval_worlds as f64).ceil() * decisions * eval_step_s;
    let mut stages = Vec::new();
    let mut stage = |name: String, env_steps: u64, updates: u64, ms: f64, evals: f64| {
        stages.push(Stage {
            name,
            env_steps,
            updates,
            seconds: updates as f64 * ms / 1e3
                + env_steps as f64 / n as f64 * step_s
                + evals * eval_s,
        });
    };
    let x_updates = updates(&xcfg, plan.explore_steps, xcfg.train.prefill);
    stage(
        "explore".into(),
        plan.explore_steps,
        x_updates,
        explore_ms,
        1.0,
    );
    // The random driver's coverage beside it: the same steps, no updates.
    stage("coverage".into(), plan.explore_steps, 0, 0.0, 0.0);
    for task in tasks {
        let t = task.short();
        stage(
            format!("indrive-{t} (imagination)"),
            0,
            plan.offline_updates,
            adapt_ms,
            1.0,
        );
        let batch = (v3.train.batch * v3.train.seq) as u64;
        stage(
            format!("indrive-{t} (few-shot)"),
            plan.finetune_steps,
            updates(&v3, plan.finetune_steps, batch),
            adapt_ms,
            1.0,
        );
        for (key, algo) in crate::experiment_cmd::baselines(plan) {
            let (cfg, ms) = if algo == Algo::Dreamerv3 {
                (&v3, v3_ms)
            } else {
                (&v2, v2_ms)
            };
            let mut arms = vec![(key.to_string(), plan.scratch_steps())];
            if plan.baselines_at_task_steps {
                arms.push((format!("{key}-task"), plan.finetune_steps));
            }
            for (model, steps) in arms {
                stage(
                    format!("{model}-{t}"),
                    steps,
                    updates(cfg, steps, cfg.train.prefill),
                    ms,
                    1.0,
                );
            }
        }
    }
    Ok(stages)
}

/// The stages as a table, their total and what it rests on.
pub fn table(stages: &[Stage]) -> String {
    let mut s = String::from("stage                          env steps   updates   minutes\n");
    for st in stages {
        s += &format!(
            "{:<30} {:>9} {:>9} {:>9.1}\n",
            st.name,
            st.env_steps,
            st.updates,
            st.seconds / 60.0
        );
    }
    let total: f64 = stages.iter().map(|s| s.seconds).sum();
    s += &format!(
        "{:<30} {:>9} {:>9} {:>9.1}\n",
        "total (evaluations at most)",
        "",
        "",
        total / 60.0
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn updates_are_counted_as_the_training_loop_counts_them() {
        let cfg = Config::build("cpu", Algo::Dreamerv3, &[]).unwrap();
        // batch 16 x 16, train ratio 16: one update per 16 env steps after the prefill.
        assert_eq!(updates(&cfg, 5000, 5000), 0);
        assert_eq!(updates(&cfg, 5016, 5000), 2);
        assert_eq!(updates(&cfg, 21_000, 5000), 1001);
    }
}
