//! The tasks' rewards and the episode's ends. Every step computes the reward of every task,
//! so data gathered for one (or none) can be relabelled for any other.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Task {
    /// Lane following.
    #[serde(rename = "lf")]
    LaneFollowing,
    /// Collision avoidance.
    #[serde(rename = "ca")]
    CollisionAvoidance,
    /// Both at once: the sum of the two rewards.
    #[serde(rename = "lfca")]
    Both,
}

impl Task {
    pub const ALL: [Task; 3] = [Task::LaneFollowing, Task::CollisionAvoidance, Task::Both];
    pub fn parse(s: &str) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.short() == s)
    }
    pub fn short(self) -> &'static str {
        match self {
            Task::LaneFollowing => "lf",
            Task::CollisionAvoidance => "ca",
            Task::Both => "lfca",
        }
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum EndCause {
    Collision,
    WrongWay,
    OffRoad,
    Stall,
    /// The step budget ran out with nothing wrong: the episode succeeded.
    Success,
}

impl EndCause {
    pub const ALL: [EndCause; 5] = [
        EndCause::Collision,
        EndCause::WrongWay,
        EndCause::OffRoad,
        EndCause::Stall,
        EndCause::Success,
    ];
    /// Collisions, wrong-way driving and leaving the road are infractions; a stall is a
    /// failure but breaks no rule.
    pub fn is_infraction(self) -> bool {
        matches!(
            self,
            EndCause::Collision | EndCause::WrongWay | EndCause::OffRoad
        )
    }
    pub fn name(self) -> &'static str {
        match self {
            EndCause::Collision => "collision",
            EndCause::WrongWay => "wrong_way",
            EndCause::OffRoad => "off_road",
            EndCause::Stall => "stall",
            EndCause::Success => "success",
        }
    }
}

/// What the world measured after a step that decides whether the episode ends there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndSignals {
    pub collided: bool,
    pub off_road: bool,
    /// Seconds the ego has driven against its lane beyond the wrong-way angle.
    pub wrong_way_for: f64,
    /// Seconds on the stall's clock (standing, or standing free where only that counts).
    pub stalled_for: f64,
    /// Control periods of the episode so far.
    pub steps: u64,
}

/// The world's limits on an episode (`WorldConfig`'s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndLimits {
    pub wrong_way_seconds: f64,
    pub stall_seconds: f64,
    pub episode_steps: u64,
}

