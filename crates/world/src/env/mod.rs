//! The environment interface, `Env`, and the driving world behind it, `DrivingEnv`;
//! `VecEnv` steps many worlds in parallel threads, each with its own seed.
//!
//! This module is all the learner uses of the world: observations, actions, rewards of
//! every task, ends and their causes, and an info record. `driving.rs` holds the world,
//! `vectorised.rs` the worlds side by side.

mod driving;
mod vectorised;

pub use driving::{Density, DrivingEnv, Town, WorldConfig, BLOCKED_WITHIN};
pub use vectorised::{Autoreset, Slot, VecEnv, Vectored};

use serde::{Deserialize, Serialize};

use crate::task::{EndCause, TaskRewards};

/// Control period, seconds (CARLA's synchronous mode at fixed_delta_seconds 0.1).
pub const DT: f64 = 0.1;

/// Steer in [-1, 1], throttle and brake in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Action {
    pub steer: f64,
    pub throttle: f64,
    pub brake: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("action {0} is NaN")]
    NanAction(&'static str),
    #[error("step called on an episode that has ended; call reset")]
    EpisodeOver,
    #[error("{0}")]
    Config(String),
}

impl Action {
    /// The action with each value clipped to its range; NaN is an error.
    pub fn clipped(&self) -> Result<Action, EnvError> {
        for (name, v) in [
            ("steer", self.steer),
            ("throttle", self.throttle),
            ("brake", self.brake),
        ] {
            if v.is_nan() {
                return Err(EnvError::NanAction(name));
            }
        }
        Ok(Action {
            steer: self.steer.clamp(-1.0, 1.0),
            throttle: self.throttle.clamp(0.0, 1.0),
            brake: self.brake.clamp(0.0, 1.0),
        })
    }
}

/// Values in the observation's vector: the car's own four (speed in m/s, last steer,
/// throttle, brake), then the driving state the world measures, as the design note's
/// "whatever low-dim state the sim offers" and as gym-carla's state vector gives it:
/// lateral offset from the route's lane centre (m, positive left), heading error against
/// it (rad), the bearing of the route `BEARING_AHEAD` metres on (rad, positive left), the
/// gap to the car ahead in the ego's path (m, `GAP_RANGE` when none is nearer), the
/// speed the ego closes on it at (m/s, 0 when none) and, where
/// `WorldConfig::standing_clock` asks for it (0 otherwise), the seconds the ego has stood
/// free (`DrivingEnv::stood_free`). A policy that sees only the view must read a
/// curve's sharpness, a stopped car's distance and a light's colour off a few pixels;
/// these say it in numbers (`WorldConfig::driving_state` = false gives zeros in their
/// place).
pub const VECTOR: usize = 10;
/// Where the vector's driving state begins.
pub const VECTOR_STATE: usize = 4;

/// Where each value sits in the observation's vector (see `VECTOR`), so that readers of
/// it (the cruise control, the probe, tests) name what they read.
pub mod slot {
    pub const SPEED: usize = 0;
    pub const STEER: usize = 1;
    pub const THROTTLE: usize = 2;
    pub const BRAKE: usize = 3;
    pub const LATERAL: usize = super::VECTOR_STATE;
    pub const HEADING_ERROR: usize = super::VECTOR_STATE + 1;
    pub const BEARING: usize = super::VECTOR_STATE + 2;
    pub const GAP: usize = super::VECTOR_STATE + 3;
    pub const CLOSING: usize = super::VECTOR_STATE + 4;
    pub const STOOD_FREE: usize = super::VECTOR_STATE + 5;
    /// Each slot's name, in order (for bindings and reports).
    pub const NAMES: [&str; super::VECTOR] = [
        "speed",
        "steer",
        "throttle",
        "brake",
        "lateral_offset",
        "heading_error",
        "route_bearing",
        "gap_ahead",
        "closing_speed",
        "stood_free",
    ];
    const _: () = assert!(STOOD_FREE + 1 == super::VECTOR && BRAKE + 1 == super::VECTOR_STATE);
}
/// How far the vector's gap to the car ahead reaches, and the stop line's distance that
/// the stall's clock reads, metres.
pub const GAP_RANGE: f64 = 30.0;
/// How far along the route the vector's bearing looks, metres (about a car's stopping
/// distance at the cruise speeds, and half a right turn's arc).
pub const BEARING_AHEAD: f64 = 8.0;

/// A vector with `head` first and zeros after it: for worlds that measure less (toys,
/// tests).
pub fn padded_vector(head: &[f32]) -> [f32; VECTOR] {
    let mut v = [0.0; VECTOR];
    v[..head.len()].copy_from_slice(head);
    v
}

/// What the agent gets each step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Class ids, `frames` x `size` x `size`, oldest frame first.
    pub bev: Vec<u8>,
    /// See `VECTOR`.
    pub vector: [f32; VECTOR],
}

/// Shapes of the observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObsSpec {
    pub frames: usize,
    pub size: usize,
    pub classes: usize,
    pub vector: usize,
}

