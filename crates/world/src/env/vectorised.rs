//! Many driving worlds side by side, stepped in parallel threads.

use std::sync::Arc;

use rayon::prelude::*;

use super::*;

/// Many worlds stepped in parallel threads, each with its own seed; a finished episode
/// starts the next at once (its first observation in `Vectored::reset_obs`).
pub struct VecEnv {
    pub envs: Vec<DrivingEnv>,
    seed: u64,
    episodes: u64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Vectored {
    pub step: Step,
    /// When the step ended an episode: the first observation of the next one.
    pub reset_obs: Option<Observation>,
}

impl VecEnv {
    pub fn new(town: Arc<Town>, cfg: WorldConfig, n: usize) -> Result<Self, EnvError> {
        let envs = (0..n)
            .map(|_| DrivingEnv::new(Arc::clone(&town), cfg.clone()))
            .collect::<Result<_, _>>()?;
        Ok(VecEnv {
            envs,
            seed: 0,
            episodes: 0,
        })
    }

    /// Seed of the k-th episode started from base seed `seed`.
    fn episode_seed(&self, k: u64) -> u64 {
        self.seed.wrapping_mul(1_000_003).wrapping_add(k)
    }

    pub fn reset(&mut self, seed: u64) -> Vec<Observation> {
        self.seed = seed;
        self.episodes = self.envs.len() as u64;
        let seeds: Vec<u64> = (0..self.envs.len() as u64)
            .map(|k| self.episode_seed(k))
            .collect();
        self.envs
            .par_iter_mut()
            .zip(seeds)
            .map(|(e, s)| e.reset(s))
            .collect()
    }

    pub fn step(&mut self, actions: &[Action]) -> Result<Vec<Vectored>, EnvError> {
        assert_eq!(actions.len(), self.envs.len(), "one action per world");
        self.step_with(|_, i| actions[i])
    }

    /// Steps every world with the action `policy` gives for it (world, index), computed in
    /// the world's own thread: for drivers that read the world, like the rule-based one.
    pub fn step_with(
        &mut self,
        policy: impl Fn(&mut DrivingEnv, usize) -> Action + Sync,
    ) -> Result<Vec<Vectored>, EnvError> {
        let results: Vec<Result<Step, EnvError>> = self
            .envs
            .par_iter_mut()
            .enumerate()
            .map(|(i, e)| {
                let a = policy(e, i);
                e.step(&a)
            })
            .collect();
        let mut out = Vec::with_capacity(results.len());
        for (i, r) in results.into_iter().enumerate() {
            let step = r?;
            let reset_obs = if step.end.is_some() {
                let s = self.episode_seed(self.episodes);
                self.episodes += 1;
                Some(self.envs[i].reset(s))
            } else {
                None
            };
            out.push(Vectored { step, reset_obs });
        }
        Ok(out)
    }
}
