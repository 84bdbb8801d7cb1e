//! Roads: OpenDRIVE in, a lane graph with CARLA-style queries out.
//!
//! `RoadMap::load` reads an .xodr file, builds the lane graph and its spatial index; the
//! query names follow CARLA's Map API (`generate_waypoints`, `waypoint_xodr`, `project`
//! for `get_waypoint(project_to_road=True)`, `topology`, `left_lane` / `right_lane`).

pub mod agreement;
pub mod carla_compat;
pub mod error;
pub mod generate;
pub mod geometry;
pub mod graph;
pub mod index;
pub mod opendrive;
pub mod reading;
pub mod road;
pub mod towns;
pub mod write;

use std::collections::HashMap;
use std::path::Path;

pub use error::MapError;
pub use graph::{lane_pose, GraphLane, LaneGraph, LanePose};
pub use road::{Junction, LaneType, MarkType, Road, Signal};

use geometry::wrap_angle;

/// Narrowest a lane may be anywhere along it for a route to follow it, metres: a car's
/// width with a quarter metre either side.
pub const MIN_ROUTE_WIDTH: f64 = 2.5;

/// CARLA's `EPSILON` (10 machine epsilons), the tolerance of its s loops.
const CARLA_EPSILON: f64 = 10.0 * f64::EPSILON;
use index::SpatialIndex;

/// A loaded map: roads, junctions, lane graph and spatial index.
#[derive(Debug, Clone)]
pub struct RoadMap {
    /// File name (or built-in town name) the map came from.
    pub source: String,
    pub roads: Vec<Road>,
    pub junctions: Vec<Junction>,
    pub road_index: HashMap<i64, usize>,
    pub graph: LaneGraph,
    pub index: SpatialIndex,
}

/// Which lane changes the markings allow, as CARLA's `carla.LaneChange` names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaneChange {
    None,
    Right,
    Left,
    Both,
}

impl LaneChange {
    pub fn carla_name(self) -> &'static str {
        match self {
            LaneChange::None => "NONE",
            LaneChange::Right => "Right",
            LaneChange::Left => "Left",
            LaneChange::Both => "Both",
        }
    }
}

/// A point on the centre of a driving lane, as CARLA's `carla.Waypoint` describes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Index into the graph's lanes.
    pub lane_index: usize,
    pub road_id: i64,
    pub section: usize,
    pub lane: i32,
    pub s: f64,
    pub x: f64,
    pub y: f64,
    /// Direction of travel, radians CCW from +x, in (-pi, pi].
    pub heading: f64,
    pub width: f64,
    pub junction: Option<i64>,
    pub left_marking: MarkType,
    pub right_marking: MarkType,
    pub lane_change: LaneChange,
}

/// A query point projected onto the nearest driving lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub waypoint: Waypoint,
    /// Signed distance of the query from the lane centre, positive to the left of travel.
    pub lateral: f64,
    /// Distance from the query to the lane centre.
    pub distance: f64,
}

/// A neighbouring lane of a waypoint's lane, at the same s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    pub lane: i32,
    pub kind: LaneType,
    /// Whether traffic on it runs the same way as on the waypoint's lane.
    pub same_direction: bool,
    /// The neighbour's waypoint, when it is a driving lane.
    pub waypoint: Option<Waypoint>,
}

/// Summary figures of a map, as `indrive map info` prints them.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MapInfo {
    pub source: String,
    pub roads: usize,
    pub junctions: usize,
    pub driving_lanes: usize,
    pub driving_length_m: f64,
    pub traffic_lights: usize,
    pub extent: [f64; 4],
    pub width_m: f64,
    pub height_m: f64,
}

