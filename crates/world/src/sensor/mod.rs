//! What the agent sees: an ego-centric bird's-eye view of semantic classes, stacked over
//! frames, and a vector of the car's own state.

pub mod bev;
pub mod classes;
pub mod raster;
