//! The lane graph: every driving lane of every lane section as a sampled centre line, its
//! successors in the direction of travel (within a road, road to road, and through
//! junctions), and its left and right neighbours.

use std::collections::HashMap;

use super::error::MapError;
use super::geometry::wrap_angle;
use super::road::{Contact, ElementType, LaneType, Road};

/// One driving lane of one lane section.
#[derive(Debug, Clone)]
pub struct GraphLane {
    /// Index into the map's roads.
    pub road: usize,
    pub road_id: i64,
    pub section: usize,
    pub lane: i32,
    pub s_start: f64,
    pub s_end: f64,
    pub junction: Option<i64>,
    /// Lanes reached from this one's end in the direction of travel.
    pub successors: Vec<usize>,
    pub predecessors: Vec<usize>,
    /// Centre line samples, ascending in s, evenly spaced.
    pub samples: Vec<CentreSample>,
    /// The lane's exact pose at each sample, which `pose_at` interpolates.
    pub poses: Vec<LanePose>,
    /// The centre line is straight between samples (line geometry, at most linear widths
    /// and offset), so a chord is the lane itself.
    pub straight: bool,
    /// Narrowest width along the lane, metres (sampled every 2 m and at both ends).
    pub min_width: f64,
}

impl GraphLane {
    /// +1 when traffic runs with increasing s (right lanes, negative ids), -1 otherwise.
    pub fn direction(&self) -> f64 {
        if self.lane < 0 {
            1.0
        } else {
            -1.0
        }
    }
    pub fn length(&self) -> f64 {
        self.s_end - self.s_start
    }
    /// s at distance `d` (in s units) from where travel along this lane starts.
    pub fn s_at(&self, d: f64) -> f64 {
        if self.lane < 0 {
            self.s_start + d
        } else {
            self.s_end - d
        }
    }
    /// Distance from the entry of travel to s.
    pub fn d_at(&self, s: f64) -> f64 {
        if self.lane < 0 {
            s - self.s_start
        } else {
            self.s_end - s
        }
    }
    /// The pose at s, interpolated between the two exact poses around it, at a fraction of
    /// the cost of `lane_pose`: on the centre line along a straight stretch, and within
    /// h²/8R of it on a curve (1.6 mm at R = 20 m for samples h = 0.5 m apart). CARLA's
    /// towns keep it within 1.1 cm (`tests/lane_graph.rs`), except across a width step.
    pub fn pose_at(&self, s: f64) -> LanePose {
        let n = self.poses.len() - 1;
        let u = ((s - self.s_start) / self.length() * n as f64).clamp(0.0, n as f64);
        let i = (u as usize).min(n.saturating_sub(1));
        let f = u - i as f64;
        let a = &self.poses[i];
        let Some(b) = self.poses.get(i + 1) else {
            return *a;
        };
        let lerp = |p: f64, q: f64| p + f * (q - p);
        LanePose {
            x: lerp(a.x, b.x),
            y: lerp(a.y, b.y),
            heading: wrap_angle(a.heading + f * wrap_angle(b.heading - a.heading)),
            width: lerp(a.width, b.width),
            t: lerp(a.t, b.t),
        }
    }
    /// s where travel along this lane starts.
    pub fn entry_s(&self) -> f64 {
        if self.lane < 0 {
            self.s_start
        } else {
            self.s_end
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentreSample {
    pub s: f64,
    pub x: f64,
    pub y: f64,
}

/// The pose of a lane centre, heading in the direction of travel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LanePose {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub width: f64,
    /// Signed t of the centre from the reference line.
    pub t: f64,
}

/// Where a lane of the graph is drawn from: road index, section, lane id.
pub type LaneKey = (usize, usize, i32);

#[derive(Debug, Clone, Default)]
pub struct LaneGraph {
    pub lanes: Vec<GraphLane>,
    pub by_key: HashMap<LaneKey, usize>,
}

/// Spacing of centre line samples on curves, in metres (chord error under 4 mm at a 10 m
/// radius; projections refine onto the true curve anyway).
pub const SAMPLE_SPACING: f64 = 0.5;
/// Spacing on straight lanes, where chords are exact: short enough that a segment spans
/// few index cells.
pub const STRAIGHT_SPACING: f64 = 4.0;

/// Whether lane `lane` of section `section` has a straight centre line: every geometry
/// over the section is a line, and the lane offset and the widths out to this lane are at
/// most linear.
fn straight_lane(road: &Road, section: usize, lane: i32) -> bool {
    use super::geometry::Shape;
    let sec = &road.sections[section];
    let lines = road
        .plan_view
        .iter()
        .filter(|g| g.s < sec.end && g.s + g.length > sec.s)
        .all(|g| g.shape == Shape::Line);
    let linear = |c: &super::road::Cubic| c.c == 0.0 && c.d == 0.0;
    let offsets = road.lane_offsets.iter().all(linear);
    let widths = sec
        .lanes
        .iter()
        .filter(|l| l.id.signum() == lane.signum() && l.id.abs() <= lane.abs())
        .all(|l| l.widths.iter().all(linear) && l.borders.is_empty());
    lines && offsets && widths
}

/// Centre pose of a lane at s, heading in the direction of travel. The heading is the
/// reference line's plus the slope dt/ds of the lane centre's offset, as CARLA computes it
/// (the exact tangent, atan2(dt/ds, 1 - k t), differs from it by under a degree where
/// widths change on curves; agreeing with CARLA matters more here).
pub fn lane_pose(road: &Road, section: usize, lane: i32, s: f64) -> Option<LanePose> {
    let (t, dt) = road.lane_centre_t(section, lane, s)?;
    let sec = &road.sections[section];
    let (width, _) = sec.width(sec.lane(lane)?, s);
    let p = road.point_at(s, t);
    let mut heading = p.heading + dt;
    if lane > 0 {
        heading += std::f64::consts::PI;
    }
    Some(LanePose {
        x: p.x,
        y: p.y,
        heading: wrap_angle(heading),
        width,
        t,
    })
}

impl LaneGraph {
    pub fn build(
        roads: &[Road],
        junctions: &[super::road::Junction],
        file: &str,
    ) -> Result<Self, MapError> {
        let road_index: HashMap<i64, usize> =
            roads.iter().enumerate().map(|(i, r)| (r.id, i)).collect();
        let mut g = LaneGraph::default();
        for (ri, road) in roads.iter().enumerate() {
            for (si, sec) in road.sections.iter().enumerate() {
                if sec.end - sec.s <= 1e-9 {
                    continue;
                }
                for lane in sec
                    .lanes
                    .iter()
                    .filter(|l| l.kind == LaneType::Driving && l.id != 0)
                {
                    let straight = straight_lane(road, si, lane.id);
                    let step = if straight {
                        STRAIGHT_SPACING
                    } else {
                        SAMPLE_SPACING
                    };
                    let n = ((sec.end - sec.s) / step).ceil().max(1.0) as usize;
                    let (samples, poses) = (0..=n)
                        .map(|i| {
                            let s = sec.s + (sec.end - sec.s) * i as f64 / n as f64;
                            let p = lane_pose(road, si, lane.id, s).expect("lane exists");
                            (CentreSample { s, x: p.x, y: p.y }, p)
                        })
                        .unzip();
                    let widths = ((sec.end - sec.s) / 2.0).ceil().max(1.0) as usize;
                    let min_width = (0..=widths)
                        .map(|k| {
                            let s = sec.s + (sec.end - sec.s) * k as f64 / widths as f64;
                            sec.width(lane, s).0
                        })
                        .fold(f64::INFINITY, f64::min);
                    g.by_key.insert((ri, si, lane.id), g.lanes.len());
                    g.lanes.push(GraphLane {
                        road: ri,
                        road_id: road.id,
                        section: si,
                        lane: lane.id,
                        s_start: sec.s,
                        s_end: sec.end,
                        junction: road.junction,
                        successors: vec![],
                        predecessors: vec![],
                        samples,
                        poses,
                        straight,
                        min_width,
                    });
                }
            }
        }
        let junction_index: HashMap<i64, usize> = junctions
            .iter()
            .enumerate()
            .map(|(i, j)| (j.id, i))
            .collect();
        for li in 0..g.lanes.len() {
            let (ri, si, id) = (g.lanes[li].road, g.lanes[li].section, g.lanes[li].lane);
            let road = &roads[ri];
            let lane = road.sections[si].lane(id).expect("lane exists");
            let forward = id < 0;
            let mut targets: Vec<LaneKey> = Vec::new();
            let inner_next = if forward {
                si + 1 < road.sections.len()
            } else {
                si > 0
            };
            let link_id = if forward {
                lane.successor
            } else {
                lane.predecessor
            };
            if inner_next {
                let next_si = if forward { si + 1 } else { si - 1 };
                if let Some(to) = link_id {
                    targets.push((ri, next_si, to));
                }
            } else {
                let road_link = if forward {
                    road.successor
                } else {
                    road.predecessor
                };
                match road_link {
                    Some(link) if link.element == ElementType::Road => {
                        if let (Some(to), Some(&rj)) = (link_id, road_index.get(&link.id)) {
                            let other = &roads[rj];
                            let contact = link.contact.unwrap_or(Contact::Start);
                            let sj = match contact {
                                Contact::Start => 0,
                                Contact::End => other.sections.len() - 1,
                            };
                            targets.push((rj, sj, to));
                        }
                    }
                    Some(link) => {
                        let Some(&jx) = junction_index.get(&link.id) else {
                            continue;
                        };
                        for c in junctions[jx]
                            .connections
                            .iter()
                            .filter(|c| c.incoming_road == road.id)
                        {
                            let Some(&rc) = road_index.get(&c.connecting_road) else {
                                continue;
                            };
                            let sc = match c.contact {
                                Contact::Start => 0,
                                Contact::End => roads[rc].sections.len() - 1,
                            };
                            for &(from, to) in &c.lane_links {
                                if from == id {
                                    targets.push((rc, sc, to));
                                }
                            }
                        }
                    }
                    None => {}
                }
            }
            for key in targets {
                let Some(&tj) = g.by_key.get(&key) else {
                    // A link to a lane that is not a driving lane is no edge of the graph,
                    // but a link to a lane that does not exist at all is a broken map.
                    let (rj, sj, to) = key;
                    if roads[rj].sections[sj].lane(to).is_none() {
                        return Err(MapError::new(
                            file,
                            Some(road.line),
                            format!("road {} / laneSection {si} / lane {id} / link", road.id),
                            format!(
                                "links to lane {to} of road {} section {sj}, which does not exist",
                                roads[rj].id
                            ),
                        ));
                    }
                    continue;
                };
                if !g.lanes[li].successors.contains(&tj) {
                    g.lanes[li].successors.push(tj);
                    g.lanes[tj].predecessors.push(li);
                }
            }
        }
        Ok(g)
    }

    pub fn lane(&self, road: usize, section: usize, lane: i32) -> Option<usize> {
        self.by_key.get(&(road, section, lane)).copied()
    }
}
