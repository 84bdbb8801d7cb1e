//! A generator of CARLA-like towns, written out as OpenDRIVE.
//!
//! A town is a grid of intersections with some streets left out at random (seeded), kept
//! connected and without dead ends. Nodes where three or four streets meet become T- and
//! X-junctions with traffic lights on every approach; nodes where a street turns become
//! corners with an arc; the rest are straight. Every street has one 4 m driving lane each
//! way, a shoulder and a sidewalk on both sides. Each pair of approaches of a junction is
//! joined by one connecting road that carries both directions (lane -1 one way, lane 1 the
//! other), as CARLA's own towns are drawn.

use std::collections::{BTreeSet, HashMap};
use std::f64::consts::FRAC_PI_2;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::geometry::{Geometry, Shape};
use super::road::{
    Connection, Contact, Cubic, ElementType, Junction, Lane, LaneSection, LaneType, MarkType, Road,
    RoadLink, RoadMark, Signal,
};
use super::write::to_xodr;

/// What a generated town looks like.
#[derive(Debug, Clone, PartialEq)]
pub struct TownParams {
    pub seed: u64,
    /// Grid size in intersections.
    pub cols: usize,
    pub rows: usize,
    /// Mean distance between neighbouring intersections, metres.
    pub block: f64,
    /// Relative random variation of each column's and row's spacing (0 = regular grid).
    pub jitter: f64,
    /// Share of streets to try leaving out.
    pub drop: f64,
    /// Distance from a junction's centre to where its streets begin; also the radius of
    /// its turning roads.
    pub junction_radius: f64,
    /// Radius of the road centre at a corner.
    pub corner_radius: f64,
    pub lane_width: f64,
    pub shoulder_width: f64,
    pub sidewalk_width: f64,
}

impl Default for TownParams {
    fn default() -> Self {
        TownParams {
            seed: 0,
            cols: 4,
            rows: 3,
            block: 100.0,
            jitter: 0.2,
            drop: 0.2,
            junction_radius: 10.0,
            corner_radius: 10.0,
            lane_width: 4.0,
            shoulder_width: 0.3,
            sidewalk_width: 3.0,
        }
    }
}

/// A parameter that cannot make a town.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("town parameter {name}: {problem}")]
pub struct ParamError {
    pub name: &'static str,
    pub problem: String,
}

impl TownParams {
    pub fn check(&self) -> Result<(), ParamError> {
        let bad = |name, problem: String| Err(ParamError { name, problem });
        if self.cols < 2
            || self.rows < 2
            || self.cols * self.rows < 6
            || self.cols > 40
            || self.rows > 40
        {
            return bad(
                "cols x rows",
                format!(
                    "need 2..40 each and at least 6 intersections, got {} x {}",
                    self.cols, self.rows
                ),
            );
        }
        for (name, v) in [
            ("block", self.block),
            ("junction_radius", self.junction_radius),
            ("corner_radius", self.corner_radius),
            ("lane_width", self.lane_width),
            ("shoulder_width", self.shoulder_width),
            ("sidewalk_width", self.sidewalk_width),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("must be a positive number, got {v}"));
            }
        }
        if !(0.0..0.5).contains(&self.jitter) {
            return bad(
                "jitter",
                format!("must be in [0, 0.5), got {}", self.jitter),
            );
        }
        if !(0.0..=1.0).contains(&self.drop) {
            return bad("drop", format!("must be in [0, 1], got {}", self.drop));
        }
        if self.junction_radius < self.lane_width * 1.5 {
            return bad(
                "junction_radius",
                format!(
                    "must be at least 1.5 lane widths, got {}",
                    self.junction_radius
                ),
            );
        }
        if self.corner_radius < self.lane_width * 1.5 {
            return bad(
                "corner_radius",
                format!(
                    "must be at least 1.5 lane widths, got {}",
                    self.corner_radius
                ),
            );
        }
        let shortest = self.block * (1.0 - self.jitter);
        let need = 2.0 * self.junction_radius.max(self.corner_radius) + 10.0;
        if shortest < need {
            return bad(
                "block",
                format!("the shortest block ({shortest:.1} m) must be at least {need:.1} m"),
            );
        }
        Ok(())
    }
}

