//! Action repeat: one decision of the agent held for several control periods.
//!
//! Dreamer agents commonly act every few simulator steps (PlaNet, Dreamer on the DeepMind
//! Control Suite: 2 to 8). Each decision then covers more of the road, so an imagined
//! horizon of 15 decisions looks further ahead and the same number of replayed steps holds
//! more driving. The world underneath still runs at its own control period: episodes,
//! stalls and the step budget are counted in its steps, so success means the same as
//! without repeat.

use crate::env::{Action, Env, EnvError, ObsSpec, Observation, Step};
use crate::task::TaskRewards;

/// `inner` stepped `k` times per action, the rewards of the periods summed; the episode's
/// end stops the repeat early.
pub struct ActionRepeat<E> {
    inner: E,
    k: u32,
}

impl<E: Env> ActionRepeat<E> {
    /// `k` is at least 1 (1: the world as it is).
    pub fn new(inner: E, k: u32) -> Result<Self, EnvError> {
        if k == 0 {
            return Err(EnvError::Config(
                "action repeat must be at least 1".to_string(),
            ));
        }
        Ok(ActionRepeat { inner, k })
    }

    pub fn inner(&self) -> &E {
        &self.inner
    }
}

impl<E: Env> Env for ActionRepeat<E> {
    fn spec(&self) -> ObsSpec {
        self.inner.spec()
    }

    fn reset(&mut self, seed: u64) -> Observation {
        self.inner.reset(seed)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let mut sum = TaskRewards::default();
        let (mut distance, mut periods) = (0.0, 0);
        let mut k = 0;
        loop {
            let mut s = self.inner.step(action)?;
            sum.lf += s.rewards.lf;
            sum.ca += s.rewards.ca;
            sum.lfca += s.rewards.lfca;
            distance += s.info.distance;
            periods += s.info.periods;
            k += 1;
            if k == self.k || s.terminated || s.truncated {
                s.rewards = sum;
                s.info.distance = distance;
                s.info.periods = periods;
                return Ok(s);
            }
        }
    }

    fn set_clock(&mut self, steps: u64) {
        self.inner.set_clock(steps);
    }

    fn stats(&self) -> Vec<(&'static str, f64)> {
        self.inner.stats()
    }

    fn memory(&self) -> Vec<u8> {
        self.inner.memory()
    }

    fn restore_memory(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.inner.restore_memory(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{padded_vector, StepInfo, VECTOR};
    use crate::task::EndCause;

    /// Pays 1, 2, 3, ... per step (every task, lfca twice) and drives as many tenths of
    /// a metre, ends off the road at step `end`, and counts the steps it was asked for.
    struct Counter {
        t: u64,
        end: u64,
    }

    impl Env for Counter {
        fn spec(&self) -> ObsSpec {
            ObsSpec {
                frames: 1,
                size: 1,
                classes: 1,
                vector: VECTOR,
            }
        }
        fn reset(&mut self, _: u64) -> Observation {
            self.t = 0;
            Observation {
                bev: vec![0],
                vector: [0.0; VECTOR],
            }
        }
        fn step(&mut self, a: &Action) -> Result<Step, EnvError> {
            if self.t >= self.end {
                return Err(EnvError::EpisodeOver);
            }
            self.t += 1;
            let r = self.t as f64;
            let done = self.t == self.end;
            Ok(Step {
                obs: Observation {
                    bev: vec![self.t as u8],
                    vector: padded_vector(&[a.steer as f32]),
                },
                rewards: TaskRewards {
                    lf: r,
                    ca: -r,
                    lfca: 2.0 * r,
                },
                terminated: done,
                truncated: false,
                end: done.then_some(EndCause::OffRoad),
                info: StepInfo {
                    step: self.t,
                    distance: 0.1 * r,
                    periods: 1,
                    ..Default::default()
                },
            })
        }
    }

    #[test]
    fn repeats_the_action_sums_rewards_and_stops_at_the_end() {
        let mut e = ActionRepeat::new(Counter { t: 0, end: 7 }, 3).unwrap();
        e.reset(0);
        let a = Action {
            steer: 0.5,
            ..Default::default()
        };
        // Steps 1-3 pay 1 + 2 + 3; the observation is the last period's.
        let s = e.step(&a).unwrap();
        assert_eq!(
            (s.rewards.lf, s.rewards.ca, s.rewards.lfca),
            (6.0, -6.0, 12.0)
        );
        assert_eq!((s.obs.bev[0], s.info.step, s.obs.vector[0]), (3, 3, 0.5));
        // The distance and the periods add up over the step like the rewards.
        assert!((s.info.distance - 0.6).abs() < 1e-12, "{}", s.info.distance);
        assert_eq!(s.info.periods, 3);
        assert!(!s.terminated);
        let s = e.step(&a).unwrap();
        assert_eq!((s.rewards.lf, s.info.step, s.info.periods), (15.0, 6, 3));
        assert!((s.info.distance - 1.5).abs() < 1e-12, "{}", s.info.distance);
        // Only one period is left: the repeat stops there with the end and its cause.
        let s = e.step(&a).unwrap();
        assert_eq!((s.rewards.lf, s.info.step, s.info.periods), (7.0, 7, 1));
        assert!((s.info.distance - 0.7).abs() < 1e-12, "{}", s.info.distance);
        assert!(s.terminated);
        assert_eq!(s.end, Some(EndCause::OffRoad));
        assert_eq!(e.step(&a), Err(EnvError::EpisodeOver));
    }

    #[test]
    fn a_repeat_of_one_is_the_world_itself_and_zero_is_refused() {
        let mut plain = Counter { t: 0, end: 4 };
        let mut once = ActionRepeat::new(Counter { t: 0, end: 4 }, 1).unwrap();
        plain.reset(0);
        once.reset(0);
        for _ in 0..4 {
            assert_eq!(
                plain.step(&Action::default()),
                once.step(&Action::default())
            );
        }
        assert!(ActionRepeat::new(Counter { t: 0, end: 4 }, 0).is_err());
    }
}
