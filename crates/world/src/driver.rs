//! The rule-based driver: follows the planned route by pure pursuit, keeps its distance
//! with the IDM, slows for curves, stops for red lights and yields inside junctions, as
//! the traffic does. It shows that the tasks can be solved and gives a reference row.

use rand::Rng;

use crate::env::{Action, DrivingEnv};
use crate::sim::idm::{idm_accel, IdmParams};
use crate::sim::traffic::{pedals_for, point_along, pure_pursuit, EGO};

/// The speed benches' other action: straight ahead at a third of the throttle.
pub const CRUISE: Action = Action {
    steer: 0.0,
    throttle: 0.3,
    brake: 0.0,
};

impl DrivingEnv {
    /// The action of the driver that `indrive sim bench`, the world's benches and its
    /// profiling example step with: the rule-based driver's where `autopilot` (half the
    /// steps, so that episodes last), else `CRUISE`.
    pub fn bench_action(&mut self, autopilot: bool) -> Action {
        if autopilot {
            self.autopilot()
        } else {
            CRUISE
        }
    }

    /// The rule-based driver's action for the present state.
    pub fn autopilot(&mut self) -> Action {
        let route: Vec<usize> = self.route_ahead().to_vec();
        let d = self.route_d();
        let v = self.ego.speed;
        let half = 0.5 * self.cfg.vehicle.length;
        let town = std::sync::Arc::clone(&self.town);
        let map = &town.map;
        let idm_base = self.cfg.traffic.idm;
        // Drive a little under the lane-following target, and slower into curves.
        let cap = town
            .rules
            .speed_cap(map, &route, d, 0.8 * idm_base.decel, 40.0);
        let desired = (0.9 * self.cfg.rewards.target_speed).min(cap);
        let mut lead = self.traffic.leader(map, &route, d, half, EGO);
        let mut reserved = self.ego_reserved;
        if let Some(stop) = self.traffic.junction_stop(
            map,
            &self.lights,
            &town.rules,
            &route,
            d,
            v,
            half,
            EGO,
            self.time,
            &mut reserved,
        ) {
            if lead.is_none_or(|l| stop.0 < l.0) {
                lead = Some(stop);
            }
        }
        self.ego_reserved = reserved;
        let idm = IdmParams {
            desired_speed: desired,
            ..idm_base
        };
        let a = idm_accel(&idm, v, lead);
        let (throttle, brake) = pedals_for(&self.cfg.vehicle, a, v);
        Action {
            steer: self.route_steer(),
            throttle,
            brake,
        }
    }

    /// The driver's steer: pure pursuit from the rear axle onto the route a speed's
    /// lookahead on (3 m + 0.4 s x the speed, the traffic's).
    pub fn route_steer(&self) -> f64 {
        let p = &self.cfg.traffic;
        let look = p.lookahead_min + p.lookahead_gain * self.ego.speed;
        let along = self.route_d() - self.cfg.vehicle.rear_to_centre + look;
        let (tx, ty, _) = point_along(&self.town.map, self.route_ahead(), along);
        pure_pursuit(&self.ego, &self.cfg.vehicle, tx, ty)
    }
}

/// A driver that presses pedals and turns the wheel at random: steer uniform in [-1, 1],
/// throttle uniform in [0, 1], and the brake, one step in five, uniform in [0, 1].
pub fn random_action(rng: &mut impl Rng) -> Action {
    let brake = if rng.gen_bool(0.2) {
        rng.gen_range(0.0..1.0)
    } else {
        0.0
    };
    Action {
        steer: rng.gen_range(-1.0..1.0),
        throttle: rng.gen_range(0.0..1.0),
        brake,
    }
}