impl RoadMap {
    /// Reads a map from an .xodr file.
    pub fn load(path: &Path) -> Result<Self, MapError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path)
            .map_err(|e| MapError::new(&name, None, "", format!("cannot read: {e}")))?;
        let text = String::from_utf8(bytes)
            .map_err(|e| MapError::new(&name, None, "", format!("not UTF-8 text: {e}")))?;
        Self::from_xodr(&text, &name)
    }

    /// Reads a map from OpenDRIVE text; `name` names it in errors.
    pub fn from_xodr(text: &str, name: &str) -> Result<Self, MapError> {
        let od = opendrive::parse(text, name)?;
        let graph = LaneGraph::build(&od.roads, &od.junctions, name)?;
        let index = SpatialIndex::build(&graph);
        let road_index = od
            .roads
            .iter()
            .enumerate()
            .map(|(i, r)| (r.id, i))
            .collect();
        Ok(RoadMap {
            source: name.rsplit('/').next().unwrap_or(name).to_string(),
            roads: od.roads,
            junctions: od.junctions,
            road_index,
            graph,
            index,
        })
    }

    pub fn road(&self, id: i64) -> Option<&Road> {
        self.road_index.get(&id).map(|&i| &self.roads[i])
    }

    /// The waypoint of graph lane `lane_index` at `s` (clamped to the lane).
    pub fn waypoint_on(&self, lane_index: usize, s: f64) -> Waypoint {
        let gl = &self.graph.lanes[lane_index];
        let s = s.clamp(gl.s_start, gl.s_end);
        let road = &self.roads[gl.road];
        let pose = lane_pose(road, gl.section, gl.lane, s).expect("graph lanes exist");
        let sec = &road.sections[gl.section];
        let ds = s - sec.s;
        let own = sec.lane(gl.lane).and_then(|l| l.mark_at(ds));
        let inner_id = gl.lane - gl.lane.signum();
        let inner = sec.lane(inner_id).and_then(|l| l.mark_at(ds));
        let allows = |m: Option<&road::RoadMark>| {
            m.is_some_and(|m| m.kind != MarkType::None && m.lane_change != "none")
        };
        let lane_change = match (allows(inner), allows(own)) {
            (true, true) => LaneChange::Both,
            (true, false) => LaneChange::Left,
            (false, true) => LaneChange::Right,
            (false, false) => LaneChange::None,
        };
        Waypoint {
            lane_index,
            road_id: gl.road_id,
            section: gl.section,
            lane: gl.lane,
            s,
            x: pose.x,
            y: pose.y,
            heading: pose.heading,
            width: pose.width,
            junction: gl.junction,
            left_marking: inner.map_or(MarkType::None, |m| m.kind),
            right_marking: own.map_or(MarkType::None, |m| m.kind),
            lane_change,
        }
    }

    /// Centre pose of graph lane `lane_index` at travel distance `d` from its entry (clamped),
    /// heading in the direction of travel: the cheap query of the simulation's hot loop.
    pub fn pose_along(&self, lane_index: usize, d: f64) -> LanePose {
        let gl = &self.graph.lanes[lane_index];
        gl.pose_at(gl.s_at(d.clamp(0.0, gl.length())))
    }

    /// Whether a lane is narrower than `MIN_ROUTE_WIDTH` anywhere along it: one that opens
    /// from nothing or closes to nothing (a merge), which no car can follow to its end.
    pub fn narrows(&self, lane_index: usize) -> bool {
        self.graph.lanes[lane_index].min_width < MIN_ROUTE_WIDTH
    }

    /// The lanes a route goes on to from `lane_index`: its successors, a narrowing one
    /// replaced by the nearest lane beside it, same way, that keeps its width (the route
    /// changes lane there, as a driver merges before a lane ends).
    pub fn route_successors(&self, lane_index: usize) -> Vec<usize> {
        let mut out = Vec::new();
        for &n in &self.graph.lanes[lane_index].successors {
            let pick = if self.narrows(n) {
                let gl = &self.graph.lanes[n];
                let sign = gl.lane.signum();
                // Outward first (away from the centre line), then inward.
                let beside = [
                    gl.lane + sign,
                    gl.lane - sign,
                    gl.lane + 2 * sign,
                    gl.lane - 2 * sign,
                ];
                beside
                    .into_iter()
                    .filter(|&id| id != 0 && id.signum() == sign)
                    .filter_map(|id| self.graph.lane(gl.road, gl.section, id))
                    .find(|&b| !self.narrows(b))
            } else {
                Some(n)
            };
            if let Some(p) = pick {
                if !out.contains(&p) {
                    out.push(p);
                }
            }
        }
        out
    }

    /// Room beside a lane for a parked car, metres at travel distance `d`: the width of
    /// the shoulder, parking, kerb and sidewalk lanes right of travel, out to the first
    /// lane of another kind. None beyond a lane that has another driving lane to its right.
    pub fn kerb_room(&self, lane_index: usize, d: f64) -> f64 {
        let gl = &self.graph.lanes[lane_index];
        let s = gl.s_at(d.clamp(0.0, gl.length()));
        let sec = &self.roads[gl.road].sections[gl.section];
        let mut room = 0.0;
        let mut id = gl.lane + gl.lane.signum();
        while let Some(l) = sec.lane(id) {
            match l.kind {
                LaneType::Shoulder | LaneType::Parking | LaneType::Border | LaneType::Sidewalk => {
                    room += sec.width(l, s).0.max(0.0);
                }
                _ => break,
            }
            id += gl.lane.signum();
        }
        room
    }

    /// The waypoint at (road, lane, s), like CARLA's `get_waypoint_xodr`.
    pub fn waypoint_xodr(&self, road_id: i64, lane: i32, s: f64) -> Option<Waypoint> {
        let &ri = self.road_index.get(&road_id)?;
        let road = &self.roads[ri];
        if !(0.0..=road.length + 1e-9).contains(&s) {
            return None;
        }
        let li = self.graph.lane(ri, road.section_index(s), lane)?;
        Some(self.waypoint_on(li, s))
    }

    /// How far lane `lane` of road `road_id` turns over `half` metres of the road (of s)
    /// either side of `s` in its direction of travel, clamped to the graph lane in force
    /// at `s`: the heading after minus the heading before, radians, positive to the left.
    /// Where a car's episode ended, it tells a bend from a straight and its hand.
    pub fn lane_turn(&self, road_id: i64, lane: i32, s: f64, half: f64) -> Option<f64> {
        let li = self.waypoint_xodr(road_id, lane, s)?.lane_index;
        let d = self.graph.lanes[li].d_at(s);
        let heading = |d: f64| self.pose_along(li, d).heading;
        Some(wrap_angle(heading(d + half) - heading(d - half)))
    }

    /// Waypoints every `spacing` metres on every driving lane, as CARLA's
    /// `generate_waypoints`: at s = 0, d, 2d, ... of each road, one per driving lane of
    /// the section in force there.
    pub fn generate_waypoints(&self, spacing: f64) -> Vec<Waypoint> {
        assert!(spacing > 0.0, "spacing must be positive");
        let mut out = Vec::new();
        for (ri, road) in self.roads.iter().enumerate() {
            // s accumulates and stops a hair before the end, exactly as CARLA's loop does,
            // so both give the same waypoints for the same spacing.
            let mut s = 0.0;
            while s < road.length - CARLA_EPSILON {
                let si = road.section_index(s);
                for lane in road.sections[si].lanes.iter().rev() {
                    if let Some(li) = self.graph.lane(ri, si, lane.id) {
                        out.push(self.waypoint_on(li, s));
                    }
                }
                s += spacing;
            }
        }
        out
    }

    /// Lane-graph edges: from the start of each driving lane to the start of each lane
    /// that follows it, like CARLA's `get_topology`. A lane that leads nowhere gives one
    /// edge from its own start to its own end where CARLA 0.9.16 finds that end: it asks
    /// for the waypoint 10 x its epsilon before the end, with s rounded to f32, and none
    /// is there when the rounding lands at or past the road's length. So a left lane
    /// (positive id, whose end is near s = 0) always has the edge, and a right lane on a
    /// road's last section has it only where the length rounds down (Town06's road 48,
    /// not our test maps' roads of 40.04 or 130 m).
    pub fn topology(&self) -> Vec<(Waypoint, Waypoint)> {
        let mut out = Vec::new();
        for (li, gl) in self.graph.lanes.iter().enumerate() {
            if gl.successors.is_empty() && self.carla_finds_the_end(gl) {
                let exit = if gl.lane < 0 { gl.s_end } else { gl.s_start };
                out.push((
                    self.waypoint_on(li, gl.entry_s()),
                    self.waypoint_on(li, exit),
                ));
            }
            for &next in &gl.successors {
                let to = &self.graph.lanes[next];
                out.push((
                    self.waypoint_on(li, gl.entry_s()),
                    self.waypoint_on(next, to.entry_s()),
                ));
            }
        }
        out
    }

    /// Whether CARLA's `GetWaypoint(road, lane, s)` answers at the end of `gl` as its
    /// topology asks for it: s = the end less 10 x (10 x f64::EPSILON) (plus that for a
    /// left lane, from its start), rounded to f32, within [0, the road's length) and on a
    /// section of the road that has the lane.
    fn carla_finds_the_end(&self, gl: &graph::GraphLane) -> bool {
        const EPS: f64 = 10.0 * 10.0 * f64::EPSILON;
        let s = if gl.lane < 0 {
            gl.s_end - EPS
        } else {
            gl.s_start + EPS
        } as f32 as f64;
        let road = &self.roads[gl.road];
        (0.0..road.length).contains(&s)
            && road
                .sections
                .iter()
                .any(|sec| (sec.s..=sec.end).contains(&s) && sec.lane(gl.lane).is_some())
    }

    /// The nearest point on the centre of a driving lane, like CARLA's
    /// `get_waypoint(location, project_to_road=True, lane_type=Driving)`.
    pub fn project(&self, x: f64, y: f64) -> Option<Projection> {
        let near = self.index.nearest(&self.graph, x, y, |_| true)?;
        Some(self.refine(near, x, y))
    }

    /// Like `project`, restricted to lanes accepted by `filter` (graph lane indices).
    pub fn project_filtered(
        &self,
        x: f64,
        y: f64,
        filter: impl Fn(usize) -> bool,
    ) -> Option<Projection> {
        let near = self.index.nearest(&self.graph, x, y, filter)?;
        Some(self.refine(near, x, y))
    }

    fn refine(&self, near: index::Nearest, x: f64, y: f64) -> Projection {
        let gl = &self.graph.lanes[near.lane];
        let (a, b) = (gl.samples[near.sample], gl.samples[near.sample + 1]);
        let mut s = a.s + near.frac * (b.s - a.s);
        // The samples are chords of the true centre line; two Newton steps on the
        // tangent put s on the curve itself (the chord's scale turns metres into s).
        let chord = (b.x - a.x).hypot(b.y - a.y);
        let scale = if chord > 1e-12 {
            (b.s - a.s) / chord
        } else {
            1.0
        };
        let road = &self.roads[gl.road];
        let steps = if gl.straight { 0 } else { 2 };
        for _ in 0..steps {
            let p = lane_pose(road, gl.section, gl.lane, s).expect("graph lanes exist");
            let h = if gl.lane < 0 {
                p.heading
            } else {
                p.heading + std::f64::consts::PI
            };
            let along = (x - p.x) * h.cos() + (y - p.y) * h.sin();
            s = (s + along * scale).clamp(gl.s_start, gl.s_end);
        }
        let wp = self.waypoint_on(near.lane, s);
        let (dx, dy) = (x - wp.x, y - wp.y);
        let lateral = wp.heading.cos() * dy - wp.heading.sin() * dx;
        Projection {
            waypoint: wp,
            lateral,
            distance: dx.hypot(dy),
        }
    }

    /// The lane to the left of travel at the waypoint (towards the centre lane first).
    pub fn left_lane(&self, wp: &Waypoint) -> Option<Neighbour> {
        let id = match wp.lane {
            -1 => 1,
            1 => -1,
            l if l < 0 => l + 1,
            l => l - 1,
        };
        self.neighbour(wp, id)
    }

    /// The lane to the right of travel at the waypoint (away from the centre lane).
    pub fn right_lane(&self, wp: &Waypoint) -> Option<Neighbour> {
        self.neighbour(wp, wp.lane + wp.lane.signum())
    }

    fn neighbour(&self, wp: &Waypoint, id: i32) -> Option<Neighbour> {
        let gl = &self.graph.lanes[wp.lane_index];
        let lane = self.roads[gl.road].sections[gl.section].lane(id)?;
        let waypoint = self
            .graph
            .lane(gl.road, gl.section, id)
            .map(|li| self.waypoint_on(li, wp.s));
        Some(Neighbour {
            lane: id,
            kind: lane.kind,
            same_direction: (id < 0) == (wp.lane < 0),
            waypoint,
        })
    }

    /// The traffic lights of the map, with their roads.
    pub fn traffic_lights(&self) -> impl Iterator<Item = (&Road, &Signal)> {
        self.roads.iter().flat_map(|r| {
            r.signals
                .iter()
                .filter(|s| s.is_traffic_light())
                .map(move |s| (r, s))
        })
    }

    /// Bounding box of the driving lanes: [x_min, y_min, x_max, y_max].
    pub fn extent(&self) -> [f64; 4] {
        let mut e = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        for p in self.graph.lanes.iter().flat_map(|l| &l.samples) {
            e[0] = e[0].min(p.x);
            e[1] = e[1].min(p.y);
            e[2] = e[2].max(p.x);
            e[3] = e[3].max(p.y);
        }
        e
    }

    pub fn info(&self) -> MapInfo {
        let extent = self.extent();
        MapInfo {
            source: self.source.clone(),
            roads: self.roads.len(),
            junctions: self.junctions.len(),
            driving_lanes: self.graph.lanes.len(),
            driving_length_m: self.graph.lanes.iter().map(|l| l.length()).sum(),
            traffic_lights: self.traffic_lights().count(),
            extent,
            width_m: extent[2] - extent[0],
            height_m: extent[3] - extent[1],
        }
    }
}

/// Smallest difference of two angles, in radians.
pub fn angle_diff(a: f64, b: f64) -> f64 {
    wrap_angle(a - b).abs()
}
