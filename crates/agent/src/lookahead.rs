//! The choice of one binned action dimension learnt by looking ahead in the model: from
//! each imagination start, every value of the dimension is held for its hold's length
//! (`action_hold`, 1 without one) with the policy's other dimensions, and its return, the
//! imagined rewards plus the critic's value after, is compared with the others'. The
//! policy of that dimension then moves toward prior x exp(advantage / eta), MPO's
//! improved policy, by cross-entropy, in place of REINFORCE's score.
//!
//! Why: REINFORCE moves a categorical's logit by its probability times its advantage, so
//! a value the policy has stopped choosing learns next to nothing however much it would
//! pay. On driving the speed collapsed to its top within ~16,000 decisions in every hour
//! (sessions 22-26), and braking for the car ahead, which the model came to rate best
//! (session 25's probe), was never chosen again. The cross-entropy's gradient on the
//! logits is (policy - target), as large for a value at 0.3% as for one at 30%.

use tch::{Kind, Tensor};

/// The improved policy [K, N] from the policy's own probabilities `prior` [K, N] and the
/// held returns `q` [K, N] of each of the K values, with the advantage measured in units
/// of `scale` (the return normaliser's) and `eta` its temperature.
pub fn improved_policy(prior: &Tensor, q: &Tensor, scale: f64, eta: f64) -> Tensor {
    // The largest return is subtracted first: exp of a difference over 0.02 x a range of
    // ~90 returns is exp(50) where returns differ by the range.
    let best = q.amax(&[0i64][..], true);
    let adv = (q - best) / (scale * eta);
    let w = prior.clamp_min(1e-8).log() + adv;
    w.softmax(0, Kind::Float)
}

/// The cross-entropy of the policy's log-probabilities `logp` [K, N] against `target`
/// [K, N] (held constant), averaged over the N states.
pub fn cross_entropy(target: &Tensor, logp: &Tensor) -> Tensor {
    -(target.detach() * logp)
        .sum_dim_intlist(0, false, Kind::Float)
        .mean(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(t: &Tensor) -> Vec<f64> {
        Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
    }

    #[test]
    fn the_improved_policy_by_hand() {
        let _torch = crate::torch_serial();
        // One state, two values: prior 0.9 / 0.1, returns 10 and 12 under a scale of 50
        // and eta 0.02, so advantages (10 - 12) / 1 = -2 and 0: the weights 0.9 e^-2 and
        // 0.1, normalised: 0.1218 / 0.2218 = 0.549 and 0.451.
        let prior = Tensor::from_slice(&[0.9f32, 0.1]).reshape([2, 1]);
        let q = Tensor::from_slice(&[10.0f32, 12.0]).reshape([2, 1]);
        let p = values(&improved_policy(&prior, &q, 50.0, 0.02));
        let a = 0.9 * (-2.0f64).exp();
        assert!((p[0] - a / (a + 0.1)).abs() < 1e-6, "{p:?}");
        assert!((p[1] - 0.1 / (a + 0.1)).abs() < 1e-6, "{p:?}");
        // Equal returns keep the prior; a value the prior had all but dropped comes back
        // when it pays: at 0.3%, 5 returns better over eta x scale = 1 gives it 0.3 e^5 %.
        let same = improved_policy(
            &prior,
            &Tensor::full([2, 1], 3.0, (Kind::Float, tch::Device::Cpu)),
            50.0,
            0.02,
        );
        assert!((values(&same)[0] - 0.9).abs() < 1e-6);
        let prior = Tensor::from_slice(&[0.997f32, 0.003]).reshape([2, 1]);
        let q = Tensor::from_slice(&[0.0f32, 5.0]).reshape([2, 1]);
        let p = values(&improved_policy(&prior, &q, 50.0, 0.02));
        let b = 0.003 * 5.0f64.exp();
        assert!((p[1] - b / (b + 0.997)).abs() < 1e-5, "{p:?}");
        assert!(p[1] > 0.3);
        // Columns are states, each normalised on its own; huge returns do not overflow.
        let q = Tensor::from_slice(&[1e6f32, 0.0, 0.0, 1e6]).reshape([2, 2]);
        let p = values(&improved_policy(
            &Tensor::full([2, 2], 0.5, (Kind::Float, tch::Device::Cpu)),
            &q,
            1.0,
            0.1,
        ));
        assert_eq!(p, vec![1.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn the_cross_entropy_pulls_a_dropped_value_as_hard_as_a_kept_one() {
        let _torch = crate::torch_serial();
        // Its gradient on the logits is softmax - target, whatever the softmax.
        for p0 in [0.5f64, 0.003] {
            let logits = Tensor::from_slice(&[(1.0 - p0).ln() as f32, p0.ln() as f32])
                .reshape([2, 1])
                .set_requires_grad(true);
            let target = Tensor::from_slice(&[0.2f32, 0.8]).reshape([2, 1]);
            cross_entropy(&target, &logits.log_softmax(0, Kind::Float)).backward();
            let g = values(&logits.grad());
            assert!((g[1] - (p0 - 0.8)).abs() < 1e-5, "{p0}: {g:?}");
            assert!((g[0] - (1.0 - p0 - 0.2)).abs() < 1e-5, "{p0}: {g:?}");
        }
    }
}
