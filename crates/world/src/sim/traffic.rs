//! Traffic: cars that keep their lane by pure pursuit on the centre line, follow the car
//! ahead with the IDM (the ego counts), pick a random successor at every junction, stop for
//! red lights and yield inside junctions; and parked cars as static obstacles.
//!
//! Yielding is a reservation: a car about to enter a junction lane goes only if no lane of
//! that junction whose path comes within a car's width of its own (crossing, merging or
//! splitting) is occupied or reserved by someone else; then it reserves its lane until it
//! has left it. Cars are updated one after another in a fixed order, so two cars can never
//! reserve conflicting lanes in the same step.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::collision::OBox;
use super::idm::{idm_accel, IdmParams};
use super::lights::{LightState, TrafficLights};
use super::vehicle::{self, Heading, VehicleParams, VehicleState};
use crate::map::RoadMap;

/// Lanes a car keeps planned, its own included.
const ROUTE_LANES: usize = 4;
/// How far ahead a car looks for a leader, metres.
const LEADER_HORIZON: f64 = 60.0;
/// Clearance between two junction paths below which they conflict, metres.
const CONFLICT_CLEARANCE: f64 = 2.6;
/// Gap between a parked car and the edge of the lane it stands beside, metres.
const PARKED_GAP: f64 = 0.2;

/// Lateral acceleration cars accept in curves, m/s^2.
const CURVE_ACCEL: f64 = 2.5;

/// What the lane graph asks of drivers, computed once per map: for every junction lane the
/// lanes of its junction it conflicts with, and for every lane the speed its sharpest
/// curve allows.
#[derive(Debug, Clone, Default)]
pub struct LaneRules {
    pub conflicts: Vec<Vec<usize>>,
    pub curve_speed: Vec<f64>,
}

