//! One update: a batch of sequences from the replay, the world model's step, then the
//! actor-critic in imagination from the batch's posterior states. The reward that
//! imagination pays is put together here, in one place: exploring, the intrinsic reward
//! (design note eq. 1 and 5); otherwise the task's reward head, with the steering
//! penalties where they are set.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use indrive_world::control::ACTION_DIM;
use indrive_world::env::VECTOR;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use crate::agent::{seed_of, Agent};
use crate::behavior::{steering_penalty, task_head_reward, EarlierSteps, ReplayTargets};
use crate::curiosity::in_mean_units;
use crate::nn::features::Features;
use crate::profile::part;
use crate::replay::{Replay, Stored};
use crate::world_model::{Batch, WorldModel};

/// The world model's batch of sequences `seqs` [B][T] for task `task`, with the real
/// rewards [B, T] (the batch's own differ under `model.penalty_by_continue`) and where
/// each step is an episode's last, [B, T].
fn batch_of(agent: &Agent, seqs: &[Vec<&Stored>], task: usize) -> (Batch, Tensor, Tensor) {
    let (b, t) = (seqs.len(), seqs[0].len());
    let mut ids = Vec::with_capacity(b * t * seqs[0][0].image.len());
    let (mut vec, mut act, mut rew, mut cont, mut first) = (vec![], vec![], vec![], vec![], vec![]);
    let mut last = Vec::with_capacity(b * t);
    // Under `model.penalty_by_continue` the reward head learns each step's reward with
    // the infraction penalty given back where it was charged; the replay value loss keeps
    // the real rewards.
    let end_penalty = agent.cfg.end_penalty();
    let mut given_back = Vec::with_capacity(b * t);
    for s in seqs {
        for (j, st) in s.iter().enumerate() {
            ids.extend_from_slice(&st.image);
            vec.extend_from_slice(&st.vector);
            act.extend_from_slice(&st.action);
            rew.push(st.rewards[task]);
            given_back.push(if st.infraction {
                end_penalty as f32
            } else {
                0.0
            });
            cont.push(if st.terminal { 0.0 } else { 1.0 });
            first.push(if j == 0 || st.first { 1.0f32 } else { 0.0 });
            // An episode's last step: so marked, or followed by another episode's first.
            let next_first = s.get(j + 1).is_some_and(|n| n.first);
            last.push(if st.last || st.terminal || next_first {
                1.0f32
            } else {
                0.0
            });
        }
    }
    let d = agent.device;
    let (bi, ti) = (b as i64, t as i64);
    let image = agent.images(&ids, bi * ti);
    let sz = image.size();
    let real_reward = Tensor::from_slice(&rew).to_device(d).reshape([bi, ti]);
    let batch = Batch {
        image: image
            .reshape([bi, ti, sz[1], sz[2], sz[3]])
            .to_kind(Kind::Float),
        vector: Tensor::from_slice(&vec)
            .to_device(d)
            .reshape([bi, ti, VECTOR as i64]),
        action: Tensor::from_slice(&act)
            .to_device(d)
            .reshape([bi, ti, ACTION_DIM]),
        reward: if end_penalty > 0.0 {
            &real_reward
                + Tensor::from_slice(&given_back)
                    .to_device(d)
                    .reshape([bi, ti])
        } else {
            real_reward.shallow_clone()
        },
        cont: Tensor::from_slice(&cont).to_device(d).reshape([bi, ti]),
        first: Tensor::from_slice(&first).to_device(d).reshape([bi, ti]),
    };
    let last = Tensor::from_slice(&last).to_device(d).reshape([bi, ti]);
    (batch, real_reward, last)
}

/// An update's metrics without its timings (`time/...`, `..._ms`): what the learner
/// computed, which two builds of the same learner give alike on the same batches.
pub fn learner_figures(m: &BTreeMap<String, f64>) -> BTreeMap<String, f64> {
    m.iter()
        .filter(|(k, _)| !k.starts_with("time/") && !k.ends_with("_ms"))
        .map(|(k, v)| (k.clone(), *v))
        .collect()
}

