//! What the model believes each acceleration does. From posterior states met while the
//! policy drives, the model imagines H decisions with one acceleration value held (the
//! policy steering), and the car's own physics runs the same H decisions (their periods,
//! with an action repeat) from the same real speed.
//! Where the two speeds part, the model has not learnt what the pedals do; where the
//! imagined returns of the values hardly differ, the actor has nothing to choose by.
//! The states where the car closes in on the car ahead are probed apart as well (all of
//! them, not one in `every`): there, and only there, slowing down should pay. For them the
//! least gap to the car ahead over the horizon, as the model decodes it and as the
//! physics gives it with the car ahead holding its speed, tells whether the model's
//! dynamics see the car ahead coming; the continue head's chance of an end then says
//! whether it reads a crash from a gap it does see. The states before a bend are probed
//! apart too: there the imagined chance of going on, held against what really happened,
//! tells whether the model sees the car leaving its lane where the lane turns.

use anyhow::Result;
use indrive_world::control::Controls;
use indrive_world::env::{slot, Env, Observation, DT};
use indrive_world::task::EndCause;
use tch::{Device, Kind, Tensor};

use crate::agent::Agent;
use crate::behavior::task_head_reward;
use crate::episode::greedy_episode;
use crate::world_model::State;

/// The real speeds (m/s) the probed states are grouped by.
const SPEED_BANDS: [(f64, f64); 4] = [(0.0, 4.0), (4.0, 8.0), (8.0, 12.0), (12.0, f64::INFINITY)];

/// Closing in on the car ahead: under this gap (bumper to bumper, m) and over this closing
/// speed (m/s), the car meets it within about 3 s unless it slows down.
const CLOSING_GAP: f64 = 12.0;
const CLOSING_SPEED: f64 = 1.0;

/// Whether the observation's driving state says the car closes in on the car ahead (never
/// where the vector carries no driving state: its gap is then 0 and so is its closing).
fn closing_in(obs: &Observation) -> bool {
    (obs.vector[slot::GAP] as f64) < CLOSING_GAP && obs.vector[slot::CLOSING] as f64 > CLOSING_SPEED
}

/// A bend ahead: the route `BEARING_AHEAD` (8 m) on lies more than this off the car's
/// heading (rad, about 14 degrees). On a straight lane a car 0.5 m off its centre sees
/// the route at 0.06 rad; along an arc of 8 to 12 m radius, at 0.3 to 0.5.
const BEND_BEARING: f64 = 0.25;

/// Whether the route bends ahead (`BEND_BEARING`; never without a driving state).
fn bend_ahead(obs: &Observation) -> bool {
    (obs.vector[slot::BEARING] as f64).abs() > BEND_BEARING
}

/// The states a row is over: one in `every` of all, or every state closing in on the car
/// ahead, or every state before a bend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ProbeGroup {
    All,
    ClosingIn,
    BendAhead,
}

impl ProbeGroup {
    /// Every group, in the table's order.
    const EACH: [ProbeGroup; 3] = [
        ProbeGroup::All,
        ProbeGroup::ClosingIn,
        ProbeGroup::BendAhead,
    ];
}

/// One acceleration value's means over the probed states of one speed band.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProbeRow {
    pub speed_band: (f64, f64),
    pub group: ProbeGroup,
    pub accel: f64,
    pub states: usize,
    /// The real speed at the probed states, m/s.
    pub speed_now: f64,
    /// The speed after `horizon` decisions by the car's physics (grip ignored), m/s.
    pub physics_speed: f64,
    /// The speed the model decodes after `horizon` imagined steps, m/s.
    pub model_speed: f64,
    /// The imagined discounted sum of rewards (the reward head), and the imagined chance
    /// that the episode is still running at the end (product of the continue head).
    pub model_return: f64,
    /// `model_return` plus the discounted critic value at the end: the actor's estimate of
    /// what holding the value is worth.
    pub model_return_value: f64,
    pub model_alive: f64,
    /// The gap to the car ahead now (m; `GAP_RANGE` when none), and its least value over
    /// the horizon by the physics (the car ahead holding its speed; 0 where they would
    /// meet) and as the model decodes it from its imagined states.
    pub gap_now: f64,
    pub physics_gap_min: f64,
    pub model_gap_min: f64,
    /// The distance from the lane's centre now (|lateral offset|, m), and the largest the
    /// model decodes over the horizon: an imagined end with no car coming close is the
    /// model leaving the road if this grows.
    pub lateral_now: f64,
    pub model_lateral_max: f64,
    /// The share of these states whose episode really went on for `horizon` more decisions
    /// (or reached its step budget): ended by a collision, leaving the road, driving the
    /// wrong way or a stall within them, it did not. Held against `model_alive`, it shows
    /// whether the continue head sees the ends coming (the policy's acceleration, not the
    /// held one, drove the real episode).
    pub real_alive: f64,
}

