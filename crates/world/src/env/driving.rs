//! The driving world: one ego car on a town's roads among traffic, lights and weather,
//! seen through the bird's-eye sensor, paid by every task's reward each step.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::*;
use crate::map::geometry::wrap_angle;
use crate::map::RoadMap;
use crate::sensor::bev::{self, BevConfig, Scene};
use crate::sensor::raster::StaticLayers;
use crate::sim::collision::{overlap, OBox};
use crate::sim::lights::{LightState, LightTiming, TrafficLights};
use crate::sim::traffic::{point_along, LaneRules, Presence, Traffic, TrafficParams};
use crate::sim::vehicle::{self, VehicleParams, VehicleState};
use crate::sim::weather::Weather;
use crate::task::{episode_end, rewards, EndCause, EndLimits, EndSignals, Measures, RewardParams};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Density {
    Empty,
    Light,
    Moderate,
    Dense,
}

impl Density {
    pub const ALL: [Density; 4] = [
        Density::Empty,
        Density::Light,
        Density::Moderate,
        Density::Dense,
    ];
    /// (moving cars, parked cars) per kilometre of driving lane.
    fn per_km(self) -> (f64, f64) {
        match self {
            Density::Empty => (0.0, 0.0),
            Density::Light => (2.0, 0.5),
            Density::Moderate => (5.0, 1.0),
            Density::Dense => (9.0, 1.5),
        }
    }
    /// Cars for a town with `km` of driving lanes.
    pub fn counts(self, km: f64) -> (usize, usize) {
        let (c, p) = self.per_km();
        ((c * km).round() as usize, (p * km).round() as usize)
    }
    pub fn parse(s: &str) -> Option<Density> {
        Density::ALL.into_iter().find(|d| d.name() == s)
    }
    pub fn name(self) -> &'static str {
        match self {
            Density::Empty => "empty",
            Density::Light => "light",
            Density::Moderate => "moderate",
            Density::Dense => "dense",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    pub bev: BevConfig,
    pub vehicle: VehicleParams,
    pub traffic: TrafficParams,
    pub density: Density,
    /// Exact car counts, overriding the density's when given.
    pub cars: Option<usize>,
    pub parked: Option<usize>,
    pub weather: Weather,
    /// Every this many steps (over all episodes) the next reset draws weather and density
    /// afresh; 0 keeps them fixed. The paper: 10,000. The steps are those of all the worlds
    /// a run steps together where it tells the world (`Env::set_clock`, as training and
    /// `VecEnv` do), else the world's own control periods.
    pub schedule_every: u64,
    pub episode_steps: u64,
    /// An episode ends when the ego is under 1 km/h this long, seconds (paper: 60).
    pub stall_seconds: f64,
    /// Heading against the lane beyond this many degrees ...
    pub wrong_way_degrees: f64,
    /// ... for this long ends the episode, seconds.
    pub wrong_way_seconds: f64,
    pub rewards: RewardParams,
    pub lights: LightTiming,
    /// The observation's vector carries the driving state (see `VECTOR`); false: zeros
    /// there, so that the view and the car's own controls are all an agent has.
    pub driving_state: bool,
    /// The stall's clock runs only while the ego stands free: no car ahead in its path
    /// within `BLOCKED_WITHIN` and no red or yellow light's stop line within it (standing
    /// behind a car or at a red light restarts the clock). For training worlds whose
    /// stalls come soon (a car waits up to about 20 s at a red light, longer in its queue).
    pub stall_free_only: bool,
    /// With the driving state, the vector's last value is the seconds the ego has stood
    /// free (`slot::STOOD_FREE`, `DrivingEnv::stood_free`); false: 0 there. A stall ends
    /// an episode a fixed time into standing, a clock nothing else in the observation
    /// shows: a world model that learns from sequences of a few seconds cannot foresee
    /// it, and its charge falls on standing at random.
    pub standing_clock: bool,
}

/// Standing with a car ahead or a red light's stop line this near (m) is waiting, not a
/// stall in the making (`WorldConfig::stall_free_only`).
pub const BLOCKED_WITHIN: f64 = 10.0;

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            bev: BevConfig::default(),
            vehicle: VehicleParams::default(),
            traffic: TrafficParams::default(),
            density: Density::Moderate,
            cars: None,
            parked: None,
            weather: Weather::Clear,
            schedule_every: 0,
            episode_steps: 1000,
            stall_seconds: 60.0,
            wrong_way_degrees: 100.0,
            wrong_way_seconds: 1.0,
            rewards: RewardParams::default(),
            lights: LightTiming::default(),
            driving_state: true,
            stall_free_only: false,
            standing_clock: false,
        }
    }
}

