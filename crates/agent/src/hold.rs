//! Choices that last: an action dimension the policy chooses only every `n` decisions,
//! holding its last choice in between, in the worlds and in imagination alike.
//!
//! On driving, one decision of braking (0.2 s) followed by the policy's own top speed
//! avoids no crash with a car stopped ahead (of a replay's states closing in on one, 58%
//! crashed within 15 decisions after one decision of braking, 80% at the top speed),
//! so REINFORCE, which judges one decision at a time, saw too little in braking to leave
//! the top speed, though the model and the critic rated braking held for 15 decisions
//! best. Holding the speed target for 5 decisions (1 s, in which the cruise control brings
//! 6 m/s down to under 1) makes each choice of the speed one that shows its effect.
//!
//! Which decisions choose is a function of a decision counter alone (every `n`-th, and
//! the first of every episode), so nothing is kept between decisions and a resumed run
//! holds the same choices. Imagination counts its own steps from each start, which is
//! always a choice: the critic's values are then those of a choice made now.

use tch::Tensor;

/// How long each action dimension's choice lasts, in decisions (1: every decision).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActionHold {
    every: Vec<u64>,
}

impl ActionHold {
    /// `every[d]` decisions per choice of dimension d; empty: every dimension every
    /// decision. Entries of 0 count as 1.
    pub fn new(every: &[u64]) -> Self {
        ActionHold {
            every: every.iter().map(|&n| n.max(1)).collect(),
        }
    }

    /// Decisions per choice of dimension `d` (1 where none was given).
    pub fn every(&self, d: usize) -> u64 {
        self.every.get(d).copied().unwrap_or(1)
    }

    /// Whether some dimension is held past its decision.
    pub fn is_active(&self) -> bool {
        self.every.iter().any(|&n| n > 1)
    }

    /// Whether dimension `d` is chosen at `decision` (it is at 0, and every `n`-th).
    pub fn chooses(&self, d: usize, decision: u64) -> bool {
        self.every
            .get(d)
            .is_none_or(|&n| decision.is_multiple_of(n))
    }

    /// Per dimension of `dims`, 1 where it is chosen at `decision` and 0 where it is held.
    pub fn chosen_mask(&self, dims: usize, decision: u64) -> Vec<f32> {
        (0..dims)
            .map(|d| self.chooses(d, decision) as u8 as f32)
            .collect()
    }

    /// The actions `a` [N, A] at `decision` with each held dimension taken from `prev`
    /// [N, A], except in the rows where `first` [N] is set (a new episode chooses all).
    /// Values and gradients of the held entries are `prev`'s.
    pub fn apply(
        &self,
        a: &Tensor,
        prev: &Tensor,
        first: Option<&Tensor>,
        decision: u64,
    ) -> Tensor {
        let dims = a.size()[a.dim() - 1] as usize;
        let mask = self.chosen_mask(dims, decision);
        if mask.iter().all(|&m| m == 1.0) {
            return a.shallow_clone();
        }
        let chosen = Tensor::from_slice(&mask)
            .to_kind(a.kind())
            .to_device(a.device());
        let chosen = match first {
            // A new episode's row chooses every dimension: max(mask, first).
            Some(f) => chosen
                .unsqueeze(0)
                .maximum(&f.to_kind(a.kind()).unsqueeze(-1)),
            None => chosen,
        };
        a * &chosen + prev * (chosen.ones_like() - &chosen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    fn rows(t: &Tensor) -> Vec<Vec<f32>> {
        let n = t.size()[0];
        (0..n)
            .map(|i| Vec::<f32>::try_from(t.get(i)).unwrap())
            .collect()
    }

    #[test]
    fn a_held_dimension_chooses_every_nth_decision_only() {
        let h = ActionHold::new(&[1, 5]);
        assert!(h.is_active());
        let speed: Vec<bool> = (0..11).map(|k| h.chooses(1, k)).collect();
        assert_eq!(
            speed,
            [true, false, false, false, false, true, false, false, false, false, true]
        );
        assert!((0..11).all(|k| h.chooses(0, k)), "the steer every decision");
        assert_eq!(h.chosen_mask(2, 7), vec![1.0, 0.0]);
        assert_eq!(h.chosen_mask(2, 10), vec![1.0, 1.0]);
        assert!(!ActionHold::new(&[]).is_active());
        assert!(!ActionHold::new(&[1, 0]).is_active(), "0 counts as 1");
        assert!(ActionHold::new(&[]).chooses(1, 3));
        assert_eq!(
            (h.every(0), h.every(1), ActionHold::new(&[]).every(1)),
            (1, 5, 1)
        );
    }

    #[test]
    fn held_entries_come_from_the_previous_action_but_a_new_episode_chooses() {
        let _torch = crate::torch_serial();
        let h = ActionHold::new(&[1, 5]);
        let a = Tensor::from_slice(&[0.1f32, 1.0, -0.35, 0.5]).reshape([2, 2]);
        let prev = Tensor::from_slice(&[0.7f32, -1.0, 0.0, 0.0]).reshape([2, 2]);
        let first = Tensor::from_slice(&[0.0f32, 1.0]);
        // Decision 3: the speed is held in row 0; row 1 began an episode.
        let out = h.apply(&a, &prev, Some(&first), 3);
        assert_eq!(rows(&out), vec![vec![0.1, -1.0], vec![-0.35, 0.5]]);
        // Decision 5 chooses both everywhere; without first rows the hold covers all.
        assert_eq!(rows(&h.apply(&a, &prev, Some(&first), 5)), rows(&a));
        let out = h.apply(&a, &prev, None, 4);
        assert_eq!(rows(&out), vec![vec![0.1, -1.0], vec![-0.35, 0.0]]);
    }

    #[test]
    fn a_held_entry_passes_its_gradient_to_the_choice_it_holds() {
        let _torch = crate::torch_serial();
        // Through the dynamics, a held speed's effect is credited to the decision that
        // chose it.
        let h = ActionHold::new(&[1, 3]);
        let chosen = Tensor::from_slice(&[0.2f32, 0.4])
            .reshape([1, 2])
            .set_requires_grad(true);
        let later = Tensor::from_slice(&[0.5f32, 0.9])
            .reshape([1, 2])
            .set_requires_grad(true);
        let held = h.apply(&later, &chosen, None, 1);
        (held * Tensor::from_slice(&[2.0f32, 3.0]))
            .sum(Kind::Float)
            .backward();
        assert_eq!(
            Vec::<f32>::try_from(chosen.grad().flatten(0, -1)).unwrap(),
            vec![0.0, 3.0]
        );
        assert_eq!(
            Vec::<f32>::try_from(later.grad().flatten(0, -1)).unwrap(),
            vec![2.0, 0.0]
        );
    }
}
