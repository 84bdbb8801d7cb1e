//! `[optim]`: the three Adam optimisers' rates, epsilons and gradient clips.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    pub model_lr: f64,
    pub model_eps: f64,
    pub model_clip: f64,
    pub actor_lr: f64,
    pub actor_eps: f64,
    pub actor_clip: f64,
    pub critic_lr: f64,
    pub critic_eps: f64,
    pub critic_clip: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            model_lr: 1e-4,
            model_eps: 1e-8,
            model_clip: 1000.0,
            actor_lr: 3e-5,
            actor_eps: 1e-5,
            actor_clip: 100.0,
            critic_lr: 3e-5,
            critic_eps: 1e-5,
            critic_clip: 100.0,
        }
    }
}
