//! A small environment of the learner's own, for tests: a car on a 1-D road seen from
//! above. Its lateral position x shows as a column of the 16 x 16 view; steering moves it;
//! every task pays 1 - |x| per step. A policy that steers back to the centre earns about
//! twice what a random one does, within a few thousand steps of learning. It keeps one
//! figure over a run, the steps it has taken, so that tests can see a resume keep it.

use indrive_world::env::{
    padded_vector, Action, Env, EnvError, ObsSpec, Observation, Step, StepInfo, VECTOR,
};
use indrive_world::sensor::classes::{Class, NUM_CLASSES};
use indrive_world::task::{EndCause, TaskRewards};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub const SIZE: usize = 16;

pub struct CentreEnv {
    x: f64,
    t: u64,
    pub episode_steps: u64,
    rng: ChaCha8Rng,
    last: Action,
    /// Steps taken over the run (`Env::memory`).
    lifetime: u64,
}

impl Default for CentreEnv {
    fn default() -> Self {
        CentreEnv {
            x: 0.0,
            t: 0,
            episode_steps: 40,
            rng: ChaCha8Rng::seed_from_u64(0),
            last: Action::default(),
            lifetime: 0,
        }
    }
}

impl CentreEnv {
    fn obs(&self) -> Observation {
        let mut bev = vec![Class::OffRoad as u8; SIZE * SIZE];
        let col = (((self.x + 1.0) / 2.0) * (SIZE as f64 - 1.0))
            .round()
            .clamp(0.0, SIZE as f64 - 1.0) as usize;
        for r in 0..SIZE {
            bev[r * SIZE + SIZE / 2] = Class::Road as u8;
            bev[r * SIZE + col] = Class::Ego as u8;
        }
        Observation {
            bev,
            vector: padded_vector(&[self.x as f32, self.last.steer as f32]),
        }
    }
}

impl Env for CentreEnv {
    fn spec(&self) -> ObsSpec {
        ObsSpec {
            frames: 1,
            size: SIZE,
            classes: NUM_CLASSES,
            vector: VECTOR,
        }
    }

    fn reset(&mut self, seed: u64) -> Observation {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.x = self.rng.gen_range(-0.9..0.9);
        self.t = 0;
        self.last = Action::default();
        self.obs()
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let a = action.clipped()?;
        self.last = a;
        self.lifetime += 1;
        // Steering moves the car; a side wind pushes it out a little every step.
        self.x = (self.x + 0.25 * a.steer + 0.05 * self.x.signum()).clamp(-1.0, 1.0);
        self.t += 1;
        let r = 1.0 - self.x.abs();
        let done = self.t >= self.episode_steps;
        Ok(Step {
            obs: self.obs(),
            rewards: TaskRewards {
                lf: r,
                ca: r,
                lfca: 2.0 * r,
            },
            terminated: false,
            truncated: done,
            end: done.then_some(EndCause::Success),
            info: StepInfo {
                lateral_offset: self.x,
                step: self.t,
                // It moves sideways only: no metres down the road.
                periods: 1,
                // No car ahead, ever.
                time_to_collision: f64::INFINITY,
                ..Default::default()
            },
        })
    }

    fn stats(&self) -> Vec<(&'static str, f64)> {
        vec![("toy/steps", self.lifetime as f64)]
    }

    fn memory(&self) -> Vec<u8> {
        self.lifetime.to_le_bytes().to_vec()
    }

    fn restore_memory(&mut self, bytes: &[u8]) -> Result<(), String> {
        let b: [u8; 8] = bytes
            .try_into()
            .map_err(|_| format!("{} bytes where a step count takes 8", bytes.len()))?;
        self.lifetime = u64::from_le_bytes(b);
        Ok(())
    }
}
