//! The JSON schema of a map reading (waypoints, topology, projections): the one CARLA's
//! client library produces through `shared/tools/carla_oracle.py` and the one
//! `indrive map waypoints` prints, so the two can be compared file against file.

use serde::{Deserialize, Serialize};

use super::{RoadMap, Waypoint};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ReadingWaypoint {
    pub road: i64,
    pub section: usize,
    pub lane: i32,
    pub s: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub heading: f64,
    pub width: f64,
    pub junction: bool,
    pub junction_id: Option<i64>,
    pub left_marking: String,
    pub right_marking: String,
    pub lane_change: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ReadingEdge {
    pub from: ReadingWaypoint,
    pub to: ReadingWaypoint,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ReadingProjection {
    pub qx: f64,
    pub qy: f64,
    pub nearest: ReadingWaypoint,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Reading {
    pub source: String,
    pub spacing_m: f64,
    pub frame: String,
    pub oracle: String,
    pub waypoints: Vec<ReadingWaypoint>,
    pub topology: Vec<ReadingEdge>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub projections: Vec<ReadingProjection>,
}

fn round(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (v * f).round() / f
}

impl From<&Waypoint> for ReadingWaypoint {
    fn from(w: &Waypoint) -> Self {
        ReadingWaypoint {
            road: w.road_id,
            section: w.section,
            lane: w.lane,
            s: round(w.s, 4),
            x: round(w.x, 4),
            y: round(w.y, 4),
            z: 0.0,
            heading: round(w.heading, 6),
            width: round(w.width, 4),
            junction: w.junction.is_some(),
            junction_id: w.junction,
            left_marking: w.left_marking.carla_name().to_string(),
            right_marking: w.right_marking.carla_name().to_string(),
            lane_change: w.lane_change.carla_name().to_string(),
        }
    }
}

impl Reading {
    /// Our reading of a map, in the schema of CARLA's.
    pub fn of(map: &RoadMap, spacing: f64, queries: &[(f64, f64)]) -> Reading {
        Reading {
            source: map.source.clone(),
            spacing_m: spacing,
            frame: "OpenDRIVE (x, y right-handed; heading in radians, CCW from +x)".into(),
            oracle: format!("indrive {}", env!("CARGO_PKG_VERSION")),
            waypoints: map
                .generate_waypoints(spacing)
                .iter()
                .map(Into::into)
                .collect(),
            topology: map
                .topology()
                .iter()
                .map(|(a, b)| ReadingEdge {
                    from: a.into(),
                    to: b.into(),
                })
                .collect(),
            projections: queries
                .iter()
                .filter_map(|&(qx, qy)| {
                    map.project(qx, qy).map(|p| ReadingProjection {
                        qx,
                        qy,
                        nearest: (&p.waypoint).into(),
                    })
                })
                .collect(),
        }
    }
}
