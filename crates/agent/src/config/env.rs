//! `[env]`: the world as the agent sees and drives it: the view, the episode's budget and
//! stalls, the action repeat, the cruise control, the vector's driving state, the
//! infraction penalty.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Side of the bird's-eye view in pixels (32 m across at any size) and frames stacked.
    pub image: usize,
    pub frames: usize,
    pub density: String,
    pub episode_steps: u64,
    /// Every this many env steps the next episode redraws weather and traffic (0: never).
    pub schedule_every: u64,
    /// An episode ends as a stall after this long under 1 km/h (the paper: 60 s). Short
    /// episodes need a shorter one, or a car that never moves would count as a success.
    pub stall_seconds: f64,
    /// Training episodes end as a stall after this long instead (0: `stall_seconds`);
    /// evaluations keep `stall_seconds`, so success rates stay comparable. Standing on a
    /// clear road is a stall in the making, but 60 s of it lie far beyond what the
    /// discount of 0.98 per decision sees (0.98^300 = 0.002), so the return of standing
    /// was that of no reward at all. Ended sooner in training, standing shows its cost within the horizon; a red light
    /// holds a car about 20 s at most (12 s green, 3 yellow, 2 all red per phase).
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
    /// Width of the planned route in the view, metres (0.75: a line, as CarDreamer draws
    /// it; lanes are 4 m wide).
    pub route_width: f64,
    /// 0: the action's second number is the pedals (throttle above 0, brake below). A
    /// speed in m/s: it is a target speed, (a + 1) / 2 times this, which a cruise control
    /// holds (`control.rs`).
    pub cruise_speed: f64,
    /// The observation's vector carries the world's driving state after the car's own
    /// speed and controls: lateral offset and heading error against the route, the
    /// route's bearing 8 m on, the gap to the car ahead and the speed of closing on it
    /// (`indrive_world::env::VECTOR`). False: zeros there, the view alone shows them.
    pub driving_state: bool,
    /// With the driving state, the seconds the car has stood free (no car within 10 m
    /// ahead, no red or yellow light's stop line within it) in the vector's last place
    /// (`WorldConfig::standing_clock`), alike in training and evaluation worlds; false: 0
    /// there. A stall ends an episode a fixed time into standing: with the clock seen, the
    /// world model can foresee it and its charge reaches the standing before it.
    pub standing_clock: bool,
    /// Subtracted from every task's reward at an infraction's end (a collision, leaving
    /// the road, driving the wrong way; `indrive_world::task::RewardParams`, 10 there).
    /// Success rates do not
    /// depend on it, returns do.
    pub infraction_penalty: f64,
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            image: 64,
            frames: 1,
            density: "moderate".into(),
            episode_steps: 1000,
            schedule_every: 0,
            stall_seconds: 60.0,
            train_stall_seconds: 0.0,
            train_stall_free_only: false,
            action_repeat: 1,
            route_width: 0.75,
            cruise_speed: 0.0,
            driving_state: true,
            standing_clock: false,
            infraction_penalty: indrive_world::task::RewardParams::default().infraction_penalty,
        }
    }
}

impl EnvConfig {
    pub(super) fn check(&self) -> Result<(), String> {
        let img = self.image;
        if !(16..=256).contains(&img) || !img.is_power_of_two() {
            return Err(format!(
                "env.image must be a power of two from 16 to 256, got {img}"
            ));
        }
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
            "env.infraction_penalty",
            self.infraction_penalty,
            0.0..=f64::INFINITY,
            "a penalty (0 or more)",
        )?;
        let stall = self.train_stall_seconds;
        if !(stall.is_finite() && stall >= 0.0) {
            return Err(format!(
                "env.train_stall_seconds must be 0 (env.stall_seconds) or a time in seconds, got {stall}"
            ));
        }
        super::within(
            "env.route_width",
            self.route_width,
            0.0..=f64::INFINITY,
            "a width in metres (0 or more)",
        )
    }
}
