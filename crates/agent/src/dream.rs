//! The model's dreams: open-loop predictions beside what really happened. The model
//! observes a few steps of an episode, then imagines the rest from the actions the policy
//! really took, without seeing the observations; both are decoded to class ids.

use anyhow::Result;
use indrive_world::env::Env;
use indrive_world::sensor::classes::NUM_CLASSES;
use tch::{Device, Kind, Tensor};

use crate::agent::Agent;
use crate::episode::greedy_episode;
use crate::world_model::State;

/// (real, dreamed) latest frames of one episode: `context` observed steps, then up to
/// `horizon` imagined ones.
pub fn dream(
    agent: &Agent,
    env: &mut dyn Env,
    seed: u64,
    context: usize,
    horizon: usize,
) -> Result<Vec<(Vec<u8>, Vec<u8>)>> {
    tch::manual_seed(seed as i64);
    let spec = env.spec();
    let px = spec.size * spec.size;
    // The dream's state, and the previous decision's posterior and action: the dream
    // starts from the last posterior before it and is fed the actions really taken.
    let mut dreamed: Option<State> = None;
    let mut before: Option<(State, Tensor)> = None;
    let mut out = Vec::new();
    greedy_episode(agent, env, seed, context + horizon, &mut |d| {
        if let (true, Some((prev_state, prev_action))) = (d.k >= context, &before) {
            let ds = dreamed.get_or_insert_with(|| prev_state.copy());
            let (next, _) = agent.wm.img_step(ds, prev_action);
            let img = agent.wm.decode_image(&next.feat());
            // The latest frame's channels, the most likely class per pixel.
            let c = NUM_CLASSES as i64;
            let last = img
                .narrow(1, (spec.frames as i64 - 1) * c, c)
                .argmax(1, false)
                .to_kind(Kind::Uint8);
            let ids = Vec::<u8>::try_from(last.flatten(0, -1).to_device(Device::Cpu))?;
            out.push((d.obs.bev[d.obs.bev.len() - px..].to_vec(), ids));
            *ds = next;
        }
        before = Some((d.state.copy(), d.action.shallow_clone()));
        Ok(true)
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, Config};
    use crate::toy::{CentreEnv, SIZE};

    #[test]
    fn dreams_come_in_pairs_of_frames() {
        let _torch = crate::torch_serial();
        tch::manual_seed(0);
        let cfg = Config::build("tiny", Algo::Dreamerv3, &[]).unwrap();
        let agent = Agent::new(&cfg, 1, SIZE, Device::Cpu);
        let mut env = CentreEnv::default();
        let pairs = dream(&agent, &mut env, 3, 5, 20).unwrap();
        // 40-step episodes: all 20 imagined steps fit after the 5 observed ones.
        assert_eq!(pairs.len(), 20);
        for (real, dreamed) in &pairs {
            assert_eq!((real.len(), dreamed.len()), (SIZE * SIZE, SIZE * SIZE));
            assert!(dreamed.iter().all(|&c| (c as usize) < NUM_CLASSES));
        }
        // The real frames show the car (class ego) in every one.
        assert!(pairs.iter().all(|(r, _)| r.contains(&5)));
    }
}
