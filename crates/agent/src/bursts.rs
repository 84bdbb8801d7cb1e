//! Exploration bursts: now and then a world holds one drawn value of an action dimension
//! for several decisions in a row, in place of the policy's.
//!
//! An entropy bonus spreads the policy a decision at a time, and on driving one decision
//! of braking (the policy's top speed after it) avoids no crash with a car stopped ahead
//! (session 25, `results/lf-cpu-hour-entropy-floor`): the replay then never shows what
//! braking for a while leads to. A burst is such a stretch, like DreamerV1's action
//! noise but held, as the prefill's held draws are.
//!
//! Nothing is kept between decisions: each decision of each world starts a burst with
//! `chance`, decided by its own seeded draw, and a decision is in a burst when one of the
//! `len` decisions up to it started one (the latest wins). A resumed run therefore draws
//! the same bursts, with no state in the checkpoint.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Bursts of `len` decisions, each decision of each world starting one with `chance`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bursts {
    pub seed: u64,
    pub chance: f64,
    pub len: u64,
}

impl Bursts {
    /// The held value in [-1, 1] for `world` at `decision`, or None outside a burst.
    pub fn value(&self, world: usize, decision: u64) -> Option<f32> {
        if self.chance <= 0.0 || self.len == 0 {
            return None;
        }
        let first = decision.saturating_sub(self.len - 1);
        (first..=decision).rev().find_map(|start| {
            let mut rng = ChaCha8Rng::seed_from_u64(decision_seed(self.seed, world, start));
            rng.gen_bool(self.chance.min(1.0))
                .then(|| rng.gen_range(-1.0f32..=1.0))
        })
    }
}

/// One seed per (run's `seed`, world, decision).
fn decision_seed(seed: u64, world: usize, decision: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (world as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03)
        ^ decision.wrapping_mul(0xA24B_AED4_963E_E407)
}

/// Driving off from a standstill now and then: at a decision where a training world's car
/// stands (under `below` m/s) and the speed is chosen, with `chance` its speed dimension
/// takes a value drawn in [0, 1] (a forward target, or throttle) in place of the policy's.
///
/// Session 27's replays held a standing car driving off in 0.5% of their decisions, and
/// the model, from so few, imagined that driving off ends the episode within 15 decisions
/// in 49-88% of the rollouts where the replay's ended in 6-7%; charged the infraction
/// penalty there, standing rated best and the car stalled. These draws put driving off
/// into the data wherever the policy stands. Under `actor_critic.action_hold` the drawn
/// value lasts the hold (it is applied only where the speed is chosen), and like
/// `Bursts` it is a function of (seed, world, decision) and the car's speed alone, so a
/// resumed run draws the same.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveOffs {
    pub seed: u64,
    pub chance: f64,
    pub below: f32,
}

impl DriveOffs {
    /// The drawn value for `world` at `decision` with the car at `speed` m/s, or None.
    pub fn value(&self, world: usize, decision: u64, speed: f32) -> Option<f32> {
        if self.chance <= 0.0 || speed >= self.below {
            return None;
        }
        // Another stream than the bursts' for the same (seed, world, decision).
        let seed = decision_seed(self.seed ^ 0x5DEE_CE66_D1CE_5EED, world, decision);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.gen_bool(self.chance.min(1.0))
            .then(|| rng.gen_range(0.0f32..=1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drive_offs_come_only_at_a_standstill_forward_and_at_their_chance() {
        let d = DriveOffs {
            seed: 5,
            chance: 0.2,
            below: 0.3,
        };
        let drawn: Vec<Option<f32>> = (0..20_000).map(|k| d.value(0, k, 0.1)).collect();
        let share = drawn.iter().filter(|v| v.is_some()).count() as f64 / 20_000.0;
        assert!((share - 0.2).abs() < 0.015, "share {share:.3}");
        assert!(drawn.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
        // Spread over the forward values, not one of them.
        let high = drawn.iter().flatten().filter(|&&v| v > 0.5).count() as f64;
        let all = drawn.iter().flatten().count() as f64;
        assert!((high / all - 0.5).abs() < 0.05, "{}", high / all);
        // Moving, never; the same (world, decision) draws the same, another world not.
        assert!((0..20_000).all(|k| d.value(0, k, 0.3).is_none()));
        assert_eq!(drawn[123], d.value(0, 123, 0.0));
        let other: Vec<Option<f32>> = (0..20_000).map(|k| d.value(1, k, 0.1)).collect();
        assert_ne!(drawn, other);
        // Nor the bursts' stream: starts of bursts of the same seed fall elsewhere.
        let b = Bursts {
            seed: 5,
            chance: 0.2,
            len: 1,
        };
        let starts: Vec<bool> = (0..20_000).map(|k| b.value(0, k).is_some()).collect();
        assert_ne!(
            starts,
            drawn.iter().map(|v| v.is_some()).collect::<Vec<_>>()
        );
        let off = DriveOffs { chance: 0.0, ..d };
        assert!((0..1000).all(|k| off.value(0, k, 0.0).is_none()));
    }

    #[test]
    fn bursts_hold_one_value_for_their_length_and_cover_the_expected_share() {
        let b = Bursts {
            seed: 3,
            chance: 0.05,
            len: 10,
        };
        let world: Vec<Option<f32>> = (0..20_000).map(|d| b.value(1, d)).collect();
        // A decision is in a burst unless none of the 10 up to it started one.
        let share = world.iter().filter(|v| v.is_some()).count() as f64 / world.len() as f64;
        let want = 1.0 - 0.95f64.powi(10);
        assert!(
            (share - want).abs() < 0.02,
            "share {share:.3}, want {want:.3}"
        );
        // Runs of one value last at most 10 decisions (a later start cuts one short) and
        // lie in [-1, 1]; some last the whole 10.
        let mut runs = Vec::new();
        let mut i = 0;
        while i < world.len() {
            match world[i] {
                None => i += 1,
                Some(v) => {
                    let n = world[i..].iter().take_while(|w| **w == Some(v)).count();
                    assert!((-1.0..=1.0).contains(&v));
                    runs.push(n);
                    i += n;
                }
            }
        }
        assert!(runs.iter().all(|&n| n <= 10), "{:?}", runs.iter().max());
        assert!(runs.iter().filter(|&&n| n == 10).count() > runs.len() / 2);
        // The same decision draws the same, and another world or seed draws otherwise.
        assert_eq!(world[777], b.value(1, 777));
        let other: Vec<Option<f32>> = (0..20_000).map(|d| b.value(2, d)).collect();
        assert_ne!(world, other);
        let reseeded = Bursts { seed: 4, ..b };
        assert_ne!(
            world,
            (0..20_000)
                .map(|d| reseeded.value(1, d))
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn no_chance_no_bursts() {
        let off = Bursts {
            seed: 3,
            chance: 0.0,
            len: 10,
        };
        assert!((0..1000).all(|d| off.value(0, d).is_none()));
    }
}
