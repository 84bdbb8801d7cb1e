//! The learner: DreamerV3 (and DreamerV2 as a configuration of it) on libtorch.

pub mod behavior;
pub mod bursts;
pub mod config;
pub mod control;
pub mod curiosity;
pub mod dream;
pub mod episode;
pub mod explore;
pub mod hold;
pub mod lookahead;
pub mod nn;
pub mod probe;
pub mod replay;
pub mod tb;
pub mod toy;
pub mod train;
pub mod world_model;
