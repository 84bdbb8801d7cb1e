//! How the policy's two numbers become the world's steer, throttle and brake.
//!
//! By default the second number is the pedals: throttle when positive, brake when not.
//! With `env.cruise_speed` set it is a target speed instead, (a + 1) / 2 x cruise_speed
//! (-1 stop, 1 the cruise speed), which a cruise control holds: a proportional pull
//! toward the target plus the drag at the current speed, turned into throttle or brake by
//! the car's own limits. On the pedals a car keeps speeding up under any throttle (the
//! drag is small), so the right pedal depends on the speed at every step and a step's
//! choice moves the return by little; a target speed means the same at every speed.
//!
//! With `env.steer_rate` set the first number is a change of steer instead: the new steer
//! is the last one (the observation reports it) plus a x steer_rate, within
//! +-`env.steer_limit`. The steer then stays where the policy left it, so one decision
//! moves the car for every period after it rather than for one, and steering that
//! swings from side to side at every step cannot be had at all.

use indrive_world::env::Action;
use indrive_world::sim::vehicle::{commanded_accel, VehicleParams};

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
    let drag = -commanded_accel(p, 0.0, 0.0, speed);
    let want = CRUISE_GAIN * (target - speed) + drag;
    if want >= 0.0 {
        ((want / p.max_accel).min(1.0), 0.0)
    } else {
        (0.0, (-want / p.max_brake).min(1.0))
    }
}

/// The policy's actions as the world takes them: on the pedals (`cruise` = 0) or as
/// target speeds under a cruise control (`cruise` > 0, m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Controls {
    pub cruise: f64,
    /// 0: the first number is the steer itself; above 0: the largest change of steer
    /// one decision makes.
    pub steer_rate: f64,
    /// The largest steer a change can reach (with `steer_rate` > 0).
    pub steer_limit: f64,
    pub vehicle: VehicleParams,
}

impl Controls {
    pub fn pedals() -> Self {
        Controls {
            cruise: 0.0,
            steer_rate: 0.0,
            steer_limit: 1.0,
            vehicle: VehicleParams::default(),
        }
    }

    /// The world's action for the policy's `a` (steer or its change, then pedals or
    /// target) given the observation's `vector` (speed in m/s, the last steer, ...).
    pub fn action(&self, a: &[f32], vector: &[f32]) -> Action {
        use indrive_world::env::slot;
        self.action_at(a, vector[slot::SPEED] as f64, vector[slot::STEER] as f64)
    }

    /// `action` at a speed (m/s) and last steer given apart.
    pub fn action_at(&self, a: &[f32], speed: f64, last_steer: f64) -> Action {
        let mut out = to_env_action(a);
        if self.steer_rate > 0.0 {
            out.steer = steer_after(a[0] as f64, last_steer, self.steer_rate, self.steer_limit);
        }
        if self.cruise > 0.0 {
            let target = target_speed(a[1] as f64, self.cruise);
            (out.throttle, out.brake) = cruise_pedals(&self.vehicle, target, speed);
        }
        out
    }

    /// The policy's first number that gives the world's `steer` from the `last` one:
    /// the steer itself, or under `steer_rate` the change toward it (the inverse of
    /// `action_at`'s, where one decision reaches it).
    pub fn steer_action(&self, steer: f64, last: f64) -> f32 {
        let steer = steer.clamp(-self.steer_limit, self.steer_limit);
        let a = if self.steer_rate > 0.0 {
            (steer - last) / self.steer_rate
        } else {
            steer
        };
        a.clamp(-1.0, 1.0) as f32
    }
}

/// The steer after a change `a` in [-1, 1] of at most `rate` from `last`, within +-`limit`.
pub fn steer_after(a: f64, last: f64, rate: f64, limit: f64) -> f64 {
    (last + a.clamp(-1.0, 1.0) * rate).clamp(-limit, limit)
}

#[cfg(test)]
mod tests {
    use super::*;
    use indrive_world::env::DT;

    #[test]
    fn the_steer_action_gives_the_steer_asked_for() {
        let c = Controls::pedals();
        assert_eq!(c.steer_action(-0.57, 0.3), -0.57);
        assert_eq!(c.steer_action(1.4, 0.0), 1.0);
        // As a change of at most 0.2 per decision: from straight, all of it toward -0.57;
        // from -0.5, the rest of the way, (-0.57 + 0.5) / 0.2 = -0.35.
        let rate = Controls {
            steer_rate: 0.2,
            steer_limit: 0.8,
            ..c
        };
        assert_eq!(rate.steer_action(-0.57, 0.0), -1.0);
        let a = rate.steer_action(-0.57, -0.5);
        assert!((a + 0.35).abs() < 1e-6, "{a}");
        assert!((rate.action_at(&[a, 0.0], 0.0, -0.5).steer + 0.57).abs() < 1e-6);
        // Within the limit: 0.9 is asked, 0.8 reached.
        let a = rate.steer_action(0.9, 0.7);
        assert!((rate.action_at(&[a, 0.0], 0.0, 0.7).steer - 0.8).abs() < 1e-6);
    }