/// One update: a batch from the replay, the world model, then the actor-critic from the
/// batch's posterior states.
pub fn update(
    agent: &mut Agent,
    replay: &Replay,
    seed: u64,
    k: u64,
    task: usize,
) -> Result<BTreeMap<String, f64>> {
    let tc = &agent.cfg.train;
    let (b, t) = (tc.batch as usize, tc.seq as usize);
    let mut rng = ChaCha8Rng::seed_from_u64(seed_of(seed, 4, k) as u64);
    tch::manual_seed(seed_of(seed, 5, k));
    // Wall-clock of each part, so a run's metrics say where its updates spend their time.
    let mut m = BTreeMap::new();
    let (batch, real_reward, last) = part("batch", &mut m, || -> Result<_> {
        let seqs = replay
            .sample(b, t, tc.terminal_share, tc.terminal_place, &mut rng)
            .context("the replay holds no full sequence yet")?;
        Ok(batch_of(agent, &seqs, task))
    })?;
    let end_penalty = agent.cfg.end_penalty();
    let (bi, ti) = (b as i64, t as i64);
    let (wm_m, starts) = part("world_model", &mut m, || match agent.head_opt.as_mut() {
        Some(opt) => agent.wm.train_reward_head(&batch, opt),
        None => agent.wm.train_step(&batch),
    });
    m.extend(wm_m);
    let ex = agent.cfg.explore.clone();
    if let Some(x) = agent.explorer.as_mut() {
        let loss = part("curiosity", &mut m, || {
            x.curiosity.train(&starts, &batch.action, bi, ti)
        });
        m.insert("explore/curiosity_loss".into(), loss);
        let cur = &x.curiosity;
        // The signal before it is put in units of its mean: how much the members still
        // disagree over the imagined steps.
        let raw = std::cell::Cell::new(f64::NAN);
        // Design note eq. 1 and 5: r = alpha r_ext + (1 - alpha) r_int + steering penalty,
        // with r_int in units of its mean over the imagined batch.
        let reward = |wm: &WorldModel, before: &Features, a: &Tensor, after: &Features| {
            let r_int = cur.reward(before, a, after);
            let (r_int, mean) = in_mean_units(&r_int);
            raw.set(mean);
            let r_int = r_int * ex.ensemble.scale;
            let steer = steering_penalty(a, ex.steer_delta, ex.steer_penalty);
            let mut r = r_int * (1.0 - ex.alpha) + steer;
            if ex.alpha > 0.0 {
                r += task_head_reward(wm, after, end_penalty) * ex.alpha;
            }
            r
        };
        // Imagination starts where the task actor-critic's do (`imag_last`), so that the
        // two actor-critics of one update see the same states.
        let n = agent.cfg.actor_critic.imag_last;
        let cut_starts = (n > 0 && n < ti).then(|| starts.last_steps(bi, ti, n));
        let xstarts = cut_starts.as_ref().unwrap_or(&starts);
        let ac_m = part("explore_actor_critic", &mut m, || {
            x.ac.train(&agent.wm, xstarts, &reward)
        });
        for (k, v) in ac_m {
            m.insert(k.replace("ac/", "explore/"), v);
        }
        m.insert("explore/intrinsic_raw".into(), raw.get());
        if !ex.task_actor_critic {
            return Ok(m);
        }
    }
    // The task's reward: the reward head, plus the steering penalty where one is set.
    let (delta, penalty) = (
        agent.cfg.actor_critic.steer_delta,
        agent.cfg.actor_critic.steer_penalty,
    );
    let task_reward = |wm: &WorldModel, _before: &Features, a: &Tensor, after: &Features| {
        let mut r = task_head_reward(wm, after, end_penalty);
        if penalty > 0.0 {
            r += steering_penalty(a, delta, penalty);
        }
        r
    };
    // The replay value loss's rewards are shaped as imagination's: the penalty of the
    // steer that led to each step.
    let replay_reward = if penalty > 0.0 {
        &real_reward + steering_penalty(&batch.action, delta, penalty)
    } else {
        real_reward.shallow_clone()
    };
    let mut targets = ReplayTargets {
        reward: replay_reward,
        terminal: 1.0 - &batch.cont,
        last,
        earlier: None,
    };
    // Imagination from the last states of each sequence only (`imag_last`): the starts
    // and what the replay says about them, cut alike; the replay value loss keeps the
    // steps before them apart, to run along the whole sequences.
    let n = agent.cfg.actor_critic.imag_last;
    let starts = if n > 0 && n < ti {
        let (cut, before) = (
            |x: &Tensor| x.narrow(1, ti - n, n),
            |x: &Tensor| x.narrow(1, 0, ti - n),
        );
        let earlier = (agent.cfg.actor_critic.replay_value > 0.0).then(|| EarlierSteps {
            feat: starts
                .steps(bi, ti, 0, ti - n)
                .feat()
                .reshape([bi, ti - n, -1])
                .detach(),
            reward: before(&targets.reward),
            terminal: before(&targets.terminal),
            last: before(&targets.last),
        });
        targets = ReplayTargets {
            reward: cut(&targets.reward),
            terminal: cut(&targets.terminal),
            last: cut(&targets.last),
            earlier,
        };
        starts.last_steps(bi, ti, n)
    } else {
        starts
    };
    let ac_m = part("actor_critic", &mut m, || {
        agent
            .ac
            .train_with_replay(&agent.wm, &starts, &task_reward, Some(&targets))
    });
    m.extend(ac_m);
    Ok(m)
}