/// Speed after `steps` periods of a held action value (pedals, or a target speed under a
/// cruise control) on a level dry road, from `v`.
fn physics_speed(c: &Controls, accel: f64, v: f64, steps: usize) -> f64 {
    c.speeds_held(accel, v, steps).last().copied().unwrap_or(v)
}

/// The least gap (m, not under 0) over `steps` periods of a held action value from speed
/// `v` and `gap` to a car ahead that holds its speed, `v` - `closing` (not under 0).
fn physics_gap_min(c: &Controls, accel: f64, v: f64, gap: f64, closing: f64, steps: usize) -> f64 {
    let ahead = (v - closing).max(0.0);
    let (mut gap, mut least) = (gap, gap);
    for v in c.speeds_held(accel, v, steps) {
        gap += (ahead - v) * DT;
        least = least.min(gap);
    }
    least.max(0.0)
}

/// Whether an episode of `decisions` decisions that ended by `end` went on for `horizon`
/// decisions after decision `k` (counted from 0), or reached its budget within them.
fn went_on(decisions: usize, end: Option<EndCause>, k: usize, horizon: usize) -> bool {
    let failed = end.is_some_and(|e| e != EndCause::Success);
    !(failed && decisions - k <= horizon)
}

/// Drives `episodes` greedy episodes of `env` (seeds `seed`, `seed` + 1, ...), takes the
/// posterior state every `every` decisions and at every decision closing in on the car
/// ahead or before a bend, and probes each of `accels` from all of them.
pub fn probe_accelerations(
    agent: &Agent,
    env: &mut dyn Env,
    seed: u64,
    episodes: u64,
    every: usize,
    horizon: usize,
    accels: &[f64],
) -> Result<Vec<ProbeRow>> {
    let _g = tch::no_grad_guard();
    tch::manual_seed(seed as i64);
    let (mut hs, mut zs, mut speeds, mut groups) = (vec![], vec![], vec![], vec![]);
    let (mut gaps, mut closings, mut laterals) = (vec![], vec![], vec![]);
    // Whether each state's episode went on `horizon` more decisions, known at its end.
    let mut real_alive: Vec<f64> = vec![];
    for ep in 0..episodes {
        let mut taken_at: Vec<usize> = vec![];
        let (decisions, end) =
            greedy_episode(agent, env, seed.wrapping_add(ep), usize::MAX, &mut |d| {
                // A state can be in several groups.
                for (group, taken) in [
                    (ProbeGroup::All, d.k % every == every - 1),
                    (ProbeGroup::ClosingIn, closing_in(d.obs)),
                    (ProbeGroup::BendAhead, bend_ahead(d.obs)),
                ] {
                    if taken {
                        hs.push(d.state.h.shallow_clone());
                        zs.push(d.state.z.shallow_clone());
                        speeds.push(d.obs.vector[slot::SPEED] as f64);
                        gaps.push(d.obs.vector[slot::GAP] as f64);
                        closings.push(d.obs.vector[slot::CLOSING] as f64);
                        laterals.push((d.obs.vector[slot::LATERAL] as f64).abs());
                        groups.push(group);
                        taken_at.push(d.k);
                    }
                }
                Ok(true)
            })?;
        real_alive.extend(
            taken_at
                .iter()
                .map(|&k| f64::from(went_on(decisions, end, k, horizon))),
        );
    }
    if hs.is_empty() {
        return Ok(Vec::new());
    }
    let start = State {
        h: Tensor::cat(&hs, 0),
        z: Tensor::cat(&zs, 0),
    };
    let n = speeds.len();
    let controls = agent.controls();
    let gamma = agent.cfg.actor_critic.gamma;
    let end_penalty = agent.cfg.end_penalty();
    let to_vec = |t: &Tensor| Vec::<f64>::try_from(t.to_kind(Kind::Double).to_device(Device::Cpu));
    let mut rows = Vec::new();
    for &accel in accels {
        let mut s = start.copy();
        let mut ret = Tensor::zeros([n as i64], (Kind::Float, agent.device));
        let mut alive = ret.ones_like();
        let mut disc = ret.ones_like();
        let mut gap_min = Tensor::from_slice(&gaps)
            .to_kind(Kind::Float)
            .to_device(agent.device);
        let mut lateral_max = Tensor::zeros([n as i64], (Kind::Float, agent.device));
        // The latest state's features and decoded vector, carried over so that neither is
        // computed twice (the speed after the horizon reads the last step's vector).
        let mut feat = s.feat();
        let mut last_vector = None;
        for _ in 0..horizon {
            let steer = agent.ac.policy(&feat).mode().narrow(1, 0, 1);
            let held = Tensor::full_like(&steer, accel);
            let a = Tensor::cat(&[&steer, &held], 1);
            let (next, _) = agent.wm.img_step(&s, &a);
            feat = next.feat();
            let vector = agent.wm.decode_vector(&feat);
            gap_min = gap_min.minimum(&vector.select(1, slot::GAP as i64));
            lateral_max = lateral_max.maximum(&vector.select(1, slot::LATERAL as i64).abs());
            last_vector = Some(vector);
            ret += &disc * task_head_reward(&agent.wm, &agent.wm.features(&feat), end_penalty);
            let cont = agent.wm.cont_of(&feat);
            disc = disc * &cont * gamma;
            alive *= cont;
            s = next;
        }
        let with_value = &ret + &disc * agent.ac.value(&feat);
        let last_vector = last_vector.unwrap_or_else(|| agent.wm.decode_vector(&feat));
        let model_speed = to_vec(&last_vector.select(1, slot::SPEED as i64))?;
        let (ret, with_value, alive) = (to_vec(&ret)?, to_vec(&with_value)?, to_vec(&alive)?);
        let model_gap_min = to_vec(&gap_min.clamp_min(0.0))?;
        let model_lateral_max = to_vec(&lateral_max)?;
        // The world runs `action_repeat` periods per decision.
        let periods = horizon * agent.cfg.env.action_repeat as usize;
        let physics: Vec<f64> = speeds
            .iter()
            .map(|&v| physics_speed(&controls, accel, v, periods))
            .collect();
        let physics_gap: Vec<f64> = (0..n)
            .map(|i| physics_gap_min(&controls, accel, speeds[i], gaps[i], closings[i], periods))
            .collect();
        for group in ProbeGroup::EACH {
            for (lo, hi) in SPEED_BANDS {
                let idx: Vec<usize> = (0..n)
                    .filter(|&i| groups[i] == group && (lo..hi).contains(&speeds[i]))
                    .collect();
                if idx.is_empty() {
                    continue;
                }
                let mean = |v: &[f64]| idx.iter().map(|&i| v[i]).sum::<f64>() / idx.len() as f64;
                rows.push(ProbeRow {
                    speed_band: (lo, hi),
                    group,
                    accel,
                    states: idx.len(),
                    speed_now: mean(&speeds),
                    physics_speed: mean(&physics),
                    model_speed: mean(&model_speed),
                    model_return: mean(&ret),
                    model_return_value: mean(&with_value),
                    model_alive: mean(&alive),
                    gap_now: mean(&gaps),
                    physics_gap_min: mean(&physics_gap),
                    model_gap_min: mean(&model_gap_min),
                    lateral_now: mean(&laterals),
                    model_lateral_max: mean(&model_lateral_max),
                    real_alive: mean(&real_alive),
                });
            }
        }
    }
    // All states band by band, then those closing in, then those before a bend; each
    // band's values in the order given.
    rows.sort_by(|a, b| {
        a.group
            .cmp(&b.group)
            .then(a.speed_band.0.total_cmp(&b.speed_band.0))
    });
    Ok(rows)
}

