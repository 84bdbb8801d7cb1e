//! Weather: how much grip the road gives and how far and how cleanly the sensor sees.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Weather {
    Clear,
    Wet,
    Rain,
    Fog,
    Night,
}

impl Weather {
    pub const ALL: [Weather; 5] = [
        Weather::Clear,
        Weather::Wet,
        Weather::Rain,
        Weather::Fog,
        Weather::Night,
    ];

    /// Tyre-road friction coefficient (dry asphalt 1.0, wet 0.7, heavy rain 0.55).
    pub fn grip(self) -> f64 {
        match self {
            Weather::Clear | Weather::Night => 1.0,
            Weather::Fog => 0.9,
            Weather::Wet => 0.7,
            Weather::Rain => 0.55,
        }
    }

    /// How far the sensor sees other road users and lights, metres (None: the whole view).
    pub fn sensor_range(self) -> Option<f64> {
        match self {
            Weather::Fog => Some(14.0),
            Weather::Night => Some(18.0),
            Weather::Rain => Some(24.0),
            _ => None,
        }
    }

    /// Share of sensor pixels replaced by noise.
    pub fn noise(self) -> f64 {
        match self {
            Weather::Rain => 0.02,
            Weather::Fog | Weather::Night => 0.01,
            _ => 0.0,
        }
    }

    pub fn parse(s: &str) -> Option<Weather> {
        Weather::ALL.into_iter().find(|w| w.name() == s)
    }

    pub fn name(self) -> &'static str {
        match self {
            Weather::Clear => "clear",
            Weather::Wet => "wet",
            Weather::Rain => "rain",
            Weather::Fog => "fog",
            Weather::Night => "night",
        }
    }
}