#[cfg(test)]
mod tests {
    use indrive_world::env::padded_vector;
    use tch::Device;

    use super::*;
    use crate::config::Config;

    /// One update of a tiny agent on a replay of made-up steps, with `sets` on top.
    fn one_update(sets: &[&str]) -> BTreeMap<String, f64> {
        one_update_of(sets, false)
    }

    /// `one_update`, with the explorer (the ensemble and the exploration actor-critic)
    /// where `explore`.
    fn one_update_of(sets: &[&str], explore: bool) -> BTreeMap<String, f64> {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let cfg = Config::build("tiny", crate::config::Algo::Dreamerv3, &sets).unwrap();
        tch::manual_seed(0);
        let mut agent = Agent::new(&cfg, 1, 16, Device::Cpu);
        if explore {
            agent = agent.with_explorer();
        }
        let image_len = 16 * 16;
        let mut replay = Replay::new(1, 1000, image_len, None).unwrap();
        for k in 0..200u32 {
            let x = (k % 17) as f32 / 17.0;
            replay
                .add(
                    0,
                    Stored {
                        image: (0..image_len)
                            .map(|i| ((i as u32 + k) % 11) as u8)
                            .collect(),
                        vector: padded_vector(&[
                            x,
                            -x,
                            0.5,
                            0.0,
                            0.3 * x,
                            -0.1,
                            0.2,
                            30.0 - 20.0 * x,
                            5.0 * x,
                        ]),
                        action: [x * 2.0 - 1.0, 1.0 - x],
                        rewards: [x, 0.0, x],
                        first: k == 0,
                        last: false,
                        terminal: false,
                        infraction: false,
                    },
                )
                .unwrap();
        }
        update(&mut agent, &replay, 3, 1, 0).unwrap()
    }