/// The rows as a Markdown table.
pub fn probe_table(rows: &[ProbeRow], horizon: usize) -> String {
    let mut out = format!(
        "| speed band (m/s) | acceleration held | states | speed now (m/s) | physics after {horizon} (m/s) | model after {horizon} (m/s) | imagined return | with the value after | imagined still running | really still running | gap now (m) | least gap, physics (m) | least gap, model (m) | off centre now (m) | most off centre, model (m) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        let (lo, hi) = r.speed_band;
        let mut band = if hi.is_finite() {
            format!("{lo:.0}-{hi:.0}")
        } else {
            format!("{lo:.0}+")
        };
        match r.group {
            ProbeGroup::All => {}
            ProbeGroup::ClosingIn => band += ", closing in",
            ProbeGroup::BendAhead => band += ", bend ahead",
        }
        out += &format!(
            "| {band} | {:+.2} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {:.1} | {:.1} | {:.2} | {:.2} |\n",
            r.accel,
            r.states,
            r.speed_now,
            r.physics_speed,
            r.model_speed,
            r.model_return,
            r.model_return_value,
            r.model_alive,
            r.real_alive,
            r.gap_now,
            r.physics_gap_min,
            r.model_gap_min,
            r.lateral_now,
            r.model_lateral_max
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Algo, Config};
    use crate::toy::{CentreEnv, SIZE};
    use indrive_world::sim::vehicle::VehicleParams;

    #[test]
    fn physics_speed_by_hand() {
        let p = VehicleParams {
            rolling: 0.0,
            aero: 0.0,
            ..Default::default()
        };
        let mut c = Controls {
            vehicle: p,
            ..Controls::pedals()
        };
        // Throttle 0.5: 1.75 m/s^2, 10 periods of 0.1 s from 2 m/s: 3.75 m/s.
        assert!((physics_speed(&c, 0.5, 2.0, 10) - 3.75).abs() < 1e-9);
        // Brake 0.5: 4 m/s^2 stops a car at 2 m/s within 0.5 s and holds it at 0.
        assert_eq!(physics_speed(&c, -0.5, 2.0, 10), 0.0);
        // Coasting without drag keeps the speed.
        assert_eq!(physics_speed(&c, 0.0, 2.0, 10), 2.0);
        // Under a cruise control of 8 m/s, 0 is a target of 4 m/s: from 3 m/s the error
        // falls by a fifth per period, 0.8^10 = 0.11 m/s left after 1 s.
        c.cruise = 8.0;
        let v = physics_speed(&c, 0.0, 3.0, 10);
        assert!((v - (4.0 - 0.8f64.powi(10))).abs() < 1e-9, "{v}");
    }

    #[test]
    fn physics_gap_by_hand() {
        let mut c = Controls {
            vehicle: VehicleParams {
                rolling: 0.0,
                aero: 0.0,
                ..Default::default()
            },
            ..Controls::pedals()
        };
        // Coasting at 3 m/s without drag onto a car stopped 5 m ahead: 0.3 m a period,
        // 2 m left after 10 periods; after 20 they would have met.
        assert!((physics_gap_min(&c, 0.0, 3.0, 5.0, 3.0, 10) - 2.0).abs() < 1e-9);
        assert_eq!(physics_gap_min(&c, 0.0, 3.0, 5.0, 3.0, 20), 0.0);
        // Braking at 4 m/s^2 from 2 m/s stops within 0.5 s, the periods' end speeds 1.6,
        // 1.2, 0.8, 0.4 and 0: 0.4 m gone.
        assert!((physics_gap_min(&c, -0.5, 2.0, 5.0, 2.0, 10) - 4.6).abs() < 1e-9);
        // A car ahead as fast as the car: the gap holds; faster: the least gap is now's.
        assert_eq!(physics_gap_min(&c, 0.0, 3.0, 5.0, 0.0, 10), 5.0);
        assert_eq!(physics_gap_min(&c, 0.0, 3.0, 5.0, -2.0, 10), 5.0);
        c.cruise = 8.0;
        // Held at 4 m/s by the cruise control, 1 m/s faster than the car ahead.
        let least = physics_gap_min(&c, 0.0, 4.0, 5.0, 1.0, 10);
        assert!((least - 4.0).abs() < 1e-9, "{least}");
    }

    #[test]
    fn closing_in_reads_the_gap_and_the_closing_speed() {
        // 6 m/s, then lateral 0.2, heading 0.1, bearing 0.3 (none of them near the limits).
        let obs = |gap: f32, closing: f32| Observation {
            bev: vec![],
            vector: [6.0, 0.0, 0.5, 0.0, 0.2, 0.1, 0.3, gap, closing, 0.0],
        };
        assert!(closing_in(&obs(8.0, 3.0)));
        // Too far, too slow a closing, or no car ahead (the gap's range, closing 0).
        assert!(!closing_in(&obs(20.0, 3.0)));
        assert!(!closing_in(&obs(8.0, 0.5)));
        assert!(!closing_in(&obs(30.0, 0.0)));
        // No driving state: zeros.
        assert!(!closing_in(&obs(0.0, 0.0)));
    }

    #[test]
    fn a_bend_ahead_is_read_from_the_route_bearing_either_way() {
        let obs = |bearing: f32| Observation {
            bev: vec![],
            vector: [6.0, 0.0, 0.5, 0.0, 0.2, 0.1, bearing, 30.0, 0.0, 0.0],
        };
        assert!(bend_ahead(&obs(0.4)) && bend_ahead(&obs(-0.4)));
        assert!(!bend_ahead(&obs(0.06)) && !bend_ahead(&obs(-0.2)));
        // No driving state: zeros.
        assert!(!bend_ahead(&obs(0.0)));
    }

    #[test]
    fn an_end_within_the_horizon_is_seen_from_the_states_before_it() {
        let _torch = crate::torch_serial();
        // 100 decisions (0..=99), the step after the last one a collision. From decision
        // 85 the 15 imagined steps are those of decisions 85..=99, the crash among them;
        // from 84 they are 84..=98 and the crash comes one step later.
        let crash = Some(EndCause::Collision);
        assert!(!went_on(100, crash, 99, 15));
        assert!(!went_on(100, crash, 85, 15));
        assert!(went_on(100, crash, 84, 15));
        assert!(went_on(100, crash, 50, 15));
        // A success or an episode cut short went on, however near its end.
        assert!(went_on(100, Some(EndCause::Success), 99, 15));
        assert!(went_on(100, None, 99, 15));
        assert!(!went_on(100, Some(EndCause::Stall), 90, 15));
    }

    #[test]
    fn one_row_per_value_from_every_probed_state() {
        let _torch = crate::torch_serial();
        tch::manual_seed(0);
        let cfg = Config::build("tiny", Algo::Dreamerv3, &[]).unwrap();
        let mut agent = Agent::new(&cfg, 1, SIZE, Device::Cpu);
        let mut env = CentreEnv::default();
        let rows = probe_accelerations(&agent, &mut env, 3, 2, 10, 5, &[-0.5, 0.0, 0.5]).unwrap();
        // The toy car stands still: one band, one row per value.
        assert_eq!(rows.len(), 3);
        // Two 40-step episodes, a state every 10 decisions: 8 states.
        assert!(rows.iter().all(|r| r.states == 8), "{rows:?}");
        assert!(rows.iter().all(|r| (0.0..=1.0).contains(&r.model_alive)));
        assert!(rows.iter().all(|r| r.model_return_value.is_finite()));
        // The largest distance off centre the model decodes over 5 imagined steps is at
        // least the first step's, which the untrained model decodes near but not at 0.
        assert!(rows
            .iter()
            .all(|r| r.model_lateral_max > 0.0 && r.model_lateral_max.is_finite()));
        assert!(rows[0].physics_speed <= rows[1].physics_speed);
        assert!(rows[1].physics_speed < rows[2].physics_speed);
        let table = probe_table(&rows, 5);
        assert_eq!(table.lines().count(), 2 + 3);
        assert!(table.contains("| 0-4 | +0.50 | 8 |"), "{table}");
        // The physics runs every period of the held decisions: held 2 periods each, the
        // 5 decisions are 10 periods of accelerating. The states' speeds may differ a
        // little between the two probes (the posterior samples draw from libtorch's
        // generator, which other tests share); the physics is near linear in the start
        // speed over this range, so the mean speed's physics stands in for the mean.
        let once = rows[2].clone();
        agent.cfg.env.action_repeat = 2;
        let twice = probe_accelerations(&agent, &mut env, 3, 2, 10, 5, &[0.5]).unwrap()[0].clone();
        let c = agent.controls();
        for (row, periods) in [(&once, 5), (&twice, 10)] {
            let expected = physics_speed(&c, 0.5, row.speed_now, periods);
            assert!(
                (row.physics_speed - expected).abs() < 0.05,
                "{periods} periods: {} against {expected}",
                row.physics_speed
            );
        }
        assert!(twice.physics_speed > once.physics_speed + 0.3);
    }
}
