//! The model's dreams: open-loop predictions beside what really happened. The model
//! observes a few steps of an episode, then imagines the rest from the actions the policy
//! really took, without seeing the observations; both are decoded to class ids.

use anyhow::Result;
use indrive_world::env::Env;
use indrive_world::sensor::classes::NUM_CLASSES;
use tch::{Device, Kind, Tensor};

use crate::train::{Agent, ACTION_DIM};

/// (real, dreamed) latest frames of one episode: `context` observed steps, then up to
/// `horizon` imagined ones.
pub fn dream(
    agent: &Agent,
    env: &mut dyn Env,
    seed: u64,
    context: usize,
    horizon: usize,
) -> Result<Vec<(Vec<u8>, Vec<u8>)>> {
    let _g = tch::no_grad_guard();
    tch::manual_seed(seed as i64);
    let spec = env.spec();
    let px = spec.size * spec.size;
    let mut obs = env.reset(seed);
    let mut state = agent.wm.initial(1);
    let mut prev = Tensor::zeros([1, ACTION_DIM], (Kind::Float, agent.device));
    let mut first = true;
    let mut dreamed_state = None;
    let mut out = Vec::new();
    for k in 0..context + horizon {
        let (s, a) = agent.act(&state, &prev, std::slice::from_ref(&obs), &[first], true);
        first = false;
        let av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu))?;
        if k >= context {
            // Predict this observation from the previous (dreamed) state and the action
            // that led here; the dream starts from the last posterior before it.
            let ds = dreamed_state.get_or_insert_with(|| state.copy());
            let (next, _) = agent.wm.img_step(ds, &prev);
            let img = agent.wm.decode_image(&next.feat());
            // The latest frame's channels, the most likely class per pixel.
            let c = NUM_CLASSES as i64;
            let last = img
                .narrow(1, (spec.frames as i64 - 1) * c, c)
                .argmax(1, false)
                .to_kind(Kind::Uint8);
            let ids = Vec::<u8>::try_from(last.flatten(0, -1).to_device(Device::Cpu))?;
            let real = obs.bev[obs.bev.len() - px..].to_vec();
            out.push((real, ids));
            *ds = next;
        }
        let step = env.step(&agent.controls().action(&av, obs.vector[0] as f64))?;
        state = s;
        prev = a;
        obs = step.obs;
        if step.end.is_some() {
            break;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, Config};
    use crate::toy::{CentreEnv, SIZE};

    #[test]
    fn dreams_come_in_pairs_of_frames() {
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
