//! How closely our reading of a map agrees with another reading of it (CARLA's): per
//! waypoint position, heading, width and junction flag; the topology edge sets; the lanes
//! that projections land on.

use std::collections::{BTreeSet, HashSet};

use serde::Serialize;

use super::carla_compat::CarlaProjector;
use super::reading::{Reading, ReadingWaypoint};
use super::{angle_diff, RoadMap};

/// Tolerances of the agreement (those of the project's issue on roads).
pub const POSITION_TOL_M: f64 = 0.02;
pub const HEADING_TOL_DEG: f64 = 0.2;
pub const WIDTH_TOL_M: f64 = 0.01;
pub const PROJECTION_TOL_M: f64 = 0.05;
pub const PROJECTION_SHARE: f64 = 0.99;

pub type Edge = ((i64, i32), (i64, i32));

#[derive(Debug, Clone, Serialize)]
pub struct Agreement {
    pub waypoints: usize,
    /// CARLA waypoints whose (road, lane, s) we cannot place at all.
    pub unmatched: usize,
    /// Waypoints our generate_waypoints gives that CARLA's does not, and the reverse.
    pub extra_ours: usize,
    pub missing_ours: usize,
    pub max_position_err_m: f64,
    pub max_heading_err_deg: f64,
    pub max_width_err_m: f64,
    pub junction_mismatches: usize,
    /// Waypoints whose left or right lane marking type differs.
    pub marking_mismatches: usize,
    pub position_failures: usize,
    pub heading_failures: usize,
    pub width_failures: usize,
    pub edges_theirs: usize,
    pub edges_ours: usize,
    pub edges_missing: Vec<Edge>,
    pub edges_extra: Vec<Edge>,
    pub projections: usize,
    pub projections_agree: usize,
    pub projection_share: f64,
    /// The first disagreeing projections: query, theirs, ours.
    pub projection_misses: Vec<ProjectionMiss>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProjectionMiss {
    pub query: (f64, f64),
    /// (road, lane, s, x, y)
    pub theirs: (i64, i32, f64, f64, f64),
    pub ours: Option<(i64, i32, f64, f64, f64)>,
}

impl Agreement {
    pub fn passes(&self) -> bool {
        self.unmatched == 0
            && self.position_failures == 0
            && self.heading_failures == 0
            && self.width_failures == 0
            && self.junction_mismatches == 0
            && self.marking_mismatches == 0
            && self.edges_missing.is_empty()
            && self.edges_extra.is_empty()
            && (self.projections == 0 || self.projection_share >= PROJECTION_SHARE)
    }

    /// The first few disagreements, for a test failure message.
    pub fn summary(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

fn key(w: &ReadingWaypoint) -> (i64, i32, i64) {
    (w.road, w.lane, (w.s * 1000.0).round() as i64)
}

fn edge(a: &ReadingWaypoint, b: &ReadingWaypoint) -> Edge {
    ((a.road, a.lane), (b.road, b.lane))
}

/// Compares our reading of `map` against `theirs`.
pub fn compare(map: &RoadMap, theirs: &Reading) -> Agreement {
    let mut a = Agreement {
        waypoints: theirs.waypoints.len(),
        unmatched: 0,
        extra_ours: 0,
        missing_ours: 0,
        max_position_err_m: 0.0,
        max_heading_err_deg: 0.0,
        max_width_err_m: 0.0,
        junction_mismatches: 0,
        marking_mismatches: 0,
        position_failures: 0,
        heading_failures: 0,
        width_failures: 0,
        edges_theirs: 0,
        edges_ours: 0,
        edges_missing: vec![],
        edges_extra: vec![],
        projections: theirs.projections.len(),
        projections_agree: 0,
        projection_share: 1.0,
        projection_misses: vec![],
    };
    for w in &theirs.waypoints {
        let ours = map
            .road_index
            .get(&w.road)
            .and_then(|&ri| map.graph.lane(ri, w.section, w.lane))
            .map(|li| map.waypoint_on(li, w.s))
            .or_else(|| map.waypoint_xodr(w.road, w.lane, w.s));
        let Some(o) = ours else {
            a.unmatched += 1;
            continue;
        };
        let pos = (o.x - w.x).hypot(o.y - w.y);
        let hdg = angle_diff(o.heading, w.heading).to_degrees();
        let wid = (o.width - w.width).abs();
        a.max_position_err_m = a.max_position_err_m.max(pos);
        a.max_heading_err_deg = a.max_heading_err_deg.max(hdg);
        a.max_width_err_m = a.max_width_err_m.max(wid);
        a.position_failures += (pos > POSITION_TOL_M) as usize;
        a.heading_failures += (hdg > HEADING_TOL_DEG) as usize;
        a.width_failures += (wid > WIDTH_TOL_M) as usize;
        a.junction_mismatches += (o.junction.is_some() != w.junction) as usize;
        let marks_differ = o.left_marking.carla_name() != w.left_marking
            || o.right_marking.carla_name() != w.right_marking;
        a.marking_mismatches += marks_differ as usize;
    }
    let theirs_keys: HashSet<_> = theirs.waypoints.iter().map(key).collect();
    let ours_keys: HashSet<_> = map
        .generate_waypoints(theirs.spacing_m)
        .iter()
        .map(|w| key(&w.into()))
        .collect();
    a.extra_ours = ours_keys.difference(&theirs_keys).count();
    a.missing_ours = theirs_keys.difference(&ours_keys).count();

    let theirs_edges: BTreeSet<Edge> = theirs
        .topology
        .iter()
        .map(|e| edge(&e.from, &e.to))
        .collect();
    let ours_edges: BTreeSet<Edge> = map
        .topology()
        .iter()
        .map(|(f, t)| edge(&f.into(), &t.into()))
        .collect();
    a.edges_theirs = theirs_edges.len();
    a.edges_ours = ours_edges.len();
    a.edges_missing = theirs_edges.difference(&ours_edges).copied().collect();
    a.edges_extra = ours_edges.difference(&theirs_edges).copied().collect();

    let carla = CarlaProjector::build(map);
    for p in &theirs.projections {
        if let Some(w) = carla.project(map, p.qx, p.qy) {
            let w = &w;
            let same_lane = w.road_id == p.nearest.road && w.lane == p.nearest.lane;
            let close = (w.x - p.nearest.x).hypot(w.y - p.nearest.y) <= PROJECTION_TOL_M;
            a.projections_agree += (same_lane && close) as usize;
            if !(same_lane && close) && a.projection_misses.len() < 20 {
                let n = &p.nearest;
                a.projection_misses.push(ProjectionMiss {
                    query: (p.qx, p.qy),
                    theirs: (n.road, n.lane, n.s, n.x, n.y),
                    ours: Some((w.road_id, w.lane, w.s, w.x, w.y)),
                });
            }
        }
    }
    if a.projections > 0 {
        a.projection_share = a.projections_agree as f64 / a.projections as f64;
    }
    a
}
