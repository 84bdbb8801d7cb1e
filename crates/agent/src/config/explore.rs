//! `[explore]` and `[adapt]`: InDRiVE's curiosity phase and the adaptation after it.

use serde::{Deserialize, Serialize};

/// Task-agnostic exploration (InDRiVE phase 1, design note section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExploreConfig {
    pub ensemble: DisagreementConfig,
    /// r = alpha r_ext + (1 - alpha) r_int (+ steering penalty); 0 in phase 1.
    pub alpha: f64,
    /// -steer_penalty whenever |steer| > steer_delta (paper eq. 5).
    pub steer_penalty: f64,
    pub steer_delta: f64,
    /// Also train a task actor-critic in imagination on the reward head (zero-shot).
    pub task_actor_critic: bool,
    /// Environment steps collected between rounds of updates (the paper: 1000).
    pub collect_chunk: u64,
    /// The intrinsic signal: latent disagreement (InDRiVE), RND or ICM.
    pub signal: Signal,
    /// Width of the feature RND and ICM predict.
    pub feature_dim: i64,
    /// ICM: weight of the forward loss against the inverse loss (Pathak et al.: 0.2).
    pub icm_beta: f64,
}

impl Default for ExploreConfig {
    fn default() -> Self {
        ExploreConfig {
            ensemble: Default::default(),
            alpha: 0.0,
            steer_penalty: 0.5,
            steer_delta: 0.5,
            task_actor_critic: true,
            collect_chunk: 1000,
            signal: Signal::Disagreement,
            feature_dim: 64,
            icm_beta: 0.2,
        }
    }
}

/// The latent disagreement ensemble (`explore.ensemble`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisagreementConfig {
    pub members: usize,
    /// The intrinsic reward's mean per imagined step (every signal is first divided by
    /// its mean over the update's imagined batch).
    pub scale: f64,
    /// Standard deviation across members instead of variance.
    pub use_std: bool,
    pub lr: f64,
    pub eps: f64,
    pub clip: f64,
}

impl Default for DisagreementConfig {
    fn default() -> Self {
        DisagreementConfig {
            members: 8,
            scale: 1.0,
            use_std: false,
            lr: 1e-4,
            eps: 1e-5,
            clip: 100.0,
        }
    }
}

/// Which intrinsic reward drives exploration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Signal {
    /// Variance across an ensemble of latent forward models (Plan2Explore, InDRiVE).
    Disagreement,
    /// Error of a predictor of a fixed random network of the latent state.
    Rnd,
    /// Error of a forward model in a feature space shaped by an inverse model.
    Icm,
}

impl Signal {
    pub fn name(self) -> &'static str {
        match self {
            Signal::Disagreement => "disagreement",
            Signal::Rnd => "rnd",
            Signal::Icm => "icm",
        }
    }
}

/// Adaptation after exploration (`indrive finetune`, design note section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptConfig {
    /// Frozen (the paper): encoder, dynamics and decoders stay as exploration left them;
    /// only the reward head learns the task. Trained: the whole world model keeps learning.
    pub world_model: WorldModelMode,
    /// Updates of the reward head and the task actor-critic on the exploration run's own
    /// replay (its logged task rewards) before any task step: zero-shot in imagination.
    pub offline_updates: u64,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        AdaptConfig {
            world_model: WorldModelMode::Frozen,
            offline_updates: 500,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WorldModelMode {
    Frozen,
    Trained,
}
