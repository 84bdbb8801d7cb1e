//! indrive's driving world: OpenDRIVE roads and the lane graph (`map`), rendering (`render`).
//!
//! This crate builds and tests without the learning code.

pub mod map;
pub mod render;

pub use map::RoadMap;
