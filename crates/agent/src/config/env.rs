//! `[env]`: the world the agent meets (`[env.world]`, the world's own `WorldConfig`) and
//! how it meets it: the action repeat, the cruise control, and the sooner stalls of
//! training worlds.

use indrive_world::env::WorldConfig;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// The world itself, whole (`indrive_world::env::WorldConfig`, `[env.world]`): the
    /// view (`bev`: pixels, metres per pixel, frames, the route's width), traffic,
    /// weather, the episode's budget and stall, the vector's driving state and standing
    /// clock, the rewards (`rewards.infraction_penalty` among them). Evaluation worlds
    /// are this world; training worlds differ only by the two settings below.
    pub world: WorldConfig,
    /// Training episodes end as a stall after this long instead of `world.stall_seconds`
    /// (0: that); evaluations keep it, so success rates stay comparable. Standing on a
    /// clear road is a stall in the making, but 60 s of it lie far beyond what a discount
    /// of 0.98 per decision sees (0.98^300 = 0.002), so the return of standing is that of
    /// no reward at all; ended sooner in training, standing shows its cost within the
    /// horizon. A red light holds a car about 20 s at most.
    pub train_stall_seconds: f64,
    /// Training worlds count only standing free towards `train_stall_seconds`: no car
    /// within 10 m ahead and no red or yellow light's stop line within 10 m
    /// (`WorldConfig::stall_free_only`), so that a short training stall charges standing
    /// on a clear road and not waiting in a queue. Evaluations count all standing.
    pub train_stall_free_only: bool,
    /// Control periods (0.1 s each) one decision of the agent is held for, rewards summed.
    /// Episodes, stalls and the step budget stay counted in the world's own periods; the
    /// training loop's steps are decisions.
    pub action_repeat: u32,
    /// 0: the action's second number is the pedals (throttle above 0, brake below). A
    /// speed in m/s: it is a target speed, (a + 1) / 2 times this, which a cruise control
    /// holds (`indrive_world::control`).
    pub cruise_speed: f64,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            world: WorldConfig::default(),
            train_stall_seconds: 0.0,
            train_stall_free_only: false,
            action_repeat: 1,
            cruise_speed: 0.0,
        }
    }
}

impl EnvConfig {
    pub(super) fn check(&self) -> Result<(), String> {
        let size = self.world.bev.size;
        if !(16..=256).contains(&size) || !size.is_power_of_two() {
            return Err(format!(
                "env.world.bev.size must be a power of two from 16 to 256 (the encoder halves it down to 4), got {size}"
            ));
        }
        self.world.check().map_err(|e| format!("env.world: {e}"))?;
        if self.action_repeat == 0 {
            return Err("env.action_repeat must be at least 1".into());
        }
        super::within(
            "env.cruise_speed",
            self.cruise_speed,
            0.0..=30.0,
            "a speed from 0 (off) to 30 m/s",
        )?;
        super::within(
            "env.world.rewards.infraction_penalty",
            self.world.rewards.infraction_penalty,
            0.0..=f64::INFINITY,
            "a penalty (0 or more)",
        )?;
        let stall = self.train_stall_seconds;
        if !(stall.is_finite() && stall >= 0.0) {
            return Err(format!(
                "env.train_stall_seconds must be 0 (env.world.stall_seconds) or a time in seconds, got {stall}"
            ));
        }
        super::within(
            "env.world.bev.route_width",
            self.world.bev.route_width,
            0.0..=f64::INFINITY,
            "a width in metres (0 or more)",
        )
    }
}