impl WorldConfig {
    pub fn check(&self) -> Result<(), EnvError> {
        let bad = |m: String| Err(EnvError::Config(m));
        if !(16..=1024).contains(&self.bev.size) {
            return bad(format!(
                "bev.size must be in 16..1024, got {}",
                self.bev.size
            ));
        }
        if !(self.bev.res > 0.0 && self.bev.res.is_finite()) {
            return bad(format!("bev.res must be positive, got {}", self.bev.res));
        }
        if self.bev.frames == 0 || self.bev.frames > 16 {
            return bad(format!(
                "bev.frames must be in 1..16, got {}",
                self.bev.frames
            ));
        }
        if self.episode_steps == 0 {
            return bad("episode_steps must be at least 1".into());
        }
        Ok(())
    }
}

/// What all worlds on one map share: the map, its static sensor layers, its lane rules.
#[derive(Debug)]
pub struct Town {
    pub map: RoadMap,
    pub layers: StaticLayers,
    pub rules: LaneRules,
}

impl Town {
    pub fn new(map: RoadMap, res: f64) -> Arc<Town> {
        let layers = StaticLayers::build(&map, res);
        let rules = LaneRules::build(&map);
        Arc::new(Town { map, layers, rules })
    }
}

/// The planned route and where the ego is along it.
#[derive(Debug, Clone, Default)]
pub(crate) struct Route {
    pub lanes: Vec<usize>,
    /// Index into lanes of the lane the ego is on.
    pub idx: usize,
    /// Travel distance of the ego's centre along lanes[idx].
    pub d: f64,
    /// Metres of route covered before lanes[idx], less the travel distance the episode
    /// (or a re-planning) began at on the first lane, so that `done + d` counts metres
    /// driven.
    pub done: f64,
}

/// Other cars as the ego sees them (`DrivingEnv::surroundings`).
struct Surroundings {
    /// Centre to centre to the nearest car, metres.
    nearest: f64,
    /// Seconds until the ego reaches a car ahead in its path at the present speeds.
    ttc: f64,
    /// Bumper to bumper to the nearest car ahead in the ego's path within `GAP_RANGE`
    /// (`GAP_RANGE` when none), and the speed the ego closes on it at (0 when none).
    gap: f64,
    closing: f64,
    /// The distance to the stop line of the next red or yellow light on the route
    /// (`stop_ahead`), measured only where something reads it: a standing ego's stall
    /// (`stall_free_only`) or clock (`standing_clock`).
    stop: Option<f64>,
}

/// How far ahead the route is kept planned, metres.
const ROUTE_AHEAD: f64 = 400.0;

/// The driving world.
pub struct DrivingEnv {
    pub town: Arc<Town>,
    pub cfg: WorldConfig,
    pub(crate) lights: TrafficLights,
    pub traffic: Traffic,
    pub ego: VehicleState,
    pub(crate) route: Route,
    pub(crate) rng: ChaCha8Rng,
    pub time: f64,
    pub steps: u64,
    total_steps: u64,
    /// The steps of all the worlds stepped with this one, as `Env::set_clock` last told
    /// them; the schedule reads these in place of `total_steps` once told.
    clock: Option<u64>,
    last_schedule: u64,
    pub weather: Weather,
    pub density: Density,
    frames: Vec<Vec<u8>>,
    frame_head: usize,
    last_action: Action,
    /// Seconds stood (under 1 km/h), and of those the seconds stood free (`stood_free`):
    /// the stall counts one or the other (`WorldConfig::stall_free_only`).
    stood_for: f64,
    free_for: f64,
    wrong_for: f64,
    done: bool,
    /// A junction lane reserved by the rule-based driver.
    pub(crate) ego_reserved: Option<usize>,
    skidding: bool,
    /// What of the town the ego has driven, over all episodes of this world.
    pub coverage: crate::coverage::Coverage,
}

