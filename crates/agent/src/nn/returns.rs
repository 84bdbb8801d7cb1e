//! Returns of imagined trajectories and their normalisation.

use tch::{Kind, Tensor};

/// lambda-returns over a horizon. `rewards`, `conts`: [H, ...] for steps 1..H; `values`:
/// [H + 1, ...] for steps 0..H. Returns [H, ...]:
/// R_{H} = V_H, R_t = r_{t+1} + gamma c_{t+1} ((1 - lambda) V_{t+1} + lambda R_{t+1}).
pub fn lambda_returns(
    rewards: &Tensor,
    values: &Tensor,
    conts: &Tensor,
    gamma: f64,
    lambda: f64,
) -> Tensor {
    let h = rewards.size()[0];
    let mut next = values.get(h);
    let mut out = Vec::with_capacity(h as usize);
    for t in (0..h).rev() {
        let r = rewards.get(t)
            + conts.get(t) * gamma * (values.get(t + 1) * (1.0 - lambda) + &next * lambda);
        out.push(r.shallow_clone());
        next = r;
    }
    out.reverse();
    Tensor::stack(&out, 0)
}

/// Rewards [H, ...] for returns that go on past an imagined end (`conts` [H, ...] the
/// chance each step is not one): where an episode ends a new one begins, worth `restart`,
/// the value of a typical state. Each step earns gamma (1 - c) restart beside its reward,
/// so that lambda-returns over them read
/// R_t = r_{t+1} + gamma (c_{t+1} (...) + (1 - c_{t+1}) restart). Exploration's returns
/// are so (Burda et al. 2019, non-episodic intrinsic returns): under episodic ones, a
/// positive intrinsic reward pays a policy for lasting and a crash costs it all that
/// follows, which teaches it to creep rather than to explore.
pub fn with_restart(rewards: &Tensor, conts: &Tensor, gamma: f64, restart: &Tensor) -> Tensor {
    rewards + (1.0 - conts) * restart * gamma
}

/// lambda-returns along replayed sequences (DreamerV3's replay value loss): the real
/// rewards, bootstrapped from `boot` (each step's imagined return). All [B, T]; `rewards`,
/// `terminal` and `last` at t are those of the step that ends at t. Returns the returns
/// and their weights, both [B, T - 1]:
/// R_{T-1} = boot_{T-1},
/// R_t = r_{t+1} + gamma (1 - term_{t+1}) ((1 - c) boot_{t+1} + c R_{t+1}),
/// c = lambda (1 - last_{t+1}): an episode's last step bootstraps wholly from its own
/// return, a terminal one from nothing. The weight is 0 at an episode's last step, whose
/// successor in the sequence belongs to another episode.
pub fn replay_lambda_returns(
    rewards: &Tensor,
    boot: &Tensor,
    terminal: &Tensor,
    last: &Tensor,
    gamma: f64,
    lambda: f64,
) -> (Tensor, Tensor) {
    let t = rewards.size()[1];
    let mut next = boot.select(1, t - 1);
    let mut out = Vec::with_capacity(t as usize - 1);
    for k in (0..t - 1).rev() {
        let live: Tensor = (1.0 - terminal.select(1, k + 1)) * gamma;
        let c: Tensor = (1.0 - last.select(1, k + 1)) * lambda;
        let mix: Tensor = (1.0 - &c) * boot.select(1, k + 1) + &c * &next;
        let r: Tensor = rewards.select(1, k + 1) + live * mix;
        out.push(r.shallow_clone());
        next = r;
    }
    out.reverse();
    let weight = 1.0 - last.narrow(1, 0, t - 1);
    (Tensor::stack(&out, 1), weight)
}

/// Exponential moving averages of the 5th and 95th percentile of returns; returns are
/// scaled by max(1, P95 - P5) (DreamerV3's return normalisation).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PercentileNormalizer {
    pub low: f64,
    pub high: f64,
    pub decay: f64,
    pub lo_q: f64,
    pub hi_q: f64,
}

impl Default for PercentileNormalizer {
    fn default() -> Self {
        PercentileNormalizer {
            low: 0.0,
            high: 0.0,
            decay: 0.99,
            lo_q: 0.05,
            hi_q: 0.95,
        }
    }
}