type Node = usize;

/// The street grid after the random drop: nodes, their positions and edges.
struct Layout {
    pos: Vec<(f64, f64)>,
    edges: BTreeSet<(Node, Node)>,
}

impl Layout {
    fn neighbours(&self, n: Node) -> Vec<Node> {
        self.edges
            .iter()
            .filter_map(|&(a, b)| {
                if a == n {
                    Some(b)
                } else if b == n {
                    Some(a)
                } else {
                    None
                }
            })
            .collect()
    }

    fn degree(&self, n: Node) -> usize {
        self.edges
            .iter()
            .filter(|&&(a, b)| a == n || b == n)
            .count()
    }

    fn connected(&self) -> bool {
        let n = self.pos.len();
        let mut seen = vec![false; n];
        let mut stack = vec![0];
        seen[0] = true;
        while let Some(v) = stack.pop() {
            for w in self.neighbours(v) {
                if !seen[w] {
                    seen[w] = true;
                    stack.push(w);
                }
            }
        }
        seen.iter().all(|&s| s)
    }

    /// Streets between junctions: node paths from a junction to the next junction.
    fn chains(&self) -> Vec<Vec<Node>> {
        let junction = |n: Node| self.degree(n) >= 3;
        let mut used = BTreeSet::new();
        let mut chains = Vec::new();
        for start in (0..self.pos.len()).filter(|&n| junction(n)) {
            for first in self.neighbours(start) {
                let e = (start.min(first), start.max(first));
                if used.contains(&e) {
                    continue;
                }
                let mut path = vec![start, first];
                used.insert(e);
                while !junction(*path.last().unwrap()) {
                    let (cur, prev) = (path[path.len() - 1], path[path.len() - 2]);
                    let next = self
                        .neighbours(cur)
                        .into_iter()
                        .find(|&w| w != prev)
                        .expect("degree 2");
                    used.insert((cur.min(next), cur.max(next)));
                    path.push(next);
                }
                chains.push(path);
            }
        }
        chains
    }

    /// A town we can draw: connected, no dead ends, at least one junction, and no street
    /// that leaves a junction and comes back to it.
    fn valid(&self) -> bool {
        let n = self.pos.len();
        (0..n).all(|v| self.degree(v) >= 2)
            && (0..n).any(|v| self.degree(v) >= 3)
            && self.connected()
            && self.chains().iter().all(|c| c.first() != c.last())
    }
}

fn layout(p: &TownParams, rng: &mut ChaCha8Rng) -> Layout {
    let mut coord = |count: usize| {
        let mut v = vec![0.0];
        for _ in 1..count {
            let step = p.block * (1.0 + p.jitter * rng.gen_range(-1.0..1.0));
            v.push(v.last().unwrap() + step);
        }
        v
    };
    let xs = coord(p.cols);
    let ys = coord(p.rows);
    let id = |i: usize, j: usize| j * p.cols + i;
    let mut pos = vec![(0.0, 0.0); p.cols * p.rows];
    let mut edges = BTreeSet::new();
    for j in 0..p.rows {
        for i in 0..p.cols {
            pos[id(i, j)] = (xs[i], ys[j]);
            if i + 1 < p.cols {
                edges.insert((id(i, j), id(i + 1, j)));
            }
            if j + 1 < p.rows {
                edges.insert((id(i, j), id(i, j + 1)));
            }
        }
    }
    let mut lay = Layout { pos, edges };
    let mut order: Vec<_> = lay.edges.iter().copied().collect();
    order.shuffle(rng);
    let target = (p.drop * order.len() as f64).round() as usize;
    let mut dropped = 0;
    for e in order {
        if dropped >= target {
            break;
        }
        lay.edges.remove(&e);
        if lay.valid() {
            dropped += 1;
        } else {
            lay.edges.insert(e);
        }
    }
    lay
}

fn unit(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let l = dx.hypot(dy);
    (dx / l, dy / l)
}