/// How the episode ends at this step, if it does: a collision, then leaving the road, then
/// driving the wrong way, then a stall, each before the next; success when the step budget
/// runs out with none of them. Clocks count in 0.1 s periods, so their limits are met to
/// within rounding.
pub fn episode_end(s: &EndSignals, limits: &EndLimits) -> Option<EndCause> {
    if s.collided {
        Some(EndCause::Collision)
    } else if s.off_road {
        Some(EndCause::OffRoad)
    } else if s.wrong_way_for >= limits.wrong_way_seconds - 1e-9 {
        Some(EndCause::WrongWay)
    } else if s.stalled_for >= limits.stall_seconds - 1e-9 {
        Some(EndCause::Stall)
    } else if s.steps >= limits.episode_steps {
        Some(EndCause::Success)
    } else {
        None
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardParams {
    /// Speed along the lane that earns the full lane-following reward, m/s.
    pub target_speed: f64,
    /// Weight of (lateral offset / half lane width)^2.
    pub lateral_weight: f64,
    /// Weight of |heading error| in radians.
    pub heading_weight: f64,
    /// Penalty at an infraction's end, every task.
    pub infraction_penalty: f64,
    /// Collision avoidance: extra penalty per m/s of impact speed.
    pub impact_weight: f64,
    /// Collision avoidance: time to collision below which a penalty grows, s.
    pub ttc_threshold: f64,
    pub ttc_weight: f64,
}

impl Default for RewardParams {
    fn default() -> Self {
        RewardParams {
            target_speed: 8.0,
            lateral_weight: 1.0,
            heading_weight: 1.0,
            infraction_penalty: 10.0,
            impact_weight: 1.0,
            ttc_threshold: 2.0,
            ttc_weight: 0.5,
        }
    }
}

/// The quantities rewards are made of, measured after the step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measures {
    pub speed: f64,
    /// Speed along the lane (negative backwards).
    pub speed_along: f64,
    pub lateral: f64,
    pub half_width: f64,
    pub heading_error: f64,
    /// Metres of route covered this step.
    pub progress: f64,
    pub dt: f64,
    pub ttc: f64,
    /// Relative speed at impact, when the step ended in a collision.
    pub impact_speed: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TaskRewards {
    pub lf: f64,
    pub ca: f64,
    pub lfca: f64,
}

impl TaskRewards {
    pub fn get(&self, task: Task) -> f64 {
        match task {
            Task::LaneFollowing => self.lf,
            Task::CollisionAvoidance => self.ca,
            Task::Both => self.lfca,
        }
    }
}

/// Lane following: speed along the lane up to the target, less over-speed, less the
/// squared lateral offset (in half lane widths) and the heading error.
pub fn lane_following(p: &RewardParams, m: &Measures) -> f64 {
    let vt = p.target_speed;
    let along = m.speed_along.min(vt) / vt;
    let over = (m.speed - vt).max(0.0) / vt;
    let lat = (m.lateral / m.half_width.max(0.1)).powi(2);
    along - over - p.lateral_weight * lat - p.heading_weight * m.heading_error.abs()
}

/// Collision avoidance: route progress (1 per step at the target speed), less a penalty
/// growing as the time to collision falls under the threshold, less a collision penalty
/// scaled by the impact speed.
pub fn collision_avoidance(p: &RewardParams, m: &Measures) -> f64 {
    let progress = (m.progress / (p.target_speed * m.dt)).clamp(-1.0, 1.0);
    let ttc = if m.ttc < p.ttc_threshold {
        p.ttc_weight * (1.0 - m.ttc / p.ttc_threshold)
    } else {
        0.0
    };
    let impact = m.impact_speed.map_or(0.0, |v| p.impact_weight * v);
    progress - ttc - impact
}

/// The rewards of all tasks for a step that ended (or not) with `end`.
pub fn rewards(p: &RewardParams, m: &Measures, end: Option<EndCause>) -> TaskRewards {
    let penalty = if end.is_some_and(EndCause::is_infraction) {
        p.infraction_penalty
    } else {
        0.0
    };
    let lf = lane_following(p, m) - penalty;
    let ca = collision_avoidance(p, m) - penalty;
    TaskRewards {
        lf,
        ca,
        lfca: lf + ca,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m() -> Measures {
        Measures {
            speed: 8.0,
            speed_along: 8.0,
            half_width: 2.0,
            progress: 0.8,
            dt: 0.1,
            ttc: f64::INFINITY,
            ..Default::default()
        }
    }

    #[test]
    fn perfect_driving_earns_one_per_task() {
        let p = RewardParams::default();
        let r = rewards(&p, &m(), None);
        assert!(
            (r.lf - 1.0).abs() < 1e-12
                && (r.ca - 1.0).abs() < 1e-12
                && (r.lfca - 2.0).abs() < 1e-12
        );
    }

    #[test]
    fn hand_computed_penalties() {
        let p = RewardParams::default();
        // 4 m/s along, 1 m off (half a half-width: 0.25), 0.1 rad: 0.5 - 0.25 - 0.1
        let mm = Measures {
            speed: 4.0,
            speed_along: 4.0,
            lateral: 1.0,
            heading_error: -0.1,
            ..m()
        };
        assert!((lane_following(&p, &mm) - 0.15).abs() < 1e-12);
        // 10 m/s: full along reward less 2/8 over-speed.
        let mm = Measures {
            speed: 10.0,
            speed_along: 10.0,
            ..m()
        };
        assert!((lane_following(&p, &mm) - 0.75).abs() < 1e-12);
        // TTC 1 s of 2: 0.5 * 0.5 off the progress; impact at 5 m/s: -5 and the infraction.
        let mm = Measures { ttc: 1.0, ..m() };
        assert!((collision_avoidance(&p, &mm) - 0.75).abs() < 1e-12);
        let mm = Measures {
            impact_speed: Some(5.0),
            ..m()
        };
        let r = rewards(&p, &mm, Some(EndCause::Collision));
        assert!((r.ca - (1.0 - 5.0 - 10.0)).abs() < 1e-12);
        assert!((r.lf - (1.0 - 10.0)).abs() < 1e-12);
        // A stall is no infraction.
        assert_eq!(rewards(&p, &m(), Some(EndCause::Stall)).lf, 1.0);
    }

    #[test]
    fn names_parse_back() {
        for t in Task::ALL {
            assert_eq!(Task::parse(t.short()), Some(t));
        }
        assert!(EndCause::OffRoad.is_infraction() && !EndCause::Stall.is_infraction());
    }

    #[test]
    fn episode_ends_by_hand() {
        let limits = EndLimits {
            wrong_way_seconds: 1.0,
            stall_seconds: 60.0,
            episode_steps: 1000,
        };
        let quiet = EndSignals {
            collided: false,
            off_road: false,
            wrong_way_for: 0.0,
            stalled_for: 0.0,
            steps: 10,
        };
        assert_eq!(episode_end(&quiet, &limits), None);
        // Each cause, and the earlier of two wins.
        let end = |s: EndSignals| episode_end(&s, &limits);
        let all = EndSignals {
            collided: true,
            off_road: true,
            wrong_way_for: 1.0,
            stalled_for: 60.0,
            steps: 1000,
        };
        assert_eq!(end(all), Some(EndCause::Collision));
        let s = EndSignals {
            collided: false,
            ..all
        };
        assert_eq!(end(s), Some(EndCause::OffRoad));
        let s = EndSignals {
            off_road: false,
            ..s
        };
        assert_eq!(end(s), Some(EndCause::WrongWay));
        let s = EndSignals {
            wrong_way_for: 0.9,
            ..s
        };
        assert_eq!(end(s), Some(EndCause::Stall));
        let s = EndSignals {
            stalled_for: 59.9,
            ..s
        };
        assert_eq!(end(s), Some(EndCause::Success));
        // Ten periods of 0.1 s add up to a little under 1 s, which still counts.
        let ten: f64 = (0..10).map(|_| 0.1).sum();
        assert!(ten < 1.0);
        let s = EndSignals {
            wrong_way_for: ten,
            ..quiet
        };
        assert_eq!(end(s), Some(EndCause::WrongWay));
        assert_eq!(
            end(EndSignals {
                steps: 999,
                ..quiet
            }),
            None
        );
    }
}
