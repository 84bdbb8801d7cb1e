//! DreamerV3's replay value loss: the critic also learns lambda-returns of the real
//! rewards along the replayed sequences, bootstrapped from each start's imagined return
//! (and, before the starts, from its own value), so that it learns what really followed a
//! state even where a young model dreams it wrong.

use tch::{Kind, Tensor};

use super::ActorCritic;
use crate::nn::features::Features;
use crate::nn::returns::replay_lambda_returns;

/// What the replayed batch itself says about returns, for DreamerV3's replay value loss:
/// [B, T] each, in the order of the batch's posterior states (the starts of imagination),
/// at t about the step that ends at t. `reward`: the real reward with whatever shaping
/// imagination adds (the steering penalty of the action that led there); `terminal`,
/// `last`: 1 where the episode ended there (`last` also where it was cut off).
pub struct ReplayTargets {
    pub reward: Tensor,
    pub terminal: Tensor,
    pub last: Tensor,
    /// The replayed steps before the starts, where imagination starts from the last
    /// states of each sequence only (`imag_last`) and the replay value loss is on.
    pub earlier: Option<EarlierSteps>,
}

/// The replayed steps before imagination's starts (the first T - n of each sequence, where
/// it starts from the last n): their posterior features [B, T - n, F] and what the replay
/// says about them, [B, T - n] each as in `ReplayTargets`. With them the replay value loss
/// runs along whole sequences, bootstrapped from the critic's own value where there is no
/// imagined return (plain TD(lambda) on the replayed steps), so that it still sees what
/// followed every replayed state while imagination starts from a quarter of them.
pub struct EarlierSteps {
    pub feat: Tensor,
    pub reward: Tensor,
    pub terminal: Tensor,
    pub last: Tensor,
}

impl ActorCritic {
    /// The replay value loss (unweighted) and the replayed returns [B, T - 1], from the
    /// critic's outputs `out` [H, N, ...] and imagined returns `ret` [H, N] at the starts
    /// (and the slow critic's values there, `slow_target`, under its regulariser).
    pub(super) fn replay_value_loss(
        &self,
        rp: &ReplayTargets,
        out: &Tensor,
        ret: &Tensor,
        slow_target: Option<&Tensor>,
    ) -> (Tensor, Tensor) {
        let (b, n) = (rp.reward.size()[0], rp.reward.size()[1]);
        // At the starts: the critic's outputs and the imagined returns.
        let mut outs = out.get(0).reshape([b, n, -1]);
        let mut boot = ret.get(0).detach().reshape([b, n]);
        let mut slows = slow_target.as_ref().map(|s| s.get(0).reshape([b, n]));
        let (mut reward, mut terminal, mut last) = (
            rp.reward.shallow_clone(),
            rp.terminal.shallow_clone(),
            rp.last.shallow_clone(),
        );
        if let Some(e) = &rp.earlier {
            // Before them: the critic's outputs and its own values.
            let e_out = self.critic.forward(&e.feat.detach());
            let before_after = |x: &Tensor, y: &Tensor| Tensor::cat(&[x, y], 1);
            boot = before_after(&self.value_of_out(&e_out).detach(), &boot);
            outs = before_after(&e_out, &outs);
            slows = slows.map(|s| {
                let e_slow = tch::no_grad(|| {
                    self.value_with(&self.slow, &Features::dense(e.feat.shallow_clone()))
                });
                before_after(&e_slow, &s)
            });
            reward = before_after(&e.reward, &reward);
            terminal = before_after(&e.terminal, &terminal);
            last = before_after(&e.last, &last);
        }
        let t = reward.size()[1];
        let (rret, rw) = replay_lambda_returns(
            &reward,
            &boot,
            &terminal,
            &last,
            self.cfg.gamma,
            self.cfg.lambda,
        );
        // The critic's outputs at the replayed steps, the last of each sequence apart
        // (it has no successor to learn from).
        let out0 = outs.narrow(1, 0, t - 1);
        let mut l = self.critic_loss_of(&out0, &rret);
        if let Some(slow) = &slows {
            l += self.critic_loss_of(&out0, &slow.narrow(1, 0, t - 1)) * self.cfg.slow_reg;
        }
        ((rw * l).mean(Kind::Float), rret)
    }
}
