//! The kinematic bicycle model: steer, throttle and brake to motion, with grip limits.
//!
//! The reference point is the rear axle; the front wheels turn by the steer angle. Over one
//! step the speed changes with the longitudinal acceleration and the car moves along an
//! arc of curvature tan(steer) / wheelbase, integrated exactly. Grip (mu g) bounds both the
//! braking deceleration and the lateral acceleration v^2 k: asked for more, the car slides
//! on the widest arc grip allows (it understeers) and the step reports the skid.

use serde::{Deserialize, Serialize};

pub const GRAVITY: f64 = 9.81;

/// Dimensions and limits of a car.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    pub wheelbase: f64,
    /// Largest front-wheel angle, radians.
    pub max_steer: f64,
    pub length: f64,
    pub width: f64,
    /// Distance from the rear axle forward to the box centre.
    pub rear_to_centre: f64,
    /// Acceleration at full throttle, m/s^2.
    pub max_accel: f64,
    /// Deceleration at full brake on dry road, m/s^2.
    pub max_brake: f64,
    /// Drag: rolling resistance (m/s^2) plus aerodynamic term (1/m) times v^2.
    pub rolling: f64,
    pub aero: f64,
    pub max_speed: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        VehicleParams {
            wheelbase: 2.9,
            max_steer: 35f64.to_radians(),
            length: 4.6,
            width: 2.0,
            rear_to_centre: 1.45,
            max_accel: 3.5,
            max_brake: 8.0,
            rolling: 0.15,
            aero: 0.0005,
            max_speed: 30.0,
        }
    }
}

/// Where a car is: rear axle position, heading, speed and current steer angle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleState {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub speed: f64,
    pub steer: f64,
}

/// What one step did beyond moving: whether grip ran out.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepReport {
    pub skidding: bool,
    pub accel: f64,
}

/// The sine and cosine of a heading, computed once for every part of a step that needs
/// them (the traffic's steering, motion and box): sin_cos is a large share of a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heading {
    pub sin: f64,
    pub cos: f64,
}

impl Heading {
    pub fn of(yaw: f64) -> Self {
        let (sin, cos) = yaw.sin_cos();
        Heading { sin, cos }
    }
}

impl VehicleState {
    /// Centre of the car's box.
    pub fn centre(&self, p: &VehicleParams) -> (f64, f64) {
        self.centre_at(p, Heading::of(self.yaw))
    }

    /// `centre` with the heading's sine and cosine `h` (of `yaw`) already known.
    pub fn centre_at(&self, p: &VehicleParams, h: Heading) -> (f64, f64) {
        (
            self.x + p.rear_to_centre * h.cos,
            self.y + p.rear_to_centre * h.sin,
        )
    }

    /// Rear-axle state whose box centre is at (cx, cy).
    pub fn from_centre(cx: f64, cy: f64, yaw: f64, speed: f64, p: &VehicleParams) -> Self {
        VehicleState {
            x: cx - p.rear_to_centre * yaw.cos(),
            y: cy - p.rear_to_centre * yaw.sin(),
            yaw,
            speed,
            steer: 0.0,
        }
    }
}

/// Longitudinal acceleration for throttle and brake in [0, 1] at speed v, before grip.
pub fn commanded_accel(p: &VehicleParams, throttle: f64, brake: f64, v: f64) -> f64 {
    let drag = if v > 0.0 {
        p.rolling + p.aero * v * v
    } else {
        0.0
    };
    throttle * p.max_accel - brake * p.max_brake - drag
}

/// Advances the car by `dt` seconds with steer in [-1, 1] and throttle, brake in [0, 1]
/// on a road whose grip coefficient is `mu` (1 dry).
pub fn step(
    s: &mut VehicleState,
    p: &VehicleParams,
    steer: f64,
    throttle: f64,
    brake: f64,
    mu: f64,
    dt: f64,
) -> StepReport {
    step_from(s, p, Heading::of(s.yaw), steer, throttle, brake, mu, dt).0
}