impl LaneRules {
    pub fn build(map: &RoadMap) -> Self {
        let g = &map.graph;
        let curve_speed = (0..g.lanes.len())
            .map(|i| {
                let len = g.lanes[i].length();
                let n = (len / 0.5).ceil().max(1.0) as usize;
                let step = len / n as f64;
                let mut kmax: f64 = 0.0;
                let mut prev = map.pose_along(i, 0.0).heading;
                for k in 1..=n {
                    let h = map.pose_along(i, step * k as f64).heading;
                    kmax = kmax.max(crate::map::angle_diff(h, prev) / step);
                    prev = h;
                }
                if kmax > 1e-4 {
                    (CURVE_ACCEL / kmax).sqrt()
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let mut of = vec![Vec::new(); g.lanes.len()];
        let junction_lanes: Vec<usize> = (0..g.lanes.len())
            .filter(|&i| g.lanes[i].junction.is_some())
            .collect();
        // Dense points along each junction lane (samples are 0.5 m on curves, 4 m on lines).
        let points: Vec<Vec<(f64, f64)>> = (0..g.lanes.len())
            .map(|i| {
                if g.lanes[i].junction.is_none() {
                    return vec![];
                }
                let len = g.lanes[i].length();
                let n = (len / 0.5).ceil().max(1.0) as usize;
                (0..=n)
                    .map(|k| {
                        let p = map.pose_along(i, len * k as f64 / n as f64);
                        (p.x, p.y)
                    })
                    .collect()
            })
            .collect();
        for (ai, &a) in junction_lanes.iter().enumerate() {
            for &b in &junction_lanes[ai + 1..] {
                if g.lanes[a].junction != g.lanes[b].junction {
                    continue;
                }
                let share_entry = g.lanes[a]
                    .predecessors
                    .iter()
                    .any(|p| g.lanes[b].predecessors.contains(p));
                let share_exit = g.lanes[a]
                    .successors
                    .iter()
                    .any(|s| g.lanes[b].successors.contains(s));
                let near = points[a].iter().any(|&(x, y)| {
                    points[b]
                        .iter()
                        .any(|&(u, v)| (x - u).hypot(y - v) < CONFLICT_CLEARANCE)
                });
                if share_entry || share_exit || near {
                    of[a].push(b);
                    of[b].push(a);
                }
            }
        }
        LaneRules {
            conflicts: of,
            curve_speed,
        }
    }

    /// The highest speed at travel distance `d` on `route` from which the car can still
    /// brake at `decel` to every curve's speed ahead within `horizon` metres.
    pub fn speed_cap(
        &self,
        map: &RoadMap,
        route: &[usize],
        d: f64,
        decel: f64,
        horizon: f64,
    ) -> f64 {
        let mut cap = self.curve_speed[route[0]];
        let mut dist = map.graph.lanes[route[0]].length() - d;
        for &lane in &route[1..] {
            if dist > horizon {
                break;
            }
            let v = self.curve_speed[lane];
            cap = cap.min((v * v + 2.0 * decel * dist.max(0.0)).sqrt());
            dist += map.graph.lanes[lane].length();
        }
        cap
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrafficParams {
    pub idm: IdmParams,
    /// Each car's desired speed is the IDM's times a factor drawn in [1 - spread, 1 + spread].
    pub speed_spread: f64,
    /// Pure pursuit look-ahead: minimum plus gain times speed (m, s).
    pub lookahead_min: f64,
    pub lookahead_gain: f64,
}

impl Default for TrafficParams {
    fn default() -> Self {
        TrafficParams {
            idm: IdmParams::default(),
            speed_spread: 0.2,
            lookahead_min: 3.0,
            lookahead_gain: 0.4,
        }
    }
}

/// A moving car of the traffic.
#[derive(Debug, Clone, PartialEq)]
pub struct Car {
    pub state: VehicleState,
    /// route[0] is the lane the car is on, the rest the lanes it will take.
    pub route: Vec<usize>,
    /// Travel distance of the box centre along route[0] (s units).
    pub d: f64,
    pub desired_speed: f64,
    /// The junction lane this car has reserved.
    pub reserved: Option<usize>,
}

/// Someone on a lane: travel distance of their centre, speed, half length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Occupant {
    pub d: f64,
    pub speed: f64,
    pub half_len: f64,
    /// Index of the car, or usize::MAX for the ego.
    pub who: usize,
}

pub const EGO: usize = usize::MAX;

/// The world's cars other than the ego.
#[derive(Debug, Clone)]
pub struct Traffic {
    pub cars: Vec<Car>,
    pub parked: Vec<OBox>,
    pub vehicle: VehicleParams,
    pub params: TrafficParams,
    occupancy: Vec<Vec<Occupant>>,
    busy: Vec<usize>,
    touched: Vec<usize>,
    /// Each car's box, kept whenever the cars move (`step`, `spawn`, `clear`): the
    /// collision check, the car ahead and the view read them within a step.
    boxes: Vec<OBox>,
}

/// The box of car `c` of dimensions `v`.
fn box_of(c: &Car, v: &VehicleParams) -> OBox {
    let (cx, cy) = c.state.centre(v);
    OBox {
        cx,
        cy,
        yaw: c.state.yaw,
        half_len: 0.5 * v.length,
        half_wid: 0.5 * v.width,
    }
}

/// A random successor of `lane`, or None at a dead end.
fn next_lane(map: &RoadMap, lane: usize, rng: &mut impl Rng) -> Option<usize> {
    let s = &map.route_successors(lane);
    if s.is_empty() {
        None
    } else {
        Some(s[rng.gen_range(0..s.len())])
    }
}

/// Appends random successors to `route` until it holds `len` lanes (or meets a dead end).
fn plan(map: &RoadMap, route: &mut Vec<usize>, len: usize, rng: &mut impl Rng) {
    while route.len() < len {
        match next_lane(map, *route.last().expect("a route has a lane"), rng) {
            Some(n) => route.push(n),
            None => break,
        }
    }
}

/// A point at travel distance `d` along `route` (walking into later lanes).
pub fn point_along(map: &RoadMap, route: &[usize], mut d: f64) -> (f64, f64, f64) {
    for (k, &lane) in route.iter().enumerate() {
        let len = map.graph.lanes[lane].length();
        if d <= len || k + 1 == route.len() {
            let p = map.pose_along(lane, d);
            return (p.x, p.y, p.heading);
        }
        d -= len;
    }
    (0.0, 0.0, 0.0)
}

/// Pure pursuit: the steer command in [-1, 1] that turns the rear axle onto the arc
/// through (tx, ty). The sine of the target's bearing from the heading is the cross
/// product of the heading and the unit vector to the target (no atan2 and sine of it).
pub fn pure_pursuit(s: &VehicleState, p: &VehicleParams, tx: f64, ty: f64) -> f64 {
    pure_pursuit_from(s, Heading::of(s.yaw), p, tx, ty)
}

/// `pure_pursuit` with the sine and cosine `h` of `s.yaw` already known.
pub fn pure_pursuit_from(s: &VehicleState, h: Heading, p: &VehicleParams, tx: f64, ty: f64) -> f64 {
    let (dx, dy) = (tx - s.x, ty - s.y);
    let dist = (dx * dx + dy * dy).sqrt();
    let sin_bearing = if dist > 0.0 {
        (dy * h.cos - dx * h.sin) / dist
    } else {
        0.0
    };
    let delta = (2.0 * p.wheelbase * sin_bearing / dist.max(0.5)).atan();
    (delta / p.max_steer).clamp(-1.0, 1.0)
}

/// Throttle and brake that give acceleration `a` at speed `v`.
pub fn pedals_for(p: &VehicleParams, a: f64, v: f64) -> (f64, f64) {
    let drag = if v > 0.0 {
        p.rolling + p.aero * v * v
    } else {
        0.0
    };
    let need = a + drag;
    if need >= 0.0 {
        ((need / p.max_accel).min(1.0), 0.0)
    } else {
        (0.0, (-need / p.max_brake).min(1.0))
    }
}

/// The ego as others see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Presence {
    pub lane: usize,
    pub d: f64,
    pub speed: f64,
    pub half_len: f64,
    /// A junction lane the ego's driver has reserved, as traffic cars do.
    pub reserved: Option<usize>,
}

impl Traffic {
    pub fn new(map: &RoadMap, vehicle: VehicleParams, params: TrafficParams) -> Self {
        Traffic {
            cars: vec![],
            parked: vec![],
            vehicle,
            params,
            occupancy: vec![Vec::new(); map.graph.lanes.len()],
            busy: vec![0; map.graph.lanes.len()],
            touched: vec![],
            boxes: vec![],
        }
    }

    /// Every moving car's box, in the order of `cars`.
    pub fn boxes(&self) -> &[OBox] {
        debug_assert_eq!(self.boxes.len(), self.cars.len(), "boxes are refreshed");
        &self.boxes
    }

    fn refresh_boxes(&mut self) {
        let v = &self.vehicle;
        self.boxes.clear();
        self.boxes.extend(self.cars.iter().map(|c| box_of(c, v)));
    }

    /// Removes every car, moving and parked.
    pub fn clear(&mut self) {
        self.cars.clear();
        self.parked.clear();
        self.boxes.clear();
    }

    /// The box of car `c`, as `boxes` holds it after a step.
    pub fn car_box(&self, c: &Car) -> OBox {
        box_of(c, &self.vehicle)
    }

    /// A random place on a driving lane outside junctions, at least `clear` metres from
    /// every point of `taken`: (lane, d).
    pub fn random_place(
        map: &RoadMap,
        rng: &mut impl Rng,
        taken: &[(f64, f64)],
        clear: f64,
    ) -> Option<(usize, f64)> {
        let g = &map.graph;
        // Lanes outside junctions that keep their width, picked in proportion to length.
        let lanes: Vec<usize> = (0..g.lanes.len())
            .filter(|&i| g.lanes[i].junction.is_none() && !map.narrows(i))
            .collect();
        let mut cumulative = Vec::with_capacity(lanes.len());
        let mut total = 0.0;
        for &i in &lanes {
            total += g.lanes[i].length();
            cumulative.push(total);
        }
        if lanes.is_empty() {
            return None;
        }
        for _ in 0..200 {
            let pick = rng.gen_range(0.0..total);
            let lane = lanes[cumulative
                .partition_point(|&c| c < pick)
                .min(lanes.len() - 1)];
            let len = g.lanes[lane].length();
            if len < 12.0 {
                continue;
            }
            let d = rng.gen_range(5.0..len - 5.0);
            let p = map.pose_along(lane, d);
            if taken
                .iter()
                .all(|&(x, y)| (x - p.x).hypot(y - p.y) >= clear)
            {
                return Some((lane, d));
            }
        }
        None
    }

    /// Spawns `cars` moving cars and `parked` parked ones, away from `avoid` points.
    pub fn spawn(
        &mut self,
        map: &RoadMap,
        cars: usize,
        parked: usize,
        avoid: &[(f64, f64)],
        rng: &mut impl Rng,
    ) {
        self.cars.clear();
        self.parked.clear();
        let mut taken: Vec<(f64, f64)> = avoid.to_vec();
        for _ in 0..cars {
            let Some((lane, d)) = Self::random_place(map, rng, &taken, 12.0) else {
                break;
            };
            let p = map.pose_along(lane, d);
            taken.push((p.x, p.y));
            let spread = self.params.speed_spread;
            let desired =
                self.params.idm.desired_speed * rng.gen_range(1.0 - spread..=1.0 + spread);
            let mut route = vec![lane];
            plan(map, &mut route, ROUTE_LANES, rng);
            self.cars.push(Car {
                state: VehicleState::from_centre(p.x, p.y, p.heading, 0.5 * desired, &self.vehicle),
                route,
                d,
                desired_speed: desired,
                reserved: None,
            });
        }
        // A parked car stands wholly beside its lane, a kerb's gap from the lane's right
        // edge, only where the shoulder, parking or sidewalk there holds it over its whole
        // length: never in a driving lane, and never on a road without that room.
        let (half_len, half_wid) = (0.5 * self.vehicle.length, 0.5 * self.vehicle.width);
        let needed = PARKED_GAP + 2.0 * half_wid;
        for _ in 0..parked {
            let Some((lane, d)) = Self::random_place(map, rng, &taken, 15.0) else {
                break;
            };
            let gl = &map.graph.lanes[lane];
            if d < 15.0 || d > gl.length() - 15.0 {
                continue;
            }
            if [d - half_len, d, d + half_len]
                .iter()
                .any(|&e| map.kerb_room(lane, e) < needed)
            {
                continue;
            }
            let p = map.pose_along(lane, d);
            taken.push((p.x, p.y));
            let off = 0.5 * p.width + PARKED_GAP + half_wid;
            let (rx, ry) = (p.heading.sin(), -p.heading.cos());
            self.parked.push(OBox {
                cx: p.x + off * rx,
                cy: p.y + off * ry,
                yaw: p.heading,
                half_len,
                half_wid,
            });
        }
        self.refresh_boxes();
    }

    fn occupy(&mut self, lane: usize, o: Occupant) {
        if self.occupancy[lane].is_empty() {
            self.touched.push(lane);
        }
        self.occupancy[lane].push(o);
    }

    /// Who is on which lane now, and which junction lanes are busy.
    fn survey(&mut self, map: &RoadMap, ego: Option<Presence>) {
        for &l in &self.touched {
            self.occupancy[l].clear();
            self.busy[l] = 0;
        }
        self.touched.clear();
        let half = 0.5 * self.vehicle.length;
        let mut marks = Vec::with_capacity(self.cars.len() * 2 + 2);
        for (i, c) in self.cars.iter().enumerate() {
            let o = Occupant {
                d: c.d,
                speed: c.state.speed,
                half_len: half,
                who: i,
            };
            marks.push((c.route[0], o));
            // A car across the end of its lane is on the next one too.
            let len = map.graph.lanes[c.route[0]].length();
            if c.d + half > len && c.route.len() > 1 {
                marks.push((c.route[1], Occupant { d: c.d - len, ..o }));
            }
            if let Some(r) = c.reserved {
                marks.push((
                    r,
                    Occupant {
                        d: f64::NEG_INFINITY,
                        ..o
                    },
                ));
            }
        }
        if let Some(e) = ego {
            let o = Occupant {
                d: e.d,
                speed: e.speed,
                half_len: e.half_len,
                who: EGO,
            };
            marks.push((e.lane, o));
            if let Some(r) = e.reserved.filter(|&r| r != e.lane) {
                marks.push((
                    r,
                    Occupant {
                        d: f64::NEG_INFINITY,
                        ..o
                    },
                ));
            }
        }
        for (lane, o) in marks {
            self.occupy(lane, o);
            self.busy[lane] += 1;
        }
        for &l in &self.touched {
            self.occupancy[l].sort_by(|a, b| a.d.total_cmp(&b.d));
        }
    }

    /// Whether junction lane `lane` may be entered by `who` now: no conflicting lane is
    /// occupied or reserved by anyone else.
    pub fn junction_clear(&self, rules: &LaneRules, lane: usize, who: usize) -> bool {
        rules.conflicts[lane]
            .iter()
            .all(|&c| self.busy[c] == 0 || self.occupancy[c].iter().all(|o| o.who == who))
    }

    /// Nearest someone ahead of travel distance `d` on `route`: (gap, speed).
    pub fn leader(
        &self,
        map: &RoadMap,
        route: &[usize],
        d: f64,
        half_len: f64,
        who: usize,
    ) -> Option<(f64, f64)> {
        let mut base = 0.0;
        for (k, &lane) in route.iter().enumerate() {
            let from = if k == 0 { d } else { f64::NEG_INFINITY };
            let ahead = self.occupancy[lane]
                .iter()
                .filter(|o| o.who != who && o.d.is_finite() && o.d > from)
                .min_by(|a, b| a.d.total_cmp(&b.d));
            if let Some(o) = ahead {
                return Some((base + o.d - d - half_len - o.half_len, o.speed));
            }
            base += map.graph.lanes[lane].length();
            if base - d > LEADER_HORIZON {
                break;
            }
        }
        None
    }

    /// The stop the junction ahead asks for, as a standing leader: (gap, 0). Reserves the
    /// junction lane when the car is close and may go. `k` is the route index of the first
    /// junction lane ahead.
    #[allow(clippy::too_many_arguments)]
    pub fn junction_stop(
        &mut self,
        map: &RoadMap,
        lights: &TrafficLights,
        rules: &LaneRules,
        route: &[usize],
        d: f64,
        speed: f64,
        half_len: f64,
        who: usize,
        time: f64,
        reserved: &mut Option<usize>,
    ) -> Option<(f64, f64)> {
        let g = &map.graph;
        let mut to_entry = -d;
        let mut entry = None;
        for k in 0..route.len() {
            to_entry += g.lanes[route[k]].length();
            if k + 1 < route.len()
                && g.lanes[route[k]].junction.is_none()
                && g.lanes[route[k + 1]].junction.is_some()
            {
                entry = Some((route[k], route[k + 1]));
                break;
            }
            if to_entry > LEADER_HORIZON {
                return None;
            }
        }
        let (approach, jlane) = entry?;
        if *reserved == Some(jlane) {
            return None;
        }
        let decel = self.params.idm.decel;
        let braking = speed * speed / (2.0 * decel);
        if to_entry > braking + 15.0 {
            return None;
        }
        let stop_gap = to_entry - half_len - 0.5;
        let light = lights.approach_of(approach).map(|a| lights.state(a, time));
        let light_says_go = match light {
            None | Some(LightState::Green) => true,
            Some(LightState::Yellow) => braking > stop_gap - 1.0,
            Some(LightState::Red) => stop_gap < -0.5,
        };
        if light_says_go && self.junction_clear(rules, jlane, who) {
            if to_entry < braking + 4.0 + half_len {
                *reserved = Some(jlane);
                self.occupy(
                    jlane,
                    Occupant {
                        d: f64::NEG_INFINITY,
                        speed,
                        half_len,
                        who,
                    },
                );
                self.busy[jlane] += 1;
            }
            return None;
        }
        Some((stop_gap.max(0.0), 0.0))
    }

    /// One control period for every car. `mu` is the grip of the weather.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        map: &RoadMap,
        lights: &TrafficLights,
        rules: &LaneRules,
        ego: Option<Presence>,
        time: f64,
        mu: f64,
        dt: f64,
        rng: &mut impl Rng,
    ) {
        self.survey(map, ego);
        let half = 0.5 * self.vehicle.length;
        // Each car's box is kept where the step finds its centre, in the order of `cars`.
        self.boxes.clear();
        for i in 0..self.cars.len() {
            // The route is taken out for the step (no copy) and put back below.
            let route = std::mem::take(&mut self.cars[i].route);
            let (d, speed, mut reserved) = {
                let c = &self.cars[i];
                (c.d, c.state.speed, c.reserved)
            };
            let mut lead = self.leader(map, &route, d, half, i);
            if let Some(stop) = self.junction_stop(
                map,
                lights,
                rules,
                &route,
                d,
                speed,
                half,
                i,
                time,
                &mut reserved,
            ) {
                if lead.is_none_or(|l| stop.0 < l.0) {
                    lead = Some(stop);
                }
            }
            let cap = rules.speed_cap(map, &route, d, 0.8 * self.params.idm.decel, 40.0);
            let idm = IdmParams {
                desired_speed: self.cars[i].desired_speed.min(cap),
                ..self.params.idm
            };
            let a = idm_accel(&idm, speed, lead);
            let (throttle, brake) = pedals_for(&self.vehicle, a, speed);
            let look = self.params.lookahead_min + self.params.lookahead_gain * speed;
            // Look-ahead measured from the rear axle, which sits behind the centre.
            let (tx, ty, _) = point_along(map, &route, d - self.vehicle.rear_to_centre + look);
            let car = &mut self.cars[i];
            car.route = route;
            // The heading's sine and cosine serve the steering, the motion and the box.
            let heading = Heading::of(car.state.yaw);
            let steer = pure_pursuit_from(&car.state, heading, &self.vehicle, tx, ty);
            let (_, heading) = vehicle::step_from(
                &mut car.state,
                &self.vehicle,
                heading,
                steer,
                throttle,
                brake,
                mu,
                dt,
            );
            car.reserved = reserved;
            // Where the centre now is along the lane: one Newton step from the guess.
            let (cx, cy) = car.state.centre_at(&self.vehicle, heading);
            self.boxes.push(OBox {
                cx,
                cy,
                yaw: car.state.yaw,
                half_len: half,
                half_wid: 0.5 * self.vehicle.width,
            });
            let mut nd = d + car.state.speed * dt;
            let p = map.pose_along(car.route[0], nd);
            nd += (cx - p.x) * p.heading.cos() + (cy - p.y) * p.heading.sin();
            car.d = nd.max(0.0);
            let len = map.graph.lanes[car.route[0]].length();
            if car.d > len {
                if car.route.len() < 2 {
                    // A dead end: the car leaves the world and comes back elsewhere.
                    self.respawn(map, i, rng);
                    self.boxes[i] = box_of(&self.cars[i], &self.vehicle);
                    continue;
                }
                let left = car.route.remove(0);
                car.d -= len;
                if car.reserved == Some(left) {
                    car.reserved = None;
                }
                plan(map, &mut car.route, ROUTE_LANES, rng);
            }
        }
    }

    fn respawn(&mut self, map: &RoadMap, i: usize, rng: &mut impl Rng) {
        let taken: Vec<(f64, f64)> = self
            .cars
            .iter()
            .map(|c| c.state.centre(&self.vehicle))
            .collect();
        if let Some((lane, d)) = Self::random_place(map, rng, &taken, 12.0) {
            let p = map.pose_along(lane, d);
            let c = &mut self.cars[i];
            c.state = VehicleState::from_centre(p.x, p.y, p.heading, 0.0, &self.vehicle);
            c.route = vec![lane];
            c.d = d;
            c.reserved = None;
            plan(map, &mut c.route, ROUTE_LANES, rng);
        }
    }

    /// Pairs of traffic cars (moving or parked) whose boxes overlap.
    pub fn collisions(&self) -> Vec<(usize, usize)> {
        let boxes: Vec<OBox> = self.boxes().iter().chain(&self.parked).copied().collect();
        let mut out = vec![];
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                if super::collision::overlap(&boxes[i], &boxes[j]) {
                    out.push((i, j));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn pure_pursuit_steers_by_the_bearing_of_the_target_from_the_rear_axle() {
        // atan(2 L sin(bearing) / distance) / max_steer with L = 2.9 m, max 35 degrees.
        let p = VehicleParams::default();
        let at = |x, y, yaw| VehicleState {
            x,
            y,
            yaw,
            ..Default::default()
        };
        let cases = [
            // 1 m left of a point 10 m ahead, heading east; the same to the right.
            (at(0.0, 0.0, 0.0), (10.0, 1.0), 0.0939040871849703),
            (at(0.0, 0.0, 0.0), (10.0, -1.0), -0.0939040871849703),
            // Heading north, 1 m to the west is to the left.
            (at(0.0, 0.0, FRAC_PI_2), (-1.0, 10.0), 0.0939040871849703),
            // Behind and to the left: the bearing's sine is 2 / sqrt(29).
            (at(0.0, 0.0, 0.0), (-5.0, 2.0), 0.6228974138957664),
            // Nearer than 0.5 m, heading west: the distance counts as 0.5 m.
            (at(5.0, 5.0, PI), (4.6, 5.02), -0.8595056707948645),
            // Beyond the largest steer.
            (at(0.0, 0.0, 0.0), (3.0, 3.0), 1.0),
            // On the rear axle itself: straight on.
            (at(2.0, 1.0, 0.3), (2.0, 1.0), 0.0),
        ];
        for (state, (tx, ty), want) in cases {
            let got = pure_pursuit(&state, &p, tx, ty);
            assert!(
                (got - want).abs() < 1e-12,
                "{state:?} to {tx},{ty}: {got} vs {want}"
            );
        }
    }
}