    #[test]
    fn the_route_steer_drives_the_towns_bends_at_the_drive_offs_speeds() {
        use indrive_world::env::{DrivingEnv, Env, Town, WorldConfig};
        use indrive_world::task::EndCause;
        // The drive-offs' steer (`train.driveoff_steer`) must follow the lane wherever the
        // car drives off: from a standstill, held at the targets a drive-off draws (3 to 6
        // m/s), through both towns' 8 m right-hand and 12 m left-hand arcs and their
        // junctions, alone on the road.
        let c = Controls {
            cruise: 6.0,
            ..Controls::pedals()
        };
        for name in ["town-seen", "town-unseen"] {
            let map = indrive_world::map::towns::builtin(name).unwrap().unwrap();
            let cfg = WorldConfig {
                cars: Some(0),
                parked: Some(0),
                ..WorldConfig::default()
            };
            let mut env = DrivingEnv::new(Town::new(map, cfg.bev.res), cfg).unwrap();
            for (seed, target) in [(0, 0.0f32), (1, 1.0), (2, 0.5), (3, 1.0)] {
                let mut obs = env.reset(seed);
                let mut metres = 0.0;
                loop {
                    let steer = c.steer_action(Env::route_steer(&env).unwrap(), 0.0);
                    let step = env.step(&c.action(&[steer, target], &obs.vector)).unwrap();
                    metres += step.info.distance;
                    if let Some(end) = step.end {
                        assert_eq!(
                            end,
                            EndCause::Success,
                            "{name} seed {seed} at {metres:.0} m"
                        );
                        break;
                    }
                    obs = step.obs;
                }
                // 1000 periods of 0.1 s at 3 m/s or more.
                assert!(metres > 250.0, "{name} seed {seed}: {metres:.0} m");
            }
        }
    }

    #[test]
    fn pedals_by_hand() {
        let a = to_env_action(&[0.25, -0.5]);
        assert_eq!((a.steer, a.throttle, a.brake), (0.25, 0.0, 0.5));
        let a = Controls::pedals().action(&[0.0, 0.75], &[12.0, 0.3, 0.0, 0.0]);
        assert_eq!((a.throttle, a.brake), (0.75, 0.0));
    }

    #[test]
    fn a_steer_change_moves_from_the_last_steer_within_the_limit() {
        let c = Controls {
            steer_rate: 0.15,
            steer_limit: 0.7,
            ..Controls::pedals()
        };
        let steer = |a: f32, last: f32| c.action(&[a, 0.5], &[5.0, last, 0.0, 0.0]).steer;
        assert!((steer(1.0, 0.2) - 0.35).abs() < 1e-6);
        assert!((steer(-0.5, 0.2) - 0.125).abs() < 1e-6);
        assert!(
            (steer(0.0, -0.3) + 0.3).abs() < 1e-6,
            "no change holds the steer"
        );
        assert_eq!(steer(1.0, 0.65), 0.7, "never beyond the limit");
        assert_eq!(steer(-3.0, -0.6), -0.7, "a change beyond 1 counts as 1");
        // The pedals are untouched by it; without a rate the number is the steer.
        assert_eq!(c.action(&[1.0, 0.5], &[5.0, 0.2, 0.0, 0.0]).throttle, 0.5);
        let p = Controls::pedals().action(&[0.25, 0.0], &[5.0, 0.6, 0.0, 0.0]);
        assert_eq!(p.steer, 0.25);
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
        // The car's own longitudinal physics under the controller, from rest.
        let p = VehicleParams::default();
        let c = Controls {
            cruise: 8.0,
            ..Controls::pedals()
        };
        let mut v = 0.0;
        for _ in 0..100 {
            let a = c.action(&[0.0, 0.5], &[v as f32, 0.0, 0.0, 0.0]); // target 6 m/s
            v = (v + commanded_accel(&p, a.throttle, a.brake, v) * DT).max(0.0);
        }
        assert!((v - 6.0).abs() < 1e-3, "{v}");
        // A stop request brings it under 1 km/h within 2 s (6 * 0.8^20 = 0.07 m/s).
        for _ in 0..20 {
            let a = c.action(&[0.0, -1.0], &[v as f32, 0.0, 0.0, 0.0]);
            v = (v + commanded_accel(&p, a.throttle, a.brake, v) * DT).max(0.0);
        }
        assert!(v < 0.1, "{v}");
    }
}
