//! What imagined steps are paid: the reward head (with the infraction penalty charged by
//! the continue head where it carries it), and the paper's steering penalties, functions
//! of the actions that imagination applies exactly.

use tch::{Kind, Tensor};

use crate::nn::features::Features;
use crate::world_model::WorldModel;

/// Reward of imagined steps: (world model, features before [H, N, F], actions taken
/// [H, N, A], features after [H, N, F]) -> [H, N].
pub type RewardFn<'a> = dyn Fn(&WorldModel, &Features, &Tensor, &Features) -> Tensor + 'a;

/// The learned reward head: the default reward of imagination.
pub fn head_reward(
    wm: &WorldModel,
    _before: &Features,
    _action: &Tensor,
    after: &Features,
) -> Tensor {
    wm.reward_of_features(after)
}

/// The reward head, with the infraction penalty charged by the continue head where
/// `end_penalty` > 0 (`model.penalty_by_continue`, under which the head learnt the reward
/// without it): r(s') - penalty x (1 - cont(s')), the penalty at the chance that the
/// episode ends at s', so that the reward and the end of an imagined crash agree.
pub fn task_head_reward(wm: &WorldModel, after: &Features, end_penalty: f64) -> Tensor {
    let r = wm.reward_of_features(after);
    if end_penalty > 0.0 {
        r + (wm.cont_of_features(after) - 1.0) * end_penalty
    } else {
        r
    }
}

/// The paper's steering penalty (eq. 5) on actions [..., A] (steer first): `-penalty` where
/// |steer| > `delta`, else 0. A function of the action, so imagination applies it exactly.
pub fn steering_penalty(action: &Tensor, delta: f64, penalty: f64) -> Tensor {
    action.select(-1, 0).abs().gt(delta).to_kind(Kind::Float) * (-penalty)
}