fn cross(a: (f64, f64), b: (f64, f64)) -> f64 {
    a.0 * b.1 - a.1 * b.0
}

/// A planView under construction: pieces appended end to end.
struct Path {
    s: f64,
    at: (f64, f64),
    dir: (f64, f64),
    geoms: Vec<Geometry>,
}

impl Path {
    fn new(at: (f64, f64), dir: (f64, f64)) -> Self {
        Path {
            s: 0.0,
            at,
            dir,
            geoms: vec![],
        }
    }
    fn line_to(&mut self, to: (f64, f64)) {
        let len = (to.0 - self.at.0).hypot(to.1 - self.at.1);
        if len > 1e-6 {
            let hdg = self.dir.1.atan2(self.dir.0);
            self.geoms.push(Geometry::simple(
                self.s,
                self.at.0,
                self.at.1,
                hdg,
                len,
                Shape::Line,
            ));
            self.s += len;
        }
        self.at = to;
    }
    /// A quarter turn of radius r towards `new_dir`.
    fn quarter(&mut self, r: f64, new_dir: (f64, f64)) {
        let k = cross(self.dir, new_dir).signum() / r;
        let hdg = self.dir.1.atan2(self.dir.0);
        let len = r * FRAC_PI_2;
        self.geoms.push(Geometry::simple(
            self.s,
            self.at.0,
            self.at.1,
            hdg,
            len,
            Shape::Arc { curvature: k },
        ));
        self.s += len;
        self.at = (
            self.at.0 + r * (self.dir.0 + new_dir.0),
            self.at.1 + r * (self.dir.1 + new_dir.1),
        );
        self.dir = new_dir;
    }
}

fn constant(v: f64) -> Cubic {
    Cubic {
        s: 0.0,
        a: v,
        b: 0.0,
        c: 0.0,
        d: 0.0,
    }
}

fn mark(kind: MarkType) -> Vec<RoadMark> {
    vec![RoadMark {
        s_offset: 0.0,
        kind,
        color: "white".into(),
        width: 0.15,
        lane_change: if kind.is_broken() { "both" } else { "none" }.into(),
    }]
}

fn lane(id: i32, kind: LaneType, width: f64, marks: MarkType) -> Lane {
    Lane {
        id,
        kind,
        widths: if id == 0 {
            vec![]
        } else {
            vec![constant(width)]
        },
        borders: vec![],
        marks: mark(marks),
        predecessor: None,
        successor: None,
    }
}

fn street_lanes(p: &TownParams) -> Vec<Lane> {
    let mut v = Vec::new();
    for side in [1, -1] {
        v.push(lane(
            3 * side,
            LaneType::Sidewalk,
            p.sidewalk_width,
            MarkType::Curb,
        ));
        v.push(lane(
            2 * side,
            LaneType::Shoulder,
            p.shoulder_width,
            MarkType::None,
        ));
        v.push(lane(side, LaneType::Driving, p.lane_width, MarkType::Solid));
        if side == 1 {
            v.push(lane(0, LaneType::None, 0.0, MarkType::Broken));
        }
    }
    v
}

fn road(
    id: i64,
    name: String,
    junction: Option<i64>,
    geoms: Vec<Geometry>,
    lanes: Vec<Lane>,
) -> Road {
    let length = geoms.iter().map(|g| g.length).sum();
    Road {
        id,
        name,
        length,
        junction,
        predecessor: None,
        successor: None,
        plan_view: geoms,
        lane_offsets: vec![],
        sections: vec![LaneSection {
            s: 0.0,
            end: length,
            lanes,
        }],
        signals: vec![],
        curved_elevation: false,
        line: 0,
    }
}

/// One end of a street at a junction.
#[derive(Clone, Copy)]
struct Approach {
    road: usize,
    contact: Contact,
    /// Unit vector from the junction centre out along the street.
    out: (f64, f64),
}

impl Approach {
    fn incoming_lane(&self) -> i32 {
        if self.contact == Contact::End {
            -1
        } else {
            1
        }
    }
    fn outgoing_lane(&self) -> i32 {
        -self.incoming_lane()
    }
}