/// `step` with the sine and cosine `h` of `s.yaw` already known; also returns those of
/// the new heading, exactly as `Heading::of(s.yaw)` would give them.
#[allow(clippy::too_many_arguments)]
pub fn step_from(
    s: &mut VehicleState,
    p: &VehicleParams,
    h: Heading,
    steer: f64,
    throttle: f64,
    brake: f64,
    mu: f64,
    dt: f64,
) -> (StepReport, Heading) {
    let grip = mu * GRAVITY;
    let mut accel = commanded_accel(p, throttle, brake, s.speed);
    // Braking (and traction) beyond grip: the wheels lock or spin, the car gets mu g.
    let mut skidding = false;
    if accel.abs() > grip {
        accel = accel.signum() * grip;
        skidding = true;
    }
    let v0 = s.speed;
    let mut v1 = (v0 + accel * dt).clamp(0.0, p.max_speed);
    // Time actually moving this step (a braking car may stop before dt ends).
    let moving = if accel < 0.0 && v0 + accel * dt < 0.0 {
        v1 = 0.0;
        if accel != 0.0 {
            -v0 / accel
        } else {
            dt
        }
    } else {
        dt
    };
    let distance = 0.5 * (v0 + v1) * moving;
    s.steer = steer.clamp(-1.0, 1.0) * p.max_steer;
    let mut curvature = s.steer.tan() / p.wheelbase;
    let v_mean = 0.5 * (v0 + v1);
    if v_mean > 0.0 && v_mean * v_mean * curvature.abs() > grip {
        curvature = curvature.signum() * grip / (v_mean * v_mean);
        skidding = true;
    }
    let turn = curvature * distance;
    let turned = s.yaw + turn;
    let mut after = if turn == 0.0 { h } else { Heading::of(turned) };
    if turn.abs() < 1e-9 {
        s.x += distance * h.cos;
        s.y += distance * h.sin;
    } else {
        let r = 1.0 / curvature;
        s.x += r * (after.sin - h.sin);
        s.y += r * (h.cos - after.cos);
    }
    s.yaw = crate::map::geometry::wrap_angle(turned);
    if s.yaw != turned {
        after = Heading::of(s.yaw);
    }
    s.speed = v1;
    (StepReport { skidding, accel }, after)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    #[test]
    fn step_from_hands_on_the_new_headings_sine_and_cosine_exactly() {
        // Straight, turning either way, across the wrap at +-pi, braking to a stop, and
        // turns too small to count as arcs: the state is `step`'s and the heading returned
        // is bit for bit the sine and cosine of the new yaw.
        let p = VehicleParams::default();
        let yaws = [0.0, 0.7, -2.0, PI - 1e-3, -PI + 1e-3, PI];
        let steers = [0.0, 1e-12, -0.3, 0.3, 1.0, -1.0];
        for yaw in yaws {
            for steer in steers {
                for (speed, throttle, brake) in [(0.0, 1.0, 0.0), (12.0, 0.2, 0.0), (3.0, 0.0, 1.0)]
                {
                    let start = VehicleState {
                        x: 3.0,
                        y: -1.0,
                        yaw,
                        speed,
                        steer: 0.0,
                    };
                    let (mut a, mut b) = (start, start);
                    let report = step(&mut a, &p, steer, throttle, brake, 1.0, 0.5);
                    let (report_from, h) = step_from(
                        &mut b,
                        &p,
                        Heading::of(yaw),
                        steer,
                        throttle,
                        brake,
                        1.0,
                        0.5,
                    );
                    assert_eq!((a, report), (b, report_from), "{start:?} steer {steer}");
                    assert_eq!(h, Heading::of(b.yaw), "{start:?} steer {steer}");
                    assert_eq!(b.centre_at(&p, h), b.centre(&p));
                }
            }
        }
    }

    #[test]
    fn straight_constant_speed() {
        let p = VehicleParams {
            rolling: 0.0,
            aero: 0.0,
            ..Default::default()
        };
        let mut s = VehicleState {
            speed: 10.0,
            ..Default::default()
        };
        step(&mut s, &p, 0.0, 0.0, 0.0, 1.0, 0.1);
        close(s.x, 1.0, 1e-12);
        close(s.y, 0.0, 1e-12);
        close(s.speed, 10.0, 1e-12);
    }

    #[test]
    fn full_throttle_from_rest() {
        // a = 3.5 - 0 drag at v=0 (no drag when standing): v = 0.35, d = 0.0175 m.
        let p = VehicleParams::default();
        let mut s = VehicleState::default();
        step(&mut s, &p, 0.0, 1.0, 0.0, 1.0, 0.1);
        close(s.speed, 0.35, 1e-12);
        close(s.x, 0.0175, 1e-12);
    }

    #[test]
    fn steady_turn_follows_the_bicycle_circle() {
        // Steer half (17.5 deg) at 5 m/s: radius L / tan(17.5 deg) = 2.9 / 0.31530 = 9.1975 m.
        let p = VehicleParams {
            rolling: 0.0,
            aero: 0.0,
            ..Default::default()
        };
        let mut s = VehicleState {
            speed: 5.0,
            ..Default::default()
        };
        let r = p.wheelbase / (0.5 * p.max_steer).tan();
        close(r, 9.1975, 1e-3);
        // One step: arc of length 0.5 m, turn 0.5 / r rad.
        step(&mut s, &p, 0.5, 0.0, 0.0, 1.0, 0.1);
        let th = 0.5 / r;
        close(s.yaw, th, 1e-12);
        close(s.x, r * th.sin(), 1e-12);
        close(s.y, r * (1.0 - th.cos()), 1e-12);
        // A full lap returns to the start.
        let mut s = VehicleState {
            speed: 5.0,
            ..Default::default()
        };
        let steps = (2.0 * PI * r / 0.5).round() as usize;
        for _ in 0..steps {
            step(&mut s, &p, 0.5, 0.0, 0.0, 1.0, 0.1);
        }
        assert!(s.x.hypot(s.y) < 0.5, "lap ends at {:?}", (s.x, s.y));
    }

    #[test]
    fn braking_stops_within_the_step() {
        // From 0.4 m/s full brake (8 m/s^2 + drag) stops after ~0.05 s, ~1 cm.
        let p = VehicleParams {
            rolling: 0.0,
            aero: 0.0,
            ..Default::default()
        };
        let mut s = VehicleState {
            speed: 0.4,
            ..Default::default()
        };
        step(&mut s, &p, 0.0, 0.0, 1.0, 1.0, 0.1);
        assert_eq!(s.speed, 0.0);
        close(s.x, 0.5 * 0.4 * 0.05, 1e-12);
    }

    #[test]
    fn grip_limits_braking_and_cornering() {
        let p = VehicleParams {
            rolling: 0.0,
            aero: 0.0,
            ..Default::default()
        };
        // Wet road mu 0.5: braking capped at 4.905 m/s^2.
        let mut s = VehicleState {
            speed: 10.0,
            ..Default::default()
        };
        let r = step(&mut s, &p, 0.0, 0.0, 1.0, 0.5, 0.1);
        assert!(r.skidding);
        close(s.speed, 10.0 - 0.4905, 1e-12);
        // Full lock at 15 m/s wants v^2 k = 225 * 0.2415 = 54 m/s^2: the car slides on
        // k = mu g / v^2 instead.
        let mut s = VehicleState {
            speed: 15.0,
            ..Default::default()
        };
        let r = step(&mut s, &p, 1.0, 0.0, 0.0, 1.0, 0.1);
        assert!(r.skidding);
        close(s.yaw, GRAVITY / 225.0 * 1.5, 1e-12);
    }

    #[test]
    fn drag_slows_a_coasting_car() {
        let p = VehicleParams::default();
        let mut s = VehicleState {
            speed: 20.0,
            ..Default::default()
        };
        step(&mut s, &p, 0.0, 0.0, 0.0, 1.0, 0.1);
        close(s.speed, 20.0 - 0.1 * (0.15 + 0.0005 * 400.0), 1e-12);
    }
}
