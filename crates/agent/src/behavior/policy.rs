//! The actor's distribution: DreamerV3's bounded normal, or a categorical over each
//! action dimension's values (`actor_critic.action_bins`).

use tch::Tensor;

use crate::nn::dist::{Binned, BoundedNormal};

/// The actor's distribution over actions [N, A].
pub enum Policy {
    Normal(BoundedNormal),
    Binned(Binned),
}

impl Policy {
    /// A sample whose gradient reaches the policy (reparameterised, or straight-through).
    pub fn rsample(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.rsample(),
            Policy::Binned(d) => d.rsample(),
        }
    }

    /// A sample with no gradient path, from the same draws as `rsample`.
    pub fn sample(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.rsample().detach(),
            Policy::Binned(d) => d.sample(),
        }
    }

    /// The greedy action: the normal's mean, or each dimension's most likely value.
    pub fn mode(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.mean.shallow_clone(),
            Policy::Binned(d) => d.mode(),
        }
    }

    pub fn log_prob(&self, a: &Tensor) -> Tensor {
        match self {
            Policy::Normal(d) => d.log_prob(a),
            Policy::Binned(d) => d.log_prob(a),
        }
    }

    /// Log-probability of each action dimension [N, A].
    pub fn log_prob_dims(&self, a: &Tensor) -> Tensor {
        match self {
            Policy::Normal(d) => d.log_prob_dims(a),
            Policy::Binned(d) => d.log_prob_dims(a),
        }
    }

    pub fn entropy(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.entropy(),
            Policy::Binned(d) => d.entropy(),
        }
    }

    /// Entropy of each action dimension [N, A].
    pub fn entropy_dims(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.entropy_dims(),
            Policy::Binned(d) => d.entropy_dims(),
        }
    }
}
