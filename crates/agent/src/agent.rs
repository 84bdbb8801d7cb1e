//! The agent: the world model, the task actor-critic and, exploring, the explorer, with
//! what turns observations into tensors and how the policy acts for a batch of worlds.

use indrive_world::control::{Controls, ACTION_DIM};
use indrive_world::env::{Observation, VECTOR};
use indrive_world::sensor::classes::NUM_CLASSES;
use indrive_world::task::Task;
use tch::{Device, Kind, Tensor};

use crate::behavior::ActorCritic;
use crate::config::Config;
use crate::curiosity::Curiosity;
use crate::nn::optim::Adam;
use crate::world_model::{Shapes, State, WorldModel};

/// A seed for torch's generator or a ChaCha stream from a run's seed, a salt that tells
/// the draws' purposes apart (weights, resets, acting, updates, ...) and a counter.
pub(crate) fn seed_of(base: u64, salt: u64, k: u64) -> i64 {
    (base.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ k) as i64
        & i64::MAX
}

/// The replay's reward index of `task` (`Stored::rewards` holds every task's).
pub(crate) fn task_index(task: Task) -> usize {
    match task {
        Task::LaneFollowing => 0,
        Task::CollisionAvoidance => 1,
        Task::Both => 2,
    }
}

/// Phase 1's extra parts: the intrinsic signal (the disagreement ensemble, or RND / ICM)
/// and the exploration actor-critic.
pub struct Explorer {
    pub curiosity: Box<dyn Curiosity>,
    pub ac: ActorCritic,
}

/// World model and actor-critic together (and, exploring, the explorer), with what turns
/// observations into tensors.
pub struct Agent {
    pub cfg: Config,
    pub device: Device,
    pub wm: WorldModel,
    /// The task actor-critic (on the reward head).
    pub ac: ActorCritic,
    pub explorer: Option<Explorer>,
    /// Act with the exploration policy (when there is one) instead of the task policy.
    pub act_explore: bool,
    /// Adapting with the world model frozen: the optimiser of the reward head alone.
    pub head_opt: Option<Adam>,
    pub(crate) frames: i64,
    pub(crate) size: i64,
}

impl Agent {
    pub fn new(cfg: &Config, frames: usize, size: usize, device: Device) -> Self {
        let shapes = Shapes {
            image_channels: frames as i64 * NUM_CLASSES as i64,
            image_size: size as i64,
            vector: VECTOR as i64,
            action: ACTION_DIM,
        };
        let wm = WorldModel::new(&cfg.model, &cfg.optim, shapes, device);
        let ac = ActorCritic::new(
            &cfg.model,
            &cfg.actor_critic,
            &cfg.optim,
            ACTION_DIM,
            device,
        );
        Agent {
            cfg: cfg.clone(),
            device,
            wm,
            ac,
            explorer: None,
            act_explore: false,
            head_opt: None,
            frames: frames as i64,
            size: size as i64,
        }
    }

    /// Adds the explorer and acts with it.
    pub fn with_explorer(mut self) -> Self {
        let seed = seed_of(self.cfg.train.seed, 6, 0);
        let curiosity = crate::curiosity::build(
            &self.cfg.model,
            &self.cfg.explore,
            ACTION_DIM,
            seed,
            self.device,
        );
        let mut ac = ActorCritic::new(
            &self.cfg.model,
            &self.cfg.actor_critic,
            &self.cfg.optim,
            ACTION_DIM,
            self.device,
        );
        // Exploration goes on after a crash or a stall: a new episode begins, and its
        // intrinsic return with it.
        ac.restart_after_end = true;
        self.explorer = Some(Explorer { curiosity, ac });
        self.act_explore = true;
        self
    }

    /// Adapts with the world model frozen: only the reward head (and the actor-critic)
    /// learn from here on.
    pub fn freeze_world_model(&mut self) {
        let o = &self.cfg.optim;
        self.head_opt = Some(Adam::new(
            self.wm.reward_params(),
            o.model_lr,
            o.model_eps,
            o.model_clip,
        ));
    }

    /// How its actions reach the world: the pedals, or target speeds under a cruise
    /// control (`env.cruise_speed`).
    pub fn controls(&self) -> Controls {
        Controls {
            cruise: self.cfg.env.cruise_speed,
            ..Controls::pedals()
        }
    }

    pub(crate) fn acting(&self) -> &ActorCritic {
        match (&self.explorer, self.act_explore) {
            (Some(x), true) => &x.ac,
            _ => &self.ac,
        }
    }