/// Everything the tasks need, measured after the step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StepInfo {
    pub road: i64,
    pub lane: i32,
    pub s: f64,
    /// Signed offset from the route's lane centre, positive left.
    pub lateral_offset: f64,
    /// Ego heading minus the lane's, radians.
    pub heading_error: f64,
    pub speed: f64,
    /// Distance between the ego's centre and the nearest other car's.
    pub nearest_vehicle: f64,
    /// Seconds until the ego reaches the car ahead in its path at the present speeds.
    pub time_to_collision: f64,
    /// Metres of the planned route covered since the episode began.
    pub route_progress: f64,
    /// Control periods since the episode began.
    pub step: u64,
    /// Metres the ego's centre moved in this step (summed over the periods an action
    /// repeat runs), so that distances read off the steps do not depend on the repeat.
    pub distance: f64,
    /// Control periods of DT this step covered: 1 here, k under an action repeat of k
    /// (fewer when the episode ended before the k-th).
    pub periods: u32,
    pub skidding: bool,
    /// What the ego hit, when the step ended in a collision.
    pub collision: Option<Collider>,
    /// The ego's centre crossed a stop line this step while its light was red (CARLA's
    /// leaderboard counts this as an infraction; here it ends no episode, as in the paper).
    pub ran_red_light: bool,
}

/// What a collision was with, seen from the ego: a parked car, or a moving car whose
/// centre lay ahead (the ego ran into it), behind (it ran into the ego) or to a side
/// (within 45 degrees of the ego's lateral axis). An evaluation counts them, so that
/// whether an agent fails by tailgating, by cutting across junctions or by grazing the
/// parked cars can be read off its figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Collider {
    Parked,
    Ahead,
    Behind,
    Beside,
}

impl Collider {
    pub fn name(self) -> &'static str {
        match self {
            Collider::Parked => "parked car",
            Collider::Ahead => "car ahead",
            Collider::Behind => "car behind",
            Collider::Beside => "car beside",
        }
    }
    /// A moving car whose centre is at (dx, dy) from the ego's, the ego heading `yaw`.
    pub fn moving_at(dx: f64, dy: f64, yaw: f64) -> Collider {
        let (s, c) = yaw.sin_cos();
        let (along, across) = (dx * c + dy * s, -dx * s + dy * c);
        if along.abs() < across.abs() {
            Collider::Beside
        } else if along > 0.0 {
            Collider::Ahead
        } else {
            Collider::Behind
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub obs: Observation,
    pub rewards: TaskRewards,
    /// The episode ended by an event (a collision, leaving the road, ...).
    pub terminated: bool,
    /// The episode ended because its step budget ran out.
    pub truncated: bool,
    pub end: Option<EndCause>,
    pub info: StepInfo,
}

/// A step's outcome apart from its observation, which `DrivingEnv::step_into` writes into
/// the caller's buffers.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub rewards: TaskRewards,
    pub terminated: bool,
    pub truncated: bool,
    pub end: Option<EndCause>,
    pub info: StepInfo,
}

impl Outcome {
    pub fn with_obs(self, obs: Observation) -> Step {
        Step {
            obs,
            rewards: self.rewards,
            terminated: self.terminated,
            truncated: self.truncated,
            end: self.end,
            info: self.info,
        }
    }
}

/// The environment interface. A CARLA bridge later implements the same trait.
pub trait Env {
    fn spec(&self) -> ObsSpec;
    fn reset(&mut self, seed: u64) -> Observation;
    fn step(&mut self, action: &Action) -> Result<Step, EnvError>;
    /// Figures about the world worth logging (coverage of the town, say), by name.
    fn stats(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
    /// The steps of all the worlds a run steps together so far, told before a reset: the
    /// schedule that redraws weather and traffic (`WorldConfig::schedule_every`) counts
    /// these rather than the world's own steps. A world never told counts its own.
    fn set_clock(&mut self, _steps: u64) {}
    /// What the world has gathered over a run that a resumed run must keep (the town's
    /// coverage), as bytes for a checkpoint; empty where it keeps nothing.
    fn memory(&self) -> Vec<u8> {
        Vec::new()
    }
    /// Takes back what `memory` gave; the error says what does not fit this world.
    fn restore_memory(&mut self, _bytes: &[u8]) -> Result<(), String> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::Collider;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn colliders_are_told_apart_by_bearing_in_the_egos_frame() {
        // Ego heading east: a car 4 m east is ahead, 4 m west behind, 2 m north beside.
        assert_eq!(Collider::moving_at(4.0, 0.5, 0.0), Collider::Ahead);
        assert_eq!(Collider::moving_at(-4.0, -0.5, 0.0), Collider::Behind);
        assert_eq!(Collider::moving_at(1.0, 2.0, 0.0), Collider::Beside);
        // Ego heading north: the same car 4 m east is now beside, 4 m north ahead.
        assert_eq!(Collider::moving_at(4.0, 0.5, FRAC_PI_2), Collider::Beside);
        assert_eq!(Collider::moving_at(0.5, 4.0, FRAC_PI_2), Collider::Ahead);
        assert_eq!(Collider::moving_at(0.5, -4.0, FRAC_PI_2), Collider::Behind);
    }
}
