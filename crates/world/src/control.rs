//! How a policy's two numbers become the world's steer, throttle and brake.
//!
//! The first number is the steer. By default the second is the pedals: throttle when
//! positive, brake when not. With a cruise speed set it is a target speed instead,
//! (a + 1) / 2 x cruise (-1 stop, 1 the cruise speed), which a cruise control holds: a
//! proportional pull toward the target plus the drag at the current speed, turned into
//! throttle or brake by the car's own limits (`traffic::pedals_for`, as traffic drives).
//! On the pedals a car keeps speeding up under any throttle (the drag is small), so the
//! right pedal depends on the speed at every step; a target speed means the same at
//! every speed.

use crate::env::{slot, Action, DT};
use crate::sim::traffic::pedals_for;
use crate::sim::vehicle::{commanded_accel, VehicleParams};

/// Numbers in a policy's action: steer, then acceleration (pedals or target speed).
pub const ACTION_DIM: i64 = 2;

/// The cruise control's pull toward the target, (m/s^2) per (m/s): the speed error falls
/// by a fifth each 0.1 s period until the pedals saturate.
pub const CRUISE_GAIN: f64 = 2.0;

/// The second action dimension on the pedals: throttle when positive, brake when not.
pub fn to_env_action(a: &[f32]) -> Action {
    let acc = a[1] as f64;
    Action {
        steer: a[0] as f64,
        throttle: acc.max(0.0),
        brake: (-acc).max(0.0),
    }
}

/// The target speed of the action value `a` in [-1, 1] under a cruise speed of `cruise`.
pub fn target_speed(a: f64, cruise: f64) -> f64 {
    (a.clamp(-1.0, 1.0) + 1.0) / 2.0 * cruise
}

/// Throttle and brake that bring a car of `p` at `speed` toward `target`: the pull
/// CRUISE_GAIN (target - speed), plus the drag the pedals must overcome at this speed.
pub fn cruise_pedals(p: &VehicleParams, target: f64, speed: f64) -> (f64, f64) {
    pedals_for(p, CRUISE_GAIN * (target - speed), speed)
}

/// The policy's actions as the world takes them: on the pedals (`cruise` = 0) or as
/// target speeds under a cruise control (`cruise` > 0, m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Controls {
    pub cruise: f64,
    pub vehicle: VehicleParams,
}

impl Controls {
    pub fn pedals() -> Self {
        Controls {
            cruise: 0.0,
            vehicle: VehicleParams::default(),
        }
    }

    /// The world's action for the policy's `a` (steer, then pedals or target) given the
    /// observation's `vector` (its speed in m/s).
    pub fn action(&self, a: &[f32], vector: &[f32]) -> Action {
        self.action_at(a, vector[slot::SPEED] as f64)
    }

    /// `action` at a speed (m/s) given apart.
    pub fn action_at(&self, a: &[f32], speed: f64) -> Action {
        let mut out = to_env_action(a);
        if self.cruise > 0.0 {
            let target = target_speed(a[1] as f64, self.cruise);
            (out.throttle, out.brake) = cruise_pedals(&self.vehicle, target, speed);
        }
        out
    }

    /// The car's speed after each of `periods` control periods with the acceleration
    /// value `accel` held from speed `v`, by its longitudinal physics with grip ignored.
    pub fn speeds_held(&self, accel: f64, v: f64, periods: usize) -> Vec<f64> {
        let p = &self.vehicle;
        let mut v = v;
        (0..periods)
            .map(|_| {
                let a = self.action_at(&[0.0, accel as f32], v);
                v = (v + commanded_accel(p, a.throttle, a.brake, v) * DT).clamp(0.0, p.max_speed);
                v
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pedals_by_hand() {
        let a = to_env_action(&[0.25, -0.5]);
        assert_eq!((a.steer, a.throttle, a.brake), (0.25, 0.0, 0.5));
        let a = Controls::pedals().action(&[0.0, 0.75], &[12.0, 0.3, 0.0, 0.0]);
        assert_eq!((a.throttle, a.brake), (0.75, 0.0));
    }

    #[test]
    fn targets_span_stop_to_the_cruise_speed() {
        assert_eq!(target_speed(-1.0, 8.0), 0.0);
        assert_eq!(target_speed(0.0, 8.0), 4.0);
        assert_eq!(target_speed(1.0, 8.0), 8.0);
        assert_eq!(target_speed(3.0, 8.0), 8.0, "clipped as the world clips");
    }

    #[test]
    fn cruise_pedals_by_hand() {
        let p = VehicleParams::default();
        // At the target: just the drag, 0.15 + 0.0005 * 64 = 0.182 m/s^2 of 3.5.
        let (t, b) = cruise_pedals(&p, 8.0, 8.0);
        assert!((t - 0.182 / 3.5).abs() < 1e-12 && b == 0.0, "{t} {b}");
        // 1 m/s under: 2 m/s^2 more, throttle (2 + 0.182) / 3.5.
        let (t, _) = cruise_pedals(&p, 8.0, 7.0);
        assert!((t - (2.0 + 0.15 + 0.0005 * 49.0) / 3.5).abs() < 1e-12);
        // 2 m/s over: 4 - 0.182 m/s^2 of braking, of 8.
        let (t, b) = cruise_pedals(&p, 6.0, 8.0);
        assert!(
            t == 0.0 && (b - (4.0 - 0.182) / 8.0).abs() < 1e-12,
            "{t} {b}"
        );
        // Far under: full throttle, never more.
        assert_eq!(cruise_pedals(&p, 8.0, 0.0), (1.0, 0.0));
    }

    #[test]
    fn the_cruise_control_settles_on_its_target() {
        let c = Controls {
            cruise: 8.0,
            ..Controls::pedals()
        };
        // From rest toward 6 m/s (the value 0.5).
        let v = *c.speeds_held(0.5, 0.0, 100).last().unwrap();
        assert!((v - 6.0).abs() < 1e-3, "{v}");
        // A stop request brings it under 1 km/h within 2 s (6 * 0.8^20 = 0.07 m/s).
        let v = *c.speeds_held(-1.0, v, 20).last().unwrap();
        assert!(v < 0.1, "{v}");
    }

    #[test]
    fn held_speeds_by_hand() {
        let c = Controls {
            vehicle: VehicleParams {
                rolling: 0.0,
                aero: 0.0,
                ..Default::default()
            },
            ..Controls::pedals()
        };
        // Throttle 0.5: 1.75 m/s^2, 10 periods of 0.1 s from 2 m/s: 3.75 m/s.
        let v = c.speeds_held(0.5, 2.0, 10);
        assert_eq!(v.len(), 10);
        assert!(
            (v[0] - 2.175).abs() < 1e-9 && (v[9] - 3.75).abs() < 1e-9,
            "{v:?}"
        );
        // Brake 0.5: 4 m/s^2 stops a car at 2 m/s within 0.5 s and holds it at 0.
        assert_eq!(c.speeds_held(-0.5, 2.0, 10)[9], 0.0);
    }
}