/// OpenDRIVE text of the town `p` describes.
pub fn generate_xodr(p: &TownParams, name: &str) -> String {
    let (roads, junctions, lights) = generate(p);
    to_xodr(name, &roads, &junctions, &lights)
}

/// Traffic light ids grouped by the junction they control.
pub type LightGroups = Vec<(i64, Vec<i64>)>;

/// The roads, junctions and traffic light groups of the town `p` describes.
pub fn generate(p: &TownParams) -> (Vec<Road>, Vec<Junction>, LightGroups) {
    let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
    let lay = layout(p, &mut rng);
    let (jr, cr) = (p.junction_radius, p.corner_radius);
    let mut roads = Vec::new();
    let mut approaches: HashMap<Node, Vec<Approach>> = HashMap::new();
    let junction_id = |n: Node| 1000 + n as i64;
    for chain in lay.chains() {
        let pts: Vec<_> = chain.iter().map(|&n| lay.pos[n]).collect();
        let dirs: Vec<_> = pts.windows(2).map(|w| unit(w[0], w[1])).collect();
        let start = (pts[0].0 + jr * dirs[0].0, pts[0].1 + jr * dirs[0].1);
        let mut path = Path::new(start, dirs[0]);
        for i in 1..pts.len() - 1 {
            let (din, dout) = (dirs[i - 1], dirs[i]);
            if cross(din, dout).abs() > 1e-9 {
                path.line_to((pts[i].0 - cr * din.0, pts[i].1 - cr * din.1));
                path.quarter(cr, dout);
            }
        }
        let last = *dirs.last().unwrap();
        let end = *pts.last().unwrap();
        path.line_to((end.0 - jr * last.0, end.1 - jr * last.1));
        let idx = roads.len();
        let mut r = road(
            idx as i64,
            format!("street {idx}"),
            None,
            path.geoms,
            street_lanes(p),
        );
        let (a, b) = (chain[0], *chain.last().unwrap());
        r.predecessor = Some(RoadLink {
            element: ElementType::Junction,
            id: junction_id(a),
            contact: None,
        });
        r.successor = Some(RoadLink {
            element: ElementType::Junction,
            id: junction_id(b),
            contact: None,
        });
        roads.push(r);
        approaches.entry(a).or_default().push(Approach {
            road: idx,
            contact: Contact::Start,
            out: dirs[0],
        });
        approaches.entry(b).or_default().push(Approach {
            road: idx,
            contact: Contact::End,
            out: (-last.0, -last.1),
        });
    }
    let mut junctions = Vec::new();
    let mut lights = Vec::new();
    let mut nodes: Vec<_> = approaches.keys().copied().collect();
    nodes.sort();
    let light_t = p.lane_width + p.shoulder_width + 1.0;
    for n in nodes {
        let apps = &approaches[&n];
        let c = lay.pos[n];
        let jid = junction_id(n);
        let mut conns = Vec::new();
        for i in 0..apps.len() {
            for j in i + 1..apps.len() {
                let (a, b) = (apps[i], apps[j]);
                let from = (c.0 + jr * a.out.0, c.1 + jr * a.out.1);
                let mut path = Path::new(from, (-a.out.0, -a.out.1));
                if cross(a.out, b.out).abs() < 1e-9 {
                    path.line_to((c.0 + jr * b.out.0, c.1 + jr * b.out.1));
                } else {
                    path.quarter(jr, b.out);
                }
                let idx = roads.len();
                let lanes = vec![
                    lane(1, LaneType::Driving, p.lane_width, MarkType::None),
                    lane(0, LaneType::None, 0.0, MarkType::None),
                    lane(-1, LaneType::Driving, p.lane_width, MarkType::None),
                ];
                let mut r = road(
                    idx as i64,
                    format!("junction {jid} turn {i}-{j}"),
                    Some(jid),
                    path.geoms,
                    lanes,
                );
                let link = |ap: Approach| RoadLink {
                    element: ElementType::Road,
                    id: ap.road as i64,
                    contact: Some(ap.contact),
                };
                r.predecessor = Some(link(a));
                r.successor = Some(link(b));
                let sec = &mut r.sections[0];
                for l in &mut sec.lanes {
                    match l.id {
                        -1 => {
                            l.predecessor = Some(a.incoming_lane());
                            l.successor = Some(b.outgoing_lane());
                        }
                        1 => {
                            l.predecessor = Some(a.outgoing_lane());
                            l.successor = Some(b.incoming_lane());
                        }
                        _ => {}
                    }
                }
                roads.push(r);
                let id = conns.len() as i64;
                conns.push(Connection {
                    id,
                    incoming_road: a.road as i64,
                    connecting_road: idx as i64,
                    contact: Contact::Start,
                    lane_links: vec![(a.incoming_lane(), -1)],
                });
                conns.push(Connection {
                    id: id + 1,
                    incoming_road: b.road as i64,
                    connecting_road: idx as i64,
                    contact: Contact::End,
                    lane_links: vec![(b.incoming_lane(), 1)],
                });
            }
        }
        // A traffic light at the stop line of every approach, on the right of the arriving lane.
        let mut ids = Vec::new();
        for a in apps {
            let r = &mut roads[a.road];
            let sid = 5000 + (jid - 1000) * 8 + ids.len() as i64;
            let (s, t, orientation) = match a.contact {
                Contact::End => (r.length - 1.0, -light_t, "+"),
                Contact::Start => (1.0, light_t, "-"),
            };
            r.signals.push(Signal {
                id: sid,
                name: format!("light {sid}"),
                s,
                t,
                dynamic: true,
                orientation: orientation.into(),
                kind: "1000001".into(),
                subtype: "-1".into(),
                x: 0.0,
                y: 0.0,
            });
            ids.push(sid);
        }
        lights.push((jid, ids));
        junctions.push(Junction {
            id: jid,
            name: format!("junction {jid}"),
            connections: conns,
            line: 0,
        });
    }
    (roads, junctions, lights)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RoadMap;

    #[test]
    fn same_seed_same_town_other_seed_other_town() {
        let p = TownParams::default();
        assert_eq!(generate_xodr(&p, "t"), generate_xodr(&p, "t"));
        let q = TownParams {
            seed: 7,
            ..p.clone()
        };
        assert_ne!(generate_xodr(&p, "t"), generate_xodr(&q, "t"));
    }

    #[test]
    fn every_lane_can_be_left_and_entered() {
        for seed in 0..5 {
            let p = TownParams {
                seed,
                cols: 5,
                rows: 4,
                ..Default::default()
            };
            let m = RoadMap::from_xodr(&generate_xodr(&p, "t"), "t").unwrap();
            for (i, l) in m.graph.lanes.iter().enumerate() {
                assert!(
                    !l.successors.is_empty(),
                    "seed {seed}: lane {i} ({}, {}) is a dead end",
                    l.road_id,
                    l.lane
                );
                assert!(
                    !l.predecessors.is_empty(),
                    "seed {seed}: lane {i} cannot be reached"
                );
            }
            // Where one lane ends the next begins: no gaps along the graph.
            for l in &m.graph.lanes {
                let exit = if l.lane < 0 {
                    l.samples.last().unwrap()
                } else {
                    &l.samples[0]
                };
                for &n in &l.successors {
                    let nl = &m.graph.lanes[n];
                    let entry = if nl.lane < 0 {
                        &nl.samples[0]
                    } else {
                        nl.samples.last().unwrap()
                    };
                    let gap = (exit.x - entry.x).hypot(exit.y - entry.y);
                    assert!(gap < 1e-6, "gap of {gap} m between lanes");
                }
            }
        }
    }

    #[test]
    fn bad_params_are_named() {
        let e = TownParams {
            block: 20.0,
            ..Default::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.name, "block");
        let e = TownParams {
            cols: 1,
            ..Default::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.name, "cols x rows");
        let e = TownParams {
            drop: f64::NAN,
            ..Default::default()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.name, "drop");
    }
}
