//! The learner: DreamerV3 (and DreamerV2 as a configuration of it) on libtorch.

pub mod config;
pub mod nn;
pub mod world_model;
