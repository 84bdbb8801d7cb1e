//! The Intelligent Driver Model (Treiber, Hennecke, Helbing 2000): car following.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdmParams {
    /// Desired speed v0, m/s.
    pub desired_speed: f64,
    /// Safe time headway T, s.
    pub time_headway: f64,
    /// Jam distance s0, m.
    pub min_gap: f64,
    /// Maximum acceleration a, m/s^2.
    pub accel: f64,
    /// Comfortable deceleration b, m/s^2.
    pub decel: f64,
    pub delta: f64,
}

impl Default for IdmParams {
    fn default() -> Self {
        IdmParams {
            desired_speed: 8.0,
            time_headway: 1.5,
            min_gap: 2.5,
            accel: 1.5,
            decel: 3.0,
            delta: 4.0,
        }
    }
}

/// IDM acceleration at speed `v`; `leader` is (bumper-to-bumper gap, leader speed).
pub fn idm_accel(p: &IdmParams, v: f64, leader: Option<(f64, f64)>) -> f64 {
    let ratio = v / p.desired_speed.max(0.1);
    // An integer exponent (the usual 4) by multiplication: `powf` is the costlier libm call.
    let free = 1.0
        - if p.delta.fract() == 0.0 && p.delta.abs() <= 16.0 {
            ratio.powi(p.delta as i32)
        } else {
            ratio.powf(p.delta)
        };
    match leader {
        None => p.accel * free,
        Some((gap, vl)) => {
            let dv = v - vl;
            let s_star = p.min_gap
                + (v * p.time_headway + v * dv / (2.0 * (p.accel * p.decel).sqrt())).max(0.0);
            let gap = gap.max(0.01);
            p.accel * (free - (s_star / gap).powi(2))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_road_hand_computed() {
        let p = IdmParams::default();
        // v = 4, v0 = 8: a (1 - 0.5^4) = 1.5 * 0.9375
        assert!((idm_accel(&p, 4.0, None) - 1.40625).abs() < 1e-12);
        assert!(idm_accel(&p, 8.0, None).abs() < 1e-12);
    }

    #[test]
    fn following_hand_computed() {
        let p = IdmParams::default();
        // v = 6, leader at 20 m going 4: dv = 2, s* = 2.5 + 6*1.5 + 6*2/(2 sqrt(4.5)) = 2.5 + 9 + 2.8284
        let s_star: f64 = 2.5 + 9.0 + 12.0 / (2.0 * 4.5f64.sqrt());
        let want = 1.5 * (1.0 - (6.0f64 / 8.0).powi(4) - (s_star / 20.0).powi(2));
        assert!((idm_accel(&p, 6.0, Some((20.0, 4.0))) - want).abs() < 1e-12);
    }

    #[test]
    fn stands_behind_a_stopped_leader_at_the_jam_gap() {
        let p = IdmParams::default();
        // At v = 0 and gap = s0 the interaction term is exactly 1: a = a (1 - 0 - 1) = 0.
        assert!(idm_accel(&p, 0.0, Some((p.min_gap, 0.0))).abs() < 1e-12);
        assert!(idm_accel(&p, 5.0, Some((3.0, 0.0))) < -p.decel);
    }
}
