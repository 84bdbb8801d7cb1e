//! CARLA's own way of answering `get_waypoint(location, project_to_road=True)`, for
//! comparing against its readings.
//!
//! CARLA does not project onto the true lane centre: it keeps chords of each lane in an
//! R-tree (one chord for a straight lane; on curves a new chord whenever the heading has
//! turned more than pi/100 in 1 m steps, or the chord has grown past 100 m), finds the
//! nearest chord and walks the distance along the chord as s. A chord's ends lie just
//! inside its lane section, so a lane offset or width that jumps at the section's end
//! does not move them. Off the lane centre on a curve this puts s some centimetres to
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
/// CARLA's longest chord on a curved lane, in metres of s.
const MAX_CHORD: f64 = 100.0;
const EPS: f64 = 1e-6;

pub struct CarlaProjector {
    chords: LaneGraph,
    index: SpatialIndex,
}

/// CARLA's `Lane::IsStraight` (0.9.16): one line geometry over the whole section and an
/// elevation without quadratic or cubic terms. Widths do not count: a lane that widens
/// along a line is one chord.
fn is_straight(road: &Road, section: usize, lane: i32) -> bool {
    if road.curved_elevation {
        return false;
    }
    let sec = &road.sections[section];
    let Some(g) = record_at(&road.plan_view, sec.s, |g| g.s) else {
        return false;
    };
    if g.shape != Shape::Line || sec.s < g.s || sec.end > g.s + g.length {
        return false;
    }
    sec.lane(lane).is_some()
}

impl CarlaProjector {
    pub fn build(map: &RoadMap) -> Self {
        let mut chords = map.graph.clone();
        for gl in &mut chords.lanes {
            let road = &map.roads[gl.road];
            let pose = |s: f64| lane_pose(road, gl.section, gl.lane, s).expect("graph lane");
            let (lo, hi) = (gl.s_start + EPS, gl.s_end - EPS);
            let mut verts = vec![lo, hi];
            if !is_straight(road, gl.section, gl.lane) && hi > lo {
                let dir = gl.direction();
                let (mut s, exit) = if gl.lane < 0 { (lo, hi) } else { (hi, lo) };
                let mut cur = (s, pose(s).heading);
                loop {
                    let delta = STEP.min((exit - s) * dir - EPS);
                    if delta < EPS {
                        break;
                    }
                    s += dir * delta;
                    let h = pose(s).heading;
                    if angle_diff(cur.1, h) > ANGLE_THRESHOLD || (s - cur.0).abs() > MAX_CHORD {
                        verts.push(s);
                        cur = (s, h);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// One road of `length` m along x with a lane each way, its plan view, elevation and
    /// lane offsets given, and lane sections starting at `sections`.
    fn road(
        length: f64,
        geometry: &str,
        elevation: &str,
        offsets: &str,
        sections: &[f64],
    ) -> RoadMap {
        let secs: String = sections
            .iter()
            .map(|s| {
                format!(
                    r#"<laneSection s="{s}">
        <left><lane id="1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/></lane></left>
        <center><lane id="0" type="none"/></center>
        <right><lane id="-1" type="driving"><width sOffset="0" a="3.5" b="0" c="0" d="0"/></lane></right>
      </laneSection>"#
                )
            })
            .collect();
        let text = format!(
            r#"<?xml version="1.0"?>
<OpenDRIVE>
  <header revMajor="1" revMinor="4"/>
  <road id="1" length="{length}" junction="-1">
    <planView><geometry s="0" x="0" y="0" hdg="0" length="{length}">{geometry}</geometry></planView>
    <elevationProfile>{elevation}</elevationProfile>
    <lanes>{offsets}{secs}</lanes>
  </road>
</OpenDRIVE>
"#
        );
        RoadMap::from_xodr(&text, "test.xodr").unwrap()
    }

    /// The chord ends of the right lane of the first section.
    fn first_right_chords(p: &CarlaProjector) -> &[CentreSample] {
        let gl = p
            .chords
            .lanes
            .iter()
            .find(|l| l.lane == -1 && l.section == 0);
        &gl.unwrap().samples
    }

    /// The s of the chord ends of the right lane of the first section.
    fn chord_ends(map: &RoadMap) -> Vec<f64> {
        let p = CarlaProjector::build(map);
        first_right_chords(&p).iter().map(|c| c.s).collect()
    }

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
    }

    #[test]
    fn a_gentle_arc_is_cut_into_chords_of_at_most_101_m() {
        // 250 m at curvature 1e-4 turn 0.025 rad in all, under the 1.8 degree threshold:
        // only the length cuts, after 101 one-metre steps from each chord's start.
        let m = road(250.0, r#"<arc curvature="0.0001"/>"#, "", "", &[0.0]);
        let ends = chord_ends(&m);
        assert!(
            close(&ends, &[EPS, EPS + 101.0, EPS + 202.0, 250.0 - EPS]),
            "{ends:?}"
        );
    }

    #[test]
    fn a_line_is_one_chord_unless_its_elevation_bends() {
        let flat = r#"<elevation s="0" a="0" b="0.01" c="0" d="0"/>"#;
        let bent = r#"<elevation s="0" a="0" b="0" c="1e-15" d="0"/>"#;
        let one = chord_ends(&road(150.0, "<line/>", flat, "", &[0.0]));
        assert!(close(&one, &[EPS, 150.0 - EPS]), "{one:?}");
        let cut = chord_ends(&road(150.0, "<line/>", bent, "", &[0.0]));
        assert!(close(&cut, &[EPS, EPS + 101.0, 150.0 - EPS]), "{cut:?}");
    }

    #[test]
    fn a_lane_offset_that_jumps_where_a_section_ends_leaves_its_chord_in_place() {
        // Offset 3.5 m over the first section, 0 from s = 10: the right lane's centre is at
        // t = 3.5 - 1.75 = 1.75 up to its section's end, not at the next section's -1.75.
        let offsets = r#"<laneOffset s="0" a="3.5" b="0" c="0" d="0"/><laneOffset s="10" a="0" b="0" c="0" d="0"/>"#;
        let m = road(30.0, "<line/>", "", offsets, &[0.0, 10.0]);
        let p = CarlaProjector::build(&m);
        let ys: Vec<f64> = first_right_chords(&p).iter().map(|c| c.y).collect();
        assert!(close(&ys, &[1.75, 1.75]), "{ys:?}");
        // A point beside the section's end projects onto the first section's lane.
        let w = p.project(&m, 9.9, 2.5).unwrap();
        assert_eq!((w.section, w.lane), (0, -1));
        assert!((w.y - 1.75).abs() < 1e-6, "{w:?}");
    }

    #[test]
    fn at_its_sections_end_a_lane_keeps_the_offset_of_its_section() {
        // The seam of Town06's shifted lanes: section 0's right lane ends where it ran
        // (t = 1.75), section 1's starts at t = -1.75; no gap opens in the lane between.
        let offsets = r#"<laneOffset s="0" a="3.5" b="0" c="0" d="0"/><laneOffset s="10" a="0" b="0" c="0" d="0"/>"#;
        let m = road(30.0, "<line/>", "", offsets, &[0.0, 10.0]);
        let r = &m.roads[0];
        assert!((r.lane_t(0, -1, 10.0, 0.5).unwrap().0 - 1.75).abs() < 1e-12);
        assert!((r.lane_t(0, -1, 9.0, 0.5).unwrap().0 - 1.75).abs() < 1e-12);
        assert!((r.lane_t(1, -1, 10.0, 0.5).unwrap().0 + 1.75).abs() < 1e-12);
    }
}