impl DrivingEnv {
    pub fn new(town: Arc<Town>, cfg: WorldConfig) -> Result<Self, EnvError> {
        cfg.check()?;
        if town.map.graph.lanes.is_empty() {
            return Err(EnvError::Config(format!(
                "{} has no driving lanes",
                town.map.source
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let lights = TrafficLights::build(&town.map, cfg.lights, &mut rng);
        let traffic = Traffic::new(&town.map, cfg.vehicle, cfg.traffic);
        let n = cfg.bev.size * cfg.bev.size;
        Ok(DrivingEnv {
            lights,
            traffic,
            ego: VehicleState::default(),
            route: Route::default(),
            rng,
            time: 0.0,
            steps: 0,
            total_steps: 0,
            clock: None,
            last_schedule: 0,
            weather: cfg.weather,
            density: cfg.density,
            frames: vec![vec![0; n]; cfg.bev.frames],
            frame_head: 0,
            last_action: Action::default(),
            stood_for: 0.0,
            free_for: 0.0,
            wrong_for: 0.0,
            done: true,
            ego_reserved: None,
            skidding: false,
            coverage: crate::coverage::Coverage::new(&town.map),
            town,
            cfg,
        })
    }

    pub fn map(&self) -> &RoadMap {
        &self.town.map
    }

    pub fn ego_box(&self) -> OBox {
        let (cx, cy) = self.ego.centre(&self.cfg.vehicle);
        OBox {
            cx,
            cy,
            yaw: self.ego.yaw,
            half_len: 0.5 * self.cfg.vehicle.length,
            half_wid: 0.5 * self.cfg.vehicle.width,
        }
    }

    /// The route lane the ego is on and the lanes after it.
    pub fn route_ahead(&self) -> &[usize] {
        &self.route.lanes[self.route.idx..]
    }

    /// Travel distance of the ego's centre along its current route lane.
    pub fn route_d(&self) -> f64 {
        self.route.d
    }

    fn extend_route(&mut self) {
        let map = &self.town.map;
        let mut ahead: f64 = self.route.lanes[self.route.idx..]
            .iter()
            .map(|&l| map.graph.lanes[l].length())
            .sum::<f64>()
            - self.route.d;
        while ahead < ROUTE_AHEAD {
            let last = *self.route.lanes.last().expect("route has a lane");
            let succ = map.route_successors(last);
            if succ.is_empty() {
                break;
            }
            let next = succ[self.rng.gen_range(0..succ.len())];
            self.route.lanes.push(next);
            ahead += map.graph.lanes[next].length();
        }
        // Forget lanes far behind, keeping one for the view of the route behind the car.
        if self.route.idx > 2 {
            let drop = self.route.idx - 1;
            self.route.lanes.drain(..drop);
            self.route.idx -= drop;
        }
    }

    /// Moves the ego's route position to its present centre (a Newton step or two along
    /// the lane), moving to the next or previous route lane across lane ends.
    fn track_route(&mut self) -> (f64, f64, f64) {
        let map = &self.town.map;
        let (cx, cy) = self.ego.centre(&self.cfg.vehicle);
        for _ in 0..3 {
            let lane = self.route.lanes[self.route.idx];
            let p = map.pose_along(lane, self.route.d);
            self.route.d += (cx - p.x) * p.heading.cos() + (cy - p.y) * p.heading.sin();
            let len = map.graph.lanes[lane].length();
            if self.route.d > len && self.route.idx + 1 < self.route.lanes.len() {
                self.route.d -= len;
                self.route.done += len;
                self.route.idx += 1;
            } else if self.route.d < 0.0 && self.route.idx > 0 {
                self.route.idx -= 1;
                let plen = map.graph.lanes[self.route.lanes[self.route.idx]].length();
                self.route.d += plen;
                self.route.done -= plen;
            }
        }
        self.route_error()
    }

    /// The ego centre's signed offset from the route lane's centre at its place along the
    /// route (positive left), its heading minus the lane's, and the lane's width.
    fn route_error(&self) -> (f64, f64, f64) {
        let map = &self.town.map;
        let (cx, cy) = self.ego.centre(&self.cfg.vehicle);
        let lane = self.route.lanes[self.route.idx];
        let len = map.graph.lanes[lane].length();
        let p = map.pose_along(lane, self.route.d.clamp(0.0, len));
        let (dx, dy) = (cx - p.x, cy - p.y);
        let lateral = p.heading.cos() * dy - p.heading.sin() * dx;
        (lateral, wrap_angle(self.ego.yaw - p.heading), p.width)
    }

    /// Plans a new route from the lane the ego is on, when it has left the planned one.
    fn replan_from(&mut self, lane: usize, s: f64) {
        let d = self.town.map.graph.lanes[lane].d_at(s);
        // The progress goes on from where it was: the new lane's first `d` metres are not
        // driven.
        self.route = Route {
            lanes: vec![lane],
            idx: 0,
            d,
            done: self.route_progress() - d,
        };
        self.extend_route();
    }

    pub fn route_progress(&self) -> f64 {
        self.route.done + self.route.d
    }

    fn presence(&self) -> Option<Presence> {
        let lane = self.route.lanes[self.route.idx];
        let along = self.ego.speed
            * wrap_angle(self.ego.yaw - self.town.map.pose_along(lane, self.route.d).heading).cos();
        Some(Presence {
            lane,
            d: self.route.d,
            speed: along,
            half_len: 0.5 * self.cfg.vehicle.length,
            reserved: self.ego_reserved,
        })
    }

    /// Nearest car, time to collision with the car ahead in the path, and its gap.
    fn surroundings(&self) -> Surroundings {
        let ego = self.ego_box();
        let (s, c) = ego.yaw.sin_cos();
        let mut nearest = f64::INFINITY;
        let mut ttc = f64::INFINITY;
        let (mut ahead_gap, mut ahead_closing) = (GAP_RANGE, 0.0);
        let speeds = self.traffic.cars.iter().map(|car| car.state.speed);
        let moving = self.traffic.boxes().iter().copied().zip(speeds);
        let parked = self.traffic.parked.iter().map(|b| (*b, 0.0));
        for (b, v) in moving.chain(parked) {
            let (dx, dy) = (b.cx - ego.cx, b.cy - ego.cy);
            let d2 = dx * dx + dy * dy;
            nearest = nearest.min(d2);
            if d2 > 2500.0 {
                continue;
            }
            let fwd = dx * c + dy * s;
            let side = -dx * s + dy * c;
            if fwd <= 0.0 || side.abs() > ego.half_wid + b.half_wid {
                continue;
            }
            let gap = (fwd - ego.half_len - b.half_len).max(0.0);
            let closing = self.ego.speed - v * wrap_angle(b.yaw - ego.yaw).cos();
            if closing > 1e-6 {
                ttc = ttc.min(gap / closing);
            }
            if gap < ahead_gap {
                (ahead_gap, ahead_closing) = (gap, closing);
            }
        }
        // The route walk for the stop line only where it is read: a standing ego's
        // free-only stall or standing clock.
        let clocks_read = (self.cfg.stall_free_only || self.cfg.standing_clock) && self.stands();
        Surroundings {
            nearest: nearest.sqrt(),
            ttc,
            gap: ahead_gap,
            closing: ahead_closing,
            stop: clocks_read.then(|| self.stop_ahead()),
        }
    }

    /// Whether the ego stands (under 1 km/h): where the stall's clock runs.
    fn stands(&self) -> bool {
        self.ego.speed < 1.0 / 3.6
    }

    /// Seconds the ego has stood (under 1 km/h) with no car ahead in its path within
    /// `BLOCKED_WITHIN` and no red or yellow light's stop line within it, 0 while it
    /// moves or waits; where `stall_free_only` is set, the stall's own clock. With
    /// `standing_clock` it is measured alike whatever a world's stall counts, so that the
    /// vector's value means the same in training and evaluation (without it or
    /// `stall_free_only` the stop line is not looked for and only a car ahead blocks).
    pub fn stood_free(&self) -> f64 {
        self.free_for
    }

    /// The first car the ego's box overlaps, if any: the relative speed of the impact and
    /// what was hit.
    fn collision(&self) -> Option<(f64, Collider)> {
        let ego = self.ego_box();
        let (vx, vy) = (
            self.ego.speed * self.ego.yaw.cos(),
            self.ego.speed * self.ego.yaw.sin(),
        );
        for (car, &b) in self.traffic.cars.iter().zip(self.traffic.boxes()) {
            if overlap(&ego, &b) {
                let (ux, uy) = (car.state.speed * b.yaw.cos(), car.state.speed * b.yaw.sin());
                let with = Collider::moving_at(b.cx - ego.cx, b.cy - ego.cy, ego.yaw);
                return Some(((vx - ux).hypot(vy - uy), with));
            }
        }
        self.traffic
            .parked
            .iter()
            .find(|b| overlap(&ego, b))
            .map(|_| (self.ego.speed, Collider::Parked))
    }

    fn off_road(&self) -> bool {
        let layers = &self.town.layers;
        self.ego_box()
            .corners()
            .iter()
            .any(|&(x, y)| !layers.drivable_at(x, y))
    }

    /// Heading error against the lane the ego physically stands on, outside junctions.
    fn against_lane(&self) -> Option<f64> {
        let (cx, cy) = self.ego.centre(&self.cfg.vehicle);
        let map = &self.town.map;
        let p = map.project_filtered(cx, cy, |l| map.graph.lanes[l].junction.is_none())?;
        if p.distance > 0.5 * p.waypoint.width {
            return None;
        }
        Some(wrap_angle(self.ego.yaw - p.waypoint.heading).abs())
    }

    fn render_frame(&mut self) {
        let ego = self.ego_box();
        let map = &self.town.map;
        let reach = self.cfg.bev.size as f64 * self.cfg.bev.res * 1.5;
        let near = |b: &OBox| (b.cx - ego.cx).powi(2) + (b.cy - ego.cy).powi(2) < reach * reach;
        let vehicles: Vec<OBox> = self.traffic.boxes().iter().copied().filter(near).collect();
        let obstacles: Vec<OBox> = self.traffic.parked.iter().copied().filter(near).collect();
        let lights: Vec<_> = self
            .lights
            .approaches
            .iter()
            .enumerate()
            .filter(|(_, a)| (a.x - ego.cx).powi(2) + (a.y - ego.cy).powi(2) < reach * reach)
            .map(|(i, a)| {
                let b = OBox {
                    cx: a.x - 0.5 * a.heading.cos(),
                    cy: a.y - 0.5 * a.heading.sin(),
                    yaw: a.heading,
                    half_len: 0.5,
                    half_wid: 0.5 * a.width,
                };
                (b, self.lights.state(i, self.time))
            })
            .collect();
        // The route from a little behind the car to the edge of the view ahead: lane poses
        // every metre, the band drawn along the chords between them (under 1.3 cm off the
        // curve at the towns' sharpest 10 m radius, a twentieth of a pixel).
        let ahead = self.cfg.bev.size as f64 * self.cfg.bev.res;
        let lanes = &self.route.lanes[self.route.idx..];
        let metres = (ahead + 4.0).ceil() as usize;
        let route: Vec<(f64, f64)> = (0..=metres)
            .map(|k| {
                let (x, y, _) = point_along(map, lanes, (self.route.d - 4.0 + k as f64).max(0.0));
                (x, y)
            })
            .collect();
        let scene = Scene {
            ego,
            vehicles: &vehicles,
            obstacles: &obstacles,
            lights: &lights,
            route: &route,
            range: self.weather.sensor_range(),
            noise: self.weather.noise(),
        };
        self.frame_head = (self.frame_head + 1) % self.frames.len();
        let out = &mut self.frames[self.frame_head];
        bev::render(&self.town.layers, &self.cfg.bev, &scene, &mut self.rng, out);
    }

    /// The observation, with the other cars as `around` finds them (measured once a step,
    /// for the step info and the vector both).
    fn observation(&self, around: &Surroundings) -> Observation {
        let mut bev = vec![0; self.view_len()];
        let mut vector = [0.0; VECTOR];
        self.write_observation(around, &mut bev, &mut vector);
        Observation { bev, vector }
    }

    /// The observation written into `bev` (frames x size x size, oldest frame first) and
    /// `vector` (`VECTOR` values).
    fn write_observation(&self, around: &Surroundings, bev: &mut [u8], vector: &mut [f32]) {
        let k = self.frames.len();
        for (i, out) in bev.chunks_exact_mut(self.frames[0].len()).enumerate() {
            out.copy_from_slice(&self.frames[(self.frame_head + 1 + i) % k]);
        }
        let vector: &mut [f32; VECTOR] = vector.try_into().expect("VECTOR values");
        vector.fill(0.0);
        let a = self.last_action;
        vector[slot::SPEED] = self.ego.speed as f32;
        vector[slot::STEER] = a.steer as f32;
        vector[slot::THROTTLE] = a.throttle as f32;
        vector[slot::BRAKE] = a.brake as f32;
        if self.cfg.driving_state {
            self.write_driving_state(around, vector);
        }
    }

    /// Bytes of an observation's view: frames x size x size.
    pub fn view_len(&self) -> usize {
        self.frames.len() * self.frames[0].len()
    }

    /// `Env::reset` with the first observation written into the caller's buffers (`bev`
    /// of `view_len` bytes, `vector` of `VECTOR` values) rather than returned.
    pub fn reset_into(&mut self, seed: u64, bev: &mut [u8], vector: &mut [f32]) {
        self.check_buffers(bev, vector);
        let around = self.begin(seed);
        self.write_observation(&around, bev, vector);
    }

    /// `Env::step` with the observation written into the caller's buffers, as
    /// `reset_into`: for bindings that fill arrays they own, one copy from the frames.
    pub fn step_into(
        &mut self,
        action: &Action,
        bev: &mut [u8],
        vector: &mut [f32],
    ) -> Result<Outcome, EnvError> {
        self.check_buffers(bev, vector);
        let (outcome, around) = self.advance(action)?;
        self.write_observation(&around, bev, vector);
        Ok(outcome)
    }

    fn check_buffers(&self, bev: &[u8], vector: &[f32]) {
        assert_eq!(
            bev.len(),
            self.view_len(),
            "view buffer of frames x size x size"
        );
        assert_eq!(vector.len(), VECTOR, "vector buffer of VECTOR values");
    }

    /// The vector's driving state (see `VECTOR`), measured where the ego now is.
    fn write_driving_state(&self, around: &Surroundings, vector: &mut [f32; VECTOR]) {
        let (lateral, heading_error, _) = self.route_error();
        let (cx, cy) = self.ego.centre(&self.cfg.vehicle);
        let lanes = &self.route.lanes[self.route.idx..];
        let (tx, ty, _) = point_along(&self.town.map, lanes, self.route.d.max(0.0) + BEARING_AHEAD);
        let bearing = wrap_angle((ty - cy).atan2(tx - cx) - self.ego.yaw);
        vector[slot::LATERAL] = lateral as f32;
        vector[slot::HEADING_ERROR] = heading_error as f32;
        vector[slot::BEARING] = bearing as f32;
        vector[slot::GAP] = around.gap as f32;
        vector[slot::CLOSING] = around.closing as f32;
        if self.cfg.standing_clock {
            vector[slot::STOOD_FREE] = self.free_for as f32;
        }
    }

    /// From the ego's front to the stop line of the next light on its route that shows red
    /// or yellow, within `GAP_RANGE` (0 with the front past the line, `GAP_RANGE` when
    /// none). The stall's clock reads it (`stall_free_only`, `standing_clock`, through
    /// `Surroundings::stop`): standing at a red light's line is waiting, not a stall.
    fn stop_ahead(&self) -> f64 {
        let graph = &self.town.map.graph;
        let mut to_line = -self.route.d - 0.5 * self.cfg.vehicle.length;
        for &lane in &self.route.lanes[self.route.idx..] {
            to_line += graph.lanes[lane].length();
            if to_line > GAP_RANGE {
                break;
            }
            let light = self
                .lights
                .approach_of(lane)
                .map(|a| self.lights.state(a, self.time));
            if matches!(light, Some(LightState::Red | LightState::Yellow)) {
                return to_line.max(0.0);
            }
        }
        GAP_RANGE
    }

    /// The latest frame alone (size x size class ids).
    pub fn latest_frame(&self) -> &[u8] {
        &self.frames[self.frame_head]
    }

    /// Seconds since the episode began (the lights' clock).
    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn lights(&self) -> &TrafficLights {
        &self.lights
    }

    /// Places a parked car (an obstacle) on graph lane `lane` at travel distance `d`,
    /// `lateral` metres left of its centre. For tests and scenarios.
    pub fn place_obstacle(&mut self, lane: usize, d: f64, lateral: f64) {
        let p = self.town.map.pose_along(lane, d);
        let (lx, ly) = (-p.heading.sin(), p.heading.cos());
        self.traffic.parked.push(OBox {
            cx: p.x + lateral * lx,
            cy: p.y + lateral * ly,
            yaw: p.heading,
            half_len: 0.5 * self.cfg.vehicle.length,
            half_wid: 0.5 * self.cfg.vehicle.width,
        });
    }

    /// Puts the ego on graph lane `lane` at travel distance `d` with `speed`, re-planning
    /// its route from there. For tests and scenarios.
    pub fn place_ego(&mut self, lane: usize, d: f64, speed: f64) {
        let p = self.town.map.pose_along(lane, d);
        self.ego = VehicleState::from_centre(p.x, p.y, p.heading, speed, &self.cfg.vehicle);
        self.route = Route {
            lanes: vec![lane],
            idx: 0,
            d,
            done: -d,
        };
        self.extend_route();
        self.render_frame();
        for _ in 1..self.frames.len() {
            self.render_frame();
        }
    }

    /// Removes all traffic. For tests and scenarios.
    pub fn clear_traffic(&mut self) {
        self.traffic.clear();
    }
}

impl Env for DrivingEnv {
    fn spec(&self) -> ObsSpec {
        ObsSpec {
            frames: self.cfg.bev.frames,
            size: self.cfg.bev.size,
            classes: crate::sensor::classes::NUM_CLASSES,
            vector: VECTOR,
        }
    }

    fn reset(&mut self, seed: u64) -> Observation {
        let around = self.begin(seed);
        self.observation(&around)
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let (outcome, around) = self.advance(action)?;
        Ok(outcome.with_obs(self.observation(&around)))
    }

    fn set_clock(&mut self, steps: u64) {
        self.clock = Some(steps);
    }

    fn stats(&self) -> Vec<(&'static str, f64)> {
        let (turns, all) = self.coverage.turns();
        vec![
            ("coverage/lane_share", self.coverage.share()),
            ("coverage/junction_turns", turns as f64),
            ("coverage/junction_turns_all", all as f64),
        ]
    }

    fn memory(&self) -> Vec<u8> {
        self.coverage.to_bytes()
    }

    fn restore_memory(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.coverage.restore(bytes)
    }
}

impl DrivingEnv {
    /// Starts an episode from `seed`: weather and density where the schedule redraws them,
    /// lights, traffic, the ego's place and route, the first frames.
    fn begin(&mut self, seed: u64) -> Surroundings {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let every = self.cfg.schedule_every;
        let now = self.clock.unwrap_or(self.total_steps);
        if every > 0 && now >= self.last_schedule + every {
            self.last_schedule = now;
            self.weather = Weather::ALL[self.rng.gen_range(0..Weather::ALL.len())];
            self.density = Density::ALL[self.rng.gen_range(1..Density::ALL.len())];
        }
        let map = &self.town.map;
        self.lights = TrafficLights::build(map, self.cfg.lights, &mut self.rng);
        let km: f64 = map.graph.lanes.iter().map(|l| l.length()).sum::<f64>() / 1000.0;
        let (cars, parked) = self.density.counts(km);
        let (cars, parked) = (
            self.cfg.cars.unwrap_or(cars),
            self.cfg.parked.unwrap_or(parked),
        );
        let (lane, d) = Traffic::random_place(map, &mut self.rng, &[], 0.0)
            .expect("a map with lanes has a place");
        let p = map.pose_along(lane, d);
        self.traffic
            .spawn(map, cars, parked, &[(p.x, p.y)], &mut self.rng);
        // No car may start right in front of or behind the ego.
        self.ego = VehicleState::from_centre(p.x, p.y, p.heading, 0.0, &self.cfg.vehicle);
        self.route = Route {
            lanes: vec![lane],
            idx: 0,
            d,
            done: -d,
        };
        self.extend_route();
        self.time = 0.0;
        self.steps = 0;
        self.last_action = Action::default();
        self.stood_for = 0.0;
        self.free_for = 0.0;
        self.wrong_for = 0.0;
        self.ego_reserved = None;
        self.done = false;
        self.coverage.restart();
        for _ in 0..self.frames.len() {
            self.render_frame();
        }
        self.surroundings()
    }

    /// One control period under `action`: the ego, the traffic, the frame, the ends and
    /// the rewards; the other cars as measured after it, for the observation.
    fn advance(&mut self, action: &Action) -> Result<(Outcome, Surroundings), EnvError> {
        if self.done {
            return Err(EnvError::EpisodeOver);
        }
        let a = action.clipped()?;
        let mu = self.weather.grip();
        let route_before = self.route_progress();
        let (x_before, y_before) = (self.ego.x, self.ego.y);
        let report = vehicle::step(
            &mut self.ego,
            &self.cfg.vehicle,
            a.steer,
            a.throttle,
            a.brake,
            mu,
            DT,
        );
        self.skidding = report.skidding;
        self.last_action = a;
        let (idx_before, lane_before) = (self.route.idx, self.route.lanes[self.route.idx]);
        let (lateral, heading_error, width) = self.track_route();
        // Onto the next route lane: past the end of the last, which is a stop line where
        // that lane has a light.
        let ran_red_light = self.route.idx > idx_before
            && self
                .lights
                .approach_of(lane_before)
                .is_some_and(|i| self.lights.state(i, self.time) == LightState::Red);
        if lateral.abs() > 0.5 * width + 1.0 {
            // The ego took another way: plan the route on from where it now is.
            let (cx, cy) = self.ego.centre(&self.cfg.vehicle);
            if let Some(p) = self.town.map.project(cx, cy) {
                if angle_ok(self.ego.yaw, p.waypoint.heading) {
                    self.replan_from(p.waypoint.lane_index, p.waypoint.s);
                }
            }
        }
        let (lateral, heading_error, width) = if lateral.abs() > 0.5 * width + 1.0 {
            self.track_route()
        } else {
            (lateral, heading_error, width)
        };
        let presence = self.presence();
        let town = Arc::clone(&self.town);
        self.traffic.step(
            &town.map,
            &self.lights,
            &town.rules,
            presence,
            self.time,
            mu,
            DT,
            &mut self.rng,
        );
        if let Some(r) = self.ego_reserved {
            if !self.route.lanes[self.route.idx..].contains(&r) {
                self.ego_reserved = None;
            }
        }
        self.time += DT;
        self.steps += 1;
        self.total_steps += 1;
        let (lane, d) = (self.route.lanes[self.route.idx], self.route.d);
        self.coverage.visit(&town.map, lane, d);
        self.extend_route();
        self.render_frame();

        let hit = self.collision();
        let impact = hit.map(|(speed, _)| speed);
        let around = self.surroundings();
        let (nearest, ttc) = (around.nearest, around.ttc);
        let standing = self.stands();
        // The stop line is measured standing where either clock reads it (`surroundings`).
        let blocked =
            around.gap < BLOCKED_WITHIN || around.stop.is_some_and(|d| d < BLOCKED_WITHIN);
        self.stood_for = if standing { self.stood_for + DT } else { 0.0 };
        self.free_for = if standing && !blocked {
            self.free_for + DT
        } else {
            0.0
        };
        let stall_clock = if self.cfg.stall_free_only {
            self.free_for
        } else {
            self.stood_for
        };
        match self.against_lane() {
            Some(err) if err > self.cfg.wrong_way_degrees.to_radians() => self.wrong_for += DT,
            _ => self.wrong_for = 0.0,
        }
        let end = episode_end(
            &EndSignals {
                collided: impact.is_some(),
                off_road: impact.is_none() && self.off_road(),
                wrong_way_for: self.wrong_for,
                stalled_for: stall_clock,
                steps: self.steps,
            },
            &EndLimits {
                wrong_way_seconds: self.cfg.wrong_way_seconds,
                stall_seconds: self.cfg.stall_seconds,
                episode_steps: self.cfg.episode_steps,
            },
        );
        let progress = self.route_progress() - route_before;
        let measures = Measures {
            speed: self.ego.speed,
            speed_along: self.ego.speed * heading_error.cos(),
            lateral,
            half_width: 0.5 * width,
            heading_error,
            progress,
            dt: DT,
            ttc,
            impact_speed: impact,
        };
        let rw = rewards(&self.cfg.rewards, &measures, end);
        self.done = end.is_some();
        let lane = self.route.lanes[self.route.idx];
        let gl = &self.town.map.graph.lanes[lane];
        let info = StepInfo {
            road: gl.road_id,
            lane: gl.lane,
            s: gl.s_at(self.route.d.clamp(0.0, gl.length())),
            lateral_offset: lateral,
            heading_error,
            speed: self.ego.speed,
            nearest_vehicle: nearest,
            time_to_collision: ttc,
            route_progress: self.route_progress(),
            step: self.steps,
            distance: (self.ego.x - x_before).hypot(self.ego.y - y_before),
            periods: 1,
            skidding: self.skidding,
            collision: hit.map(|(_, with)| with),
            ran_red_light,
        };
        let outcome = Outcome {
            rewards: rw,
            terminated: end.is_some_and(|e| e != EndCause::Success),
            truncated: end == Some(EndCause::Success),
            end,
            info,
        };
        Ok((outcome, around))
    }
}

fn angle_ok(a: f64, b: f64) -> bool {
    wrap_angle(a - b).abs() < std::f64::consts::FRAC_PI_2
}
