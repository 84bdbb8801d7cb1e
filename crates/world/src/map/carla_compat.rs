//! CARLA's own way of answering `get_waypoint(location, project_to_road=True)`, for
//! comparing against its readings.
//!
//! CARLA does not project onto the true lane centre: it keeps chords of each lane in an
//! R-tree (one chord for a straight lane; on curves a new chord whenever the heading has
//! turned more than pi/100 in 1 m steps), finds the nearest chord and walks the distance
//! along the chord as s. Off the lane centre on a curve this puts s some centimetres to
//! decimetres from the true foot point. `RoadMap::project` gives the true foot point; this
//! module reproduces CARLA's answer so the two readings can be compared like for like.

use super::geometry::Shape;
use super::graph::{lane_pose, CentreSample, LaneGraph};
use super::index::SpatialIndex;
use super::road::{record_at, Road};
use super::{angle_diff, RoadMap, Waypoint};

/// CARLA's chord threshold: 1.8 degrees of heading change.
const ANGLE_THRESHOLD: f64 = std::f64::consts::PI / 100.0;
const STEP: f64 = 1.0;
const EPS: f64 = 1e-6;

pub struct CarlaProjector {
    chords: LaneGraph,
    index: SpatialIndex,
}

/// CARLA's `Lane::IsStraight`: one line geometry over the whole section and widths at most
/// linear.
fn is_straight(road: &Road, section: usize, lane: i32) -> bool {
    let sec = &road.sections[section];
    let Some(g) = record_at(&road.plan_view, sec.s, |g| g.s) else {
        return false;
    };
    if g.shape != Shape::Line || sec.s < g.s || sec.end > g.s + g.length {
        return false;
    }
    sec.lane(lane).is_some_and(|l| {
        l.widths
            .iter()
            .all(|w| w.c.abs() == 0.0 && w.d.abs() == 0.0)
    })
}

impl CarlaProjector {
    pub fn build(map: &RoadMap) -> Self {
        let mut chords = map.graph.clone();
        for gl in &mut chords.lanes {
            let road = &map.roads[gl.road];
            let pose = |s: f64| lane_pose(road, gl.section, gl.lane, s).expect("graph lane");
            let mut verts = vec![gl.s_start, gl.s_end];
            if !is_straight(road, gl.section, gl.lane) {
                let dir = gl.direction();
                let exit = if gl.lane < 0 { gl.s_end } else { gl.s_start };
                let mut cur = pose(gl.entry_s()).heading;
                let mut s = gl.entry_s();
                loop {
                    let delta = STEP.min((exit - s) * dir - EPS);
                    if delta < EPS {
                        break;
                    }
                    s += dir * delta;
                    let h = pose(s).heading;
                    if angle_diff(cur, h) > ANGLE_THRESHOLD {
                        verts.push(s);
                        cur = h;
                    }
                }
            }
            verts.sort_by(f64::total_cmp);
            verts.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
            gl.samples = verts
                .into_iter()
                .map(|s| {
                    let p = pose(s);
                    CentreSample { s, x: p.x, y: p.y }
                })
                .collect();
        }
        let index = SpatialIndex::build(&chords);
        CarlaProjector { chords, index }
    }

    /// The waypoint CARLA would return for (x, y).
    pub fn project(&self, map: &RoadMap, x: f64, y: f64) -> Option<Waypoint> {
        let near = self.index.nearest(&self.chords, x, y, |_| true)?;
        let gl = &self.chords.lanes[near.lane];
        let (a, b) = (gl.samples[near.sample], gl.samples[near.sample + 1]);
        let chord = (b.x - a.x).hypot(b.y - a.y);
        // Travel runs a -> b on right lanes (increasing s) and b -> a on left lanes.
        let s = if gl.lane < 0 {
            (a.s + near.frac * chord).min(b.s)
        } else {
            (b.s - (1.0 - near.frac) * chord).max(a.s)
        };
        Some(map.waypoint_on(near.lane, s))
    }
}
