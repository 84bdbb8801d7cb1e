//! Entropy floors for a binned actor: one learned temperature per action dimension.
//!
//! SAC's automatic temperature (Haarnoja et al., 2018, "Soft Actor-Critic Algorithms and
//! Applications", section 5), one per dimension and used as a floor: a dimension whose
//! mean entropy is under its floor gets an entropy weight that grows until the policy
//! spreads again, and shrinks back to nothing extra once it is above. The temperature's
//! gradient step on SAC's loss -alpha (H - floor) is taken on log alpha with a fixed rate,
//! so that the weight moves by the same factor per nat of shortfall at any size.

/// The least extra weight (about DreamerV3's fixed entropy scale, 3e-4): where a
/// temperature starts and rests when its floor is met, so that a shortfall lifts it to a
/// useful size within a few hundred updates rather than climbing from nothing.
pub const LEAST: f64 = 1e-4;
/// The most: the actor's advantages are normalised to about [-1, 1], so a weight of 1 per
/// nat already outweighs any of them.
pub const MOST: f64 = 1.0;

#[derive(Debug, Clone, PartialEq)]
pub struct EntropyFloor {
    /// Nats per dimension; 0: no floor there.
    floors: Vec<f64>,
    rate: f64,
    log_alpha: Vec<f64>,
}

impl EntropyFloor {
    /// `floors` in nats per action dimension (empty: none at all), `rate`: the change of
    /// log alpha per nat of shortfall per update.
    pub fn new(floors: &[f64], rate: f64) -> Self {
        EntropyFloor {
            floors: floors.to_vec(),
            rate,
            log_alpha: vec![LEAST.ln(); floors.len()],
        }
    }

    /// Whether any dimension has a floor.
    pub fn is_active(&self) -> bool {
        self.floors.iter().any(|&f| f > 0.0)
    }

    /// The extra entropy weight of each dimension: its temperature, or 0 where it has no
    /// floor.
    pub fn weights(&self) -> Vec<f64> {
        self.floors
            .iter()
            .zip(&self.log_alpha)
            .map(|(&f, &la)| if f > 0.0 { la.exp() } else { 0.0 })
            .collect()
    }

    /// One step from the mean entropy of each dimension over the imagined states:
    /// log alpha += rate (floor - entropy), kept within [ln LEAST, ln MOST].
    pub fn update(&mut self, entropies: &[f64]) {
        for ((la, &f), &h) in self.log_alpha.iter_mut().zip(&self.floors).zip(entropies) {
            if f > 0.0 && h.is_finite() {
                *la = (*la + self.rate * (f - h)).clamp(LEAST.ln(), MOST.ln());
            }
        }
    }

    /// The state a checkpoint keeps: log alpha per dimension.
    pub fn log_alphas(&self) -> &[f64] {
        &self.log_alpha
    }

    /// Restores `log_alphas`; the count must match the floors'.
    pub fn set_log_alphas(&mut self, v: &[f64]) -> Result<(), String> {
        if v.len() != self.floors.len() {
            return Err(format!(
                "entropy temperatures: {} saved, the configuration has {} floors",
                v.len(),
                self.floors.len()
            ));
        }
        self.log_alpha = v.to_vec();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shortfall_raises_the_weight_by_rate_times_nats_and_a_surplus_lowers_it() {
        let mut f = EntropyFloor::new(&[0.0, 0.5], 0.1);
        assert!(f.is_active());
        let near = |a: f64, b: f64| (a - b).abs() < 1e-12 * b.max(1e-300);
        assert_eq!(f.weights()[0], 0.0);
        assert!(near(f.weights()[1], LEAST));
        // 0.3 nats short: log alpha up by 0.03; the dimension without a floor stays 0.
        f.update(&[0.01, 0.2]);
        let w = f.weights();
        assert_eq!(w[0], 0.0);
        assert!(near(w[1], LEAST * 0.03f64.exp()), "{w:?}");
        // 0.2 nats over: down by 0.02.
        f.update(&[0.01, 0.7]);
        assert!(near(f.weights()[1], LEAST * 0.01f64.exp()));
        // ... and never below LEAST or above MOST.
        for _ in 0..10 {
            f.update(&[0.0, 1.5]);
        }
        assert!(near(f.weights()[1], LEAST));
        for _ in 0..10_000 {
            f.update(&[0.0, 0.0]);
        }
        assert!((f.weights()[1] - MOST).abs() < 1e-12);
        // A NaN entropy (a broken update) moves nothing.
        f.update(&[0.0, f64::NAN]);
        assert!((f.weights()[1] - MOST).abs() < 1e-12);
    }

    #[test]
    fn without_floors_it_is_inactive_and_its_state_round_trips() {
        let f = EntropyFloor::new(&[], 0.1);
        assert!(!f.is_active() && f.weights().is_empty());
        assert!(!EntropyFloor::new(&[0.0, 0.0], 0.1).is_active());
        let mut a = EntropyFloor::new(&[0.2, 0.5], 0.1);
        a.update(&[0.0, 0.0]);
        let mut b = EntropyFloor::new(&[0.2, 0.5], 0.1);
        b.set_log_alphas(a.log_alphas()).unwrap();
        assert_eq!(a, b);
        let e = b.set_log_alphas(&[0.0]).unwrap_err();
        assert!(e.contains("1 saved") && e.contains("2 floors"), "{e}");
    }
}