    /// Class ids [N * frames * S * S] to one-hot images [N, frames * classes, S, S].
    pub(crate) fn images(&self, ids: &[u8], n: i64) -> Tensor {
        let (k, s, c) = (self.frames, self.size, NUM_CLASSES as i64);
        Tensor::from_slice(ids)
            .to_device(self.device)
            .to_kind(Kind::Int64)
            .onehot(c)
            .reshape([n, k, s, s, c])
            .permute([0, 1, 4, 2, 3])
            .reshape([n, k * c, s, s])
    }

    /// One policy step for every world: posterior update from the observation, then an
    /// action (a sample, or the mode when `greedy`), with the dimensions held at
    /// `decision` (`actor_critic.action_hold`) taken from `prev` except where `first`.
    /// Returns the new state and actions.
    pub fn act(
        &self,
        state: &State,
        prev: &Tensor,
        obs: &[Observation],
        first: &[bool],
        greedy: bool,
        decision: u64,
    ) -> (State, Tensor) {
        let _g = tch::no_grad_guard();
        let n = obs.len() as i64;
        let ids: Vec<u8> = obs.iter().flat_map(|o| o.bev.iter().copied()).collect();
        let vec: Vec<f32> = obs.iter().flat_map(|o| o.vector).collect();
        let image = self.images(&ids, n).unsqueeze(1);
        let vector = Tensor::from_slice(&vec)
            .to_device(self.device)
            .reshape([n, 1, VECTOR as i64]);
        let embed = self.wm.encode(&image, &vector).squeeze_dim(1);
        let f: Vec<f32> = first.iter().map(|&b| b as u8 as f32).collect();
        let first = Tensor::from_slice(&f).to_device(self.device);
        let (s, _) = self.wm.obs_step(state, prev, &embed, &first);
        let pi = self.acting().policy(&s.feat());
        let a = if greedy {
            pi.mode()
        } else {
            pi.rsample().clamp(-1.0, 1.0)
        };
        let hold = &self.acting().hold;
        let a = if hold.is_active() {
            hold.apply(&a, prev, Some(&first), decision)
        } else {
            a
        };
        (s, a)
    }
}

#[cfg(test)]
mod tests {
    use indrive_world::env::padded_vector;

    use super::*;

    #[test]
    fn exploration_returns_go_on_past_an_end_and_the_tasks_do_not() {
        let _torch = crate::torch_serial();
        let cfg = Config::build("tiny", crate::config::Algo::Dreamerv3, &[]).unwrap();
        let agent = Agent::new(&cfg, 1, 16, Device::Cpu).with_explorer();
        assert!(agent.explorer.as_ref().unwrap().ac.restart_after_end);
        assert!(!agent.ac.restart_after_end);
    }

    #[test]
    fn the_policy_holds_a_held_dimension_between_its_choices() {
        let _torch = crate::torch_serial();
        let cfg = Config::build(
            "tiny",
            crate::config::Algo::Dreamerv3,
            &["actor_critic.action_hold=[1, 3]".into()],
        )
        .unwrap();
        let agent = Agent::new(&cfg, 1, 16, Device::Cpu);
        let n = 8;
        let obs: Vec<Observation> = (0..n)
            .map(|_| Observation {
                bev: vec![1; 256],
                vector: padded_vector(&[1.0]),
            })
            .collect();
        // The previous action handed in is out of the policy's range (-5 steer, 5 speed),
        // so a held entry is told from a chosen one by its value alone.
        let prev = Tensor::from_slice(&[-5.0f32, 5.0]).repeat([n as i64, 1]);
        let mut state = agent.wm.initial(n as i64);
        let mut first = vec![true; n];
        let dim = |t: &Tensor, d: i64| Vec::<f32>::try_from(t.select(1, d)).unwrap();
        for decision in 0..8u64 {
            // World 2 begins an episode at decision 4, between two choices.
            if decision == 4 {
                first[2] = true;
            }
            let (s, a) = agent.act(&state, &prev, &obs, &first, false, decision);
            for (w, (speed, starts)) in dim(&a, 1).iter().zip(&first).enumerate() {
                let chooses = decision % 3 == 0 || *starts;
                assert_eq!(*speed != 5.0, chooses, "decision {decision} world {w}");
            }
            assert!(
                dim(&a, 0).iter().all(|&x| x != -5.0),
                "the steer is chosen at every decision"
            );
            (state, first) = (s, vec![false; n]);
        }
    }
}
