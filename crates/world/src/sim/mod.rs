//! The world in motion: vehicles, car following, traffic, traffic lights, weather.

pub mod collision;
pub mod idm;
pub mod lights;
pub mod traffic;
pub mod vehicle;
pub mod weather;
