//! One greedy episode, decision by decision, for the tools that look inside the model
//! while the policy drives (dreams, the acceleration probe).

use anyhow::Result;
use indrive_world::env::{Env, Observation};
use indrive_world::task::EndCause;
use tch::{Device, Kind, Tensor};

use indrive_world::control::ACTION_DIM;

use crate::agent::Agent;
use crate::world_model::State;

/// What `greedy_episode` shows of each decision, before the world steps.
pub struct Decision<'a> {
    /// Decisions before this one in the episode.
    pub k: usize,
    /// The posterior state after observing `obs`.
    pub state: &'a State,
    /// The greedy action taken from it [1, A].
    pub action: &'a Tensor,
    pub obs: &'a Observation,
}

/// Runs one episode of `env` from `seed` with the greedy policy, at most `max` decisions;
/// `each` sees every decision and may stop the episode by returning false. Returns the
/// decisions taken and how the episode ended (None: stopped by `max` or by `each`).
pub fn greedy_episode(
    agent: &Agent,
    env: &mut dyn Env,
    seed: u64,
    max: usize,
    each: &mut dyn FnMut(&Decision) -> Result<bool>,
) -> Result<(usize, Option<EndCause>)> {
    let _g = tch::no_grad_guard();
    let controls = agent.controls();
    let mut obs = env.reset(seed);
    let mut state = agent.wm.initial(1);
    let mut prev = Tensor::zeros([1, ACTION_DIM], (Kind::Float, agent.device));
    for k in 0..max {
        let (s, a) = agent.act(
            &state,
            &prev,
            std::slice::from_ref(&obs),
            &[k == 0],
            true,
            k as u64,
        );
        let go_on = each(&Decision {
            k,
            state: &s,
            action: &a,
            obs: &obs,
        })?;
        if !go_on {
            return Ok((k, None));
        }
        let av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu))?;
        let step = env.step(&controls.action(&av, &obs.vector))?;
        state = s;
        prev = a;
        obs = step.obs;
        if step.end.is_some() {
            return Ok((k + 1, step.end));
        }
    }
    Ok((max, None))
}
