//! `[actor_critic]`: imagination, the actor's gradient and distribution, the critic, and
//! the reward shaping imagination adds.

use indrive_world::control::ACTION_DIM;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorGrad {
    Dynamics,
    Reinforce,
    /// DreamerV2's mix: `actor_grad_mix` of REINFORCE, the rest through the dynamics.
    Both,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorCriticConfig {
    pub horizon: i64,
    pub gamma: f64,
    pub lambda: f64,
    pub entropy: f64,
    pub min_std: f64,
    pub max_std: f64,
    pub actor_grad: ActorGrad,
    /// REINFORCE's weight in the actor's objective when `actor_grad = "both"` (DreamerV2:
    /// 0.1); the rest is the gradient through the dynamics.
    pub actor_grad_mix: f64,
    /// Percentile return normalisation (DreamerV3); off: advantages as they are.
    pub return_norm: bool,
    /// Slow critic: EMA mix per update and weight of the regulariser toward it (DreamerV3),
    /// or a hard copy every `target_every` updates used for the returns (DreamerV2).
    pub slow_mix: f64,
    pub slow_reg: f64,
    pub target_every: u64,
    /// The task actor-critic's steering penalty (the paper's eq. 5, which InDRiVE adds to
    /// the exploration reward): -steer_penalty in imagination wherever |steer| >
    /// steer_delta; 0, the default, leaves the task reward as it is. A step in the action,
    /// it shapes REINFORCE and passes no gradient through the dynamics.
    pub steer_penalty: f64,
    pub steer_delta: f64,
    /// A binned actor: one list of values per action dimension (steer, then acceleration),
    /// and a categorical over each list (CarDreamer's discrete driving actions are such a
    /// grid). Empty, the default: the bounded normal.
    pub action_bins: Vec<Vec<f64>>,
    /// Weight of the replay value loss (DreamerV3's `repval`, 0.3 there): the critic also
    /// learns lambda-returns of the real rewards along the replayed sequences, bootstrapped
    /// from each start's imagined return (with `imag_last`, from the critic's own value at
    /// the steps before the starts). 0, the default: imagined returns only (the design
    /// note's critic).
    pub replay_value: f64,
    /// Imagination starts from the last this many posterior states of each replayed
    /// sequence only (DreamerV3's `imag_last`); 0, the default: from every one. Adjacent
    /// states of a sequence are much alike, and the actor-critic's cost grows with its
    /// starts: with 4 of 16 it is about a quarter, while the world model still learns
    /// from the whole batch. The last states have seen the most of their sequence.
    pub imag_last: i64,
    /// How many decisions each action dimension's choice lasts (steer, then
    /// acceleration; `hold.rs`): the policy chooses dimension d every `action_hold[d]`-th
    /// decision and at each episode's first, holding it in between, in the worlds, the
    /// evaluations and imagination. Empty, the default: every decision.
    pub action_hold: Vec<u64>,
}

impl Default for ActorCriticConfig {
    fn default() -> Self {
        ActorCriticConfig {
            horizon: 15,
            gamma: 0.99,
            lambda: 0.95,
            entropy: 3e-4,
            min_std: 0.1,
            max_std: 1.0,
            actor_grad: ActorGrad::Dynamics,
            actor_grad_mix: 0.1,
            return_norm: true,
            slow_mix: 0.02,
            slow_reg: 1.0,
            target_every: 0,
            steer_penalty: 0.0,
            steer_delta: 0.5,
            action_bins: Vec::new(),
            replay_value: 0.0,
            imag_last: 0,
            action_hold: Vec::new(),
        }
    }
}

impl ActorCriticConfig {
    pub(super) fn check(&self) -> Result<(), String> {
        // Lists with one entry per action dimension, or none.
        let per_dimension = |key: &str, what: &str, len: usize| {
            if len != 0 && len != ACTION_DIM as usize {
                return Err(format!(
                    "actor_critic.{key} must hold {ACTION_DIM} {what} (steer, acceleration) or none, got {len}"
                ));
            }
            Ok(())
        };
        let bins = &self.action_bins;
        per_dimension("action_bins", "lists", bins.len())?;
        for (d, v) in bins.iter().enumerate() {
            let ascending = v.windows(2).all(|w| w[0] < w[1]);
            if v.len() < 2 || !ascending || v.iter().any(|x| !(-1.0..=1.0).contains(x)) {
                return Err(format!(
                    "actor_critic.action_bins[{d}] must be at least 2 ascending values in [-1, 1], got {v:?}"
                ));
            }
        }
        let hold = &self.action_hold;
        per_dimension("action_hold", "entries", hold.len())?;
        if hold.contains(&0) {
            return Err(format!(
                "actor_critic.action_hold must be at least 1 decision per choice, got {hold:?}"
            ));
        }
        let mix = self.actor_grad_mix;
        if !(0.0..=1.0).contains(&mix) {
            return Err(format!(
                "actor_critic.actor_grad_mix must be from 0 to 1, got {mix}"
            ));
        }
        super::within(
            "actor_critic.replay_value",
            self.replay_value,
            0.0..=f64::INFINITY,
            "a weight (0 or more)",
        )
    }
}