    #[test]
    fn under_penalty_by_continue_the_reward_head_learns_the_reward_without_the_penalty() {
        let _torch = crate::torch_serial();
        // One sequence: a drive, a crash (an infraction: reward -50 + 0.3 with the
        // preset's penalty 50), a new episode, a stall's end (no penalty: 0.2).
        let step = |r: f32, first: bool, terminal: bool, infraction: bool| Stored {
            image: vec![0; 16 * 16],
            vector: [0.0; VECTOR],
            action: [0.0, 0.5],
            rewards: [r, 0.0, r],
            first,
            last: terminal,
            terminal,
            infraction,
        };
        let steps = [
            step(0.5, false, false, false),
            step(-49.7, false, true, true),
            step(0.0, true, false, false),
            step(0.2, false, true, false),
        ];
        let seqs = vec![steps.iter().collect::<Vec<_>>()];
        let rewards = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            let cfg = Config::build("tiny", crate::config::Algo::Dreamerv3, &sets).unwrap();
            let agent = Agent::new(&cfg, 1, 16, Device::Cpu);
            let (batch, real, last) = batch_of(&agent, &seqs, 0);
            let v = |t: &Tensor| Vec::<f32>::try_from(t.reshape([-1])).unwrap();
            (v(&batch.reward), v(&real), v(&last))
        };
        let pen = "env.world.rewards.infraction_penalty=50";
        let (head, real, last) = rewards(&[pen, "model.penalty_by_continue=true"]);
        assert_eq!(real, vec![0.5, -49.7, 0.0, 0.2]);
        // The penalty given back where it was charged, and nowhere else.
        let want = [0.5, 0.3, 0.0, 0.2];
        for (h, w) in head.iter().zip(want) {
            assert!((h - w).abs() < 1e-5, "{head:?}");
        }
        assert_eq!(last, vec![0.0, 1.0, 0.0, 1.0]);
        // DreamerV3's way: the head learns the real rewards.
        let (head, real, _) = rewards(&[pen]);
        assert_eq!(head, real);
    }

    #[test]
    fn imagining_from_the_last_states_leaves_the_world_model_as_it_was() {
        let _torch = crate::torch_serial();
        let all = one_update(&[]);
        let last = one_update(&["actor_critic.imag_last=2"]);
        // The world model learnt from the same whole batch either way.
        for k in ["wm/image", "wm/reward", "wm/kl_dyn", "wm/grad_norm"] {
            assert_eq!(all[k], last[k], "{k}");
        }
        // Imagination started from other states: its returns differ.
        assert!(last["ac/return"].is_finite());
        assert_ne!(all["ac/return"], last["ac/return"]);
    }

    #[test]
    fn gathering_over_the_one_hot_state_leaves_an_updates_numbers_as_they_were() {
        let _torch = crate::torch_serial();
        use crate::nn::features::{gathered_products, set_gather};
        // The tiny preset's horizon is 8. Through the dynamics only the actor's inputs are
        // stopped: it gathers at each step. Under REINFORCE (the cpu preset's) the
        // dynamics' input and every head over the imagined states gather as well, and
        // exploring, the ensemble's members.
        let reinforce = "actor_critic.actor_grad=reinforce";
        for (sets, explore, at_least) in [
            (vec![], false, 8),
            (vec![reinforce], false, 8 + 8 + 3),
            (vec![reinforce], true, 2 * (8 + 8 + 2) + 2),
        ] {
            set_gather(false);
            let before = gathered_products();
            let whole = one_update_of(&sets, explore);
            assert_eq!(gathered_products(), before, "the whole products only");
            set_gather(true);
            let gathered = one_update_of(&sets, explore);
            let n = gathered_products() - before;
            assert!(n >= at_least, "{sets:?}, exploring {explore}: {n} gathered");
            assert!(gathered.contains_key("ac/return"));
            assert_eq!(explore, gathered.contains_key("explore/curiosity_loss"));
            for (k, v) in &learner_figures(&whole) {
                let g = gathered[k];
                assert!(
                    (v - g).abs() <= 1e-4 * v.abs().max(1.0),
                    "{k}: {v} with the whole products, {g} gathered"
                );
            }
        }
    }
}