impl PercentileNormalizer {
    /// Updates the averages with a batch of returns.
    pub fn update(&mut self, returns: &Tensor) {
        let flat = returns.detach().flatten(0, -1).to_kind(Kind::Float);
        let q = Tensor::from_slice(&[self.lo_q as f32, self.hi_q as f32]).to_device(flat.device());
        let qs =
            Vec::<f32>::try_from(flat.quantile(&q, None, false, "linear")).expect("two quantiles");
        self.low = self.decay * self.low + (1.0 - self.decay) * qs[0] as f64;
        self.high = self.decay * self.high + (1.0 - self.decay) * qs[1] as f64;
    }

    /// The divisor of advantages: max(1, high - low).
    pub fn scale(&self) -> f64 {
        (self.high - self.low).max(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn after_an_imagined_end_the_return_goes_on_at_the_restart_value() {
        let _torch = crate::torch_serial();
        // Rewards 1 and 2, continuing with 1 and 0.5, restart value 4, gamma 0.9: the
        // second step earns 2 + 0.9 x 0.5 x 4 = 3.8, the first 1 (it does not end). At
        // lambda 1 with value 10 after: 1 + 0.9 (3.8 + 0.9 x 0.5 x 10) = 8.47.
        let r = Tensor::from_slice(&[1.0f32, 2.0]).reshape([2, 1]);
        let c = Tensor::from_slice(&[1.0f32, 0.5]).reshape([2, 1]);
        let restart = Tensor::from_slice(&[4.0f32]);
        let shaped = with_restart(&r, &c, 0.9, &restart);
        let got = Vec::<f32>::try_from(shaped.reshape([-1])).unwrap();
        assert!(
            (got[0] - 1.0).abs() < 1e-6 && (got[1] - 3.8).abs() < 1e-6,
            "{got:?}"
        );
        let v = Tensor::from_slice(&[99.0f32, 99.0, 10.0]).reshape([3, 1]);
        let got = f64::try_from(lambda_returns(&shaped, &v, &c, 0.9, 1.0).get(0).get(0)).unwrap();
        assert!((got - 8.47).abs() < 1e-5, "{got}");
        // Where nothing ends, the rewards stay as they were.
        let ones = c.ones_like();
        assert!(with_restart(&r, &ones, 0.9, &restart).equal(&r));
    }

    #[test]
    fn at_lambda_1_the_return_is_the_rewards_then_the_last_value() {
        let _torch = crate::torch_serial();
        // Two steps: rewards 1 and 2, continuing with 1 and 0.5, value 10 after, gamma 0.9
        // (the value between, 99, is not counted): 1 + 0.9 (2 + 0.9 x 0.5 x 10) = 6.85.
        let r = Tensor::from_slice(&[1.0f32, 2.0]).reshape([2, 1]);
        let c = Tensor::from_slice(&[1.0f32, 0.5]).reshape([2, 1]);
        let v = Tensor::from_slice(&[99.0f32, 99.0, 10.0]).reshape([3, 1]);
        let got = f64::try_from(lambda_returns(&r, &v, &c, 0.9, 1.0).get(0).get(0)).unwrap();
        assert!((got - 6.85).abs() < 1e-5, "{got}");
    }

    #[test]
    fn lambda_returns_by_hand() {
        let _torch = crate::torch_serial();
        // H = 2, gamma 0.5, lambda 0.5, no terminals.
        // R_2 = V_2 = 4. R_1 = r_2 + 0.5 (0.5 V_2 + 0.5 R_2) = 1 + 0.5 * 4 = 3.
        // R_0 = r_1 + 0.5 (0.5 V_1 + 0.5 R_1) = 1 + 0.5 (1 + 1.5) = 2.25.
        let r = Tensor::from_slice(&[1.0f32, 1.0]);
        let v = Tensor::from_slice(&[0.0f32, 2.0, 4.0]);
        let c = Tensor::from_slice(&[1.0f32, 1.0]);
        let ret = Vec::<f32>::try_from(lambda_returns(&r, &v, &c, 0.5, 0.5)).unwrap();
        assert_eq!(ret, vec![2.25, 3.0]);
        // A terminal at step 1 cuts everything after it: R_0 = r_1 = 1.
        let c = Tensor::from_slice(&[0.0f32, 1.0]);
        let ret = Vec::<f32>::try_from(lambda_returns(&r, &v, &c, 0.5, 0.5)).unwrap();
        assert_eq!(ret[0], 1.0);
        // lambda = 1, gamma = 1: plain sums of rewards plus the last value.
        let c = Tensor::from_slice(&[1.0f32, 1.0]);
        let ret = Vec::<f32>::try_from(lambda_returns(&r, &v, &c, 1.0, 1.0)).unwrap();
        assert_eq!(ret, vec![6.0, 5.0]);
    }

    #[test]
    fn replay_lambda_returns_by_hand() {
        let _torch = crate::torch_serial();
        // One sequence of 4 steps, gamma 0.5, lambda 0.5, rewards r_t = t, boot b_t = 10 t.
        // R_3 = b_3 = 30. R_2 = r_3 + 0.5 (0.5 b_3 + 0.5 R_3) = 3 + 0.5 * 30 = 18.
        // R_1 = 2 + 0.5 (0.5 * 20 + 0.5 * 18) = 2 + 9.5 = 11.5.
        // R_0 = 1 + 0.5 (0.5 * 10 + 0.5 * 11.5) = 1 + 5.375 = 6.375.
        let r = Tensor::from_slice(&[0.0f32, 1.0, 2.0, 3.0]).reshape([1, 4]);
        let b = Tensor::from_slice(&[0.0f32, 10.0, 20.0, 30.0]).reshape([1, 4]);
        let zero = r.zeros_like();
        let (ret, w) = replay_lambda_returns(&r, &b, &zero, &zero, 0.5, 0.5);
        assert_eq!(
            Vec::<f32>::try_from(ret.flatten(0, -1)).unwrap(),
            vec![6.375, 11.5, 18.0]
        );
        assert_eq!(
            Vec::<f32>::try_from(w.flatten(0, -1)).unwrap(),
            vec![1.0; 3]
        );
        // Step 2 ends its episode by the time limit (last, not terminal): R_1 bootstraps
        // wholly from b_2, R_1 = 2 + 0.5 * 20 = 12, and R_2 (across episodes) weighs 0.
        // R_0 = 1 + 0.5 (0.5 * 10 + 0.5 * 12) = 6.5.
        let last = Tensor::from_slice(&[0.0f32, 0.0, 1.0, 0.0]).reshape([1, 4]);
        let (ret, w) = replay_lambda_returns(&r, &b, &zero, &last, 0.5, 0.5);
        assert_eq!(
            Vec::<f32>::try_from(ret.flatten(0, -1)).unwrap()[..2],
            [6.5, 12.0]
        );
        assert_eq!(
            Vec::<f32>::try_from(w.flatten(0, -1)).unwrap(),
            vec![1.0, 1.0, 0.0]
        );
        // Terminal too (a crash): nothing after it counts, R_1 = r_2 = 2,
        // R_0 = 1 + 0.5 (0.5 * 10 + 0.5 * 2) = 4.
        let (ret, _) = replay_lambda_returns(&r, &b, &last, &last, 0.5, 0.5);
        assert_eq!(
            Vec::<f32>::try_from(ret.flatten(0, -1)).unwrap()[..2],
            [4.0, 2.0]
        );
    }

    #[test]
    fn percentile_normalizer_tracks_the_spread() {
        let _torch = crate::torch_serial();
        let mut n = PercentileNormalizer::default();
        // Returns 0..=100: P5 = 5, P95 = 95. One update moves 1% of the way.
        let x = Tensor::arange(101, (Kind::Float, tch::Device::Cpu));
        n.update(&x);
        assert!((n.low - 0.05).abs() < 1e-9 && (n.high - 0.95).abs() < 1e-9);
        assert_eq!(n.scale(), 1.0, "small spreads are not blown up");
        for _ in 0..2000 {
            n.update(&x);
        }
        assert!((n.scale() - 90.0).abs() < 0.01, "{}", n.scale());
    }
}
