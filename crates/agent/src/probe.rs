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
//! Each steer value is probed alike (held for the first second, the policy on the pedals
//! and then on the wheel too): before a bend, the value with the best imagined outcome
//! says whether the model knows which way the lane turns, and the policy's own steer
//! whether the actor learnt it.

use anyhow::Result;
use indrive_world::control::Controls;
use indrive_world::env::{slot, Env, Observation, DT};
use indrive_world::task::EndCause;
use tch::{Device, Kind, Tensor};

use crate::agent::Agent;
use crate::behavior::{task_head_reward, Policy};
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
    /// What a table row adds after its speed band.
    fn words(self) -> &'static str {
        match self {
            ProbeGroup::All => "",
            ProbeGroup::ClosingIn => ", closing in",
            ProbeGroup::BendAhead => ", bend ahead",
        }
    }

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

/// The posterior states a probe imagines from, with what the world said at each.
struct Probed {
    start: State,
    groups: Vec<ProbeGroup>,
    speeds: Vec<f64>,
    gaps: Vec<f64>,
    closings: Vec<f64>,
    laterals: Vec<f64>,
    bearings: Vec<f64>,
    /// The steer of the greedy action the policy took from the state.
    policy_steer: Vec<f64>,
    /// The probability the policy gives each of its steer values at the state ([N][K];
    /// empty for a policy that is not binned).
    steer_probs: Vec<Vec<f64>>,
    /// Whether each state's episode went on `horizon` more decisions, known at its end.
    real_alive: Vec<f64>,
}

/// Drives `episodes` greedy episodes of `env` (seeds `seed`, `seed` + 1, ...) and takes the
/// posterior state every `every` decisions and at every decision closing in on the car
/// ahead or before a bend (a state once per group it is in). None when none was taken.
fn probed_states(
    agent: &Agent,
    env: &mut dyn Env,
    seed: u64,
    episodes: u64,
    every: usize,
    horizon: usize,
) -> Result<Option<Probed>> {
    let (mut hs, mut zs, mut groups) = (vec![], vec![], vec![]);
    let (mut speeds, mut gaps, mut closings) = (vec![], vec![], vec![]);
    let (mut laterals, mut bearings, mut policy_steer) = (vec![], vec![], vec![]);
    let mut real_alive: Vec<f64> = vec![];
    for ep in 0..episodes {
        let mut taken_at: Vec<usize> = vec![];
        let (decisions, end) =
            greedy_episode(agent, env, seed.wrapping_add(ep), usize::MAX, &mut |d| {
                for (group, taken) in [
                    (ProbeGroup::All, d.k % every == every - 1),
                    (ProbeGroup::ClosingIn, closing_in(d.obs)),
                    (ProbeGroup::BendAhead, bend_ahead(d.obs)),
                ] {
                    if taken {
                        hs.push(d.state.h.shallow_clone());
                        zs.push(d.state.z.shallow_clone());
                        groups.push(group);
                        let v = |i: usize| d.obs.vector[i] as f64;
                        speeds.push(v(slot::SPEED));
                        gaps.push(v(slot::GAP));
                        closings.push(v(slot::CLOSING));
                        laterals.push(v(slot::LATERAL).abs());
                        bearings.push(v(slot::BEARING));
                        policy_steer.push(d.action.double_value(&[0, 0]));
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
        return Ok(None);
    }
    let start = State {
        h: Tensor::cat(&hs, 0),
        z: Tensor::cat(&zs, 0),
    };
    let steer_probs = match agent.ac.policy(&start.feat()) {
        Policy::Binned(b) => {
            Vec::<Vec<f64>>::try_from(b.probs_of(0).to_kind(Kind::Double).to_device(Device::Cpu))?
        }
        Policy::Normal(_) => Vec::new(),
    };
    Ok(Some(Probed {
        start,
        groups,
        speeds,
        gaps,
        closings,
        laterals,
        bearings,
        policy_steer,
        steer_probs,
        real_alive,
    }))
}

/// What the model imagines over the horizon from each probed state, with one action
/// dimension held at a value and the policy's greedy choice on the others.
struct Imagined {
    ret: Vec<f64>,
    with_value: Vec<f64>,
    alive: Vec<f64>,
    gap_min: Vec<f64>,
    lateral_max: Vec<f64>,
    speed_end: Vec<f64>,
}

/// Imagines `horizon` decisions from every state of `p` with action dimension `dim`
/// (0 steer, 1 acceleration) held at `value` for the first `held` of them.
fn imagine_held(
    agent: &Agent,
    p: &Probed,
    horizon: usize,
    (dim, value, held): (i64, f64, usize),
) -> Result<Imagined> {
    let n = p.speeds.len() as i64;
    let gamma = agent.cfg.actor_critic.gamma;
    let end_penalty = agent.cfg.end_penalty();
    let to_vec = |t: &Tensor| Vec::<f64>::try_from(t.to_kind(Kind::Double).to_device(Device::Cpu));
    let mut s = p.start.copy();
    let mut ret = Tensor::zeros([n], (Kind::Float, agent.device));
    let mut alive = ret.ones_like();
    let mut disc = ret.ones_like();
    let mut gap_min = Tensor::from_slice(&p.gaps)
        .to_kind(Kind::Float)
        .to_device(agent.device);
    let mut lateral_max = Tensor::zeros([n], (Kind::Float, agent.device));
    // The latest state's features and decoded vector, carried over so that neither is
    // computed twice (the speed after the horizon reads the last step's vector).
    let mut feat = s.feat();
    let mut last_vector = None;
    for k in 0..horizon {
        let a = agent.ac.policy(&feat).mode();
        if k < held {
            let _ = a.narrow(1, dim, 1).fill_(value);
        }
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
    Ok(Imagined {
        ret: to_vec(&ret)?,
        with_value: to_vec(&with_value)?,
        alive: to_vec(&alive)?,
        gap_min: to_vec(&gap_min.clamp_min(0.0))?,
        lateral_max: to_vec(&lateral_max)?,
        speed_end: to_vec(&last_vector.select(1, slot::SPEED as i64))?,
    })
}

/// The indices of `p`'s states in `group` whose real speed lies in [lo, hi).
fn in_band(p: &Probed, group: ProbeGroup, (lo, hi): (f64, f64)) -> Vec<usize> {
    (0..p.speeds.len())
        .filter(|&i| p.groups[i] == group && (lo..hi).contains(&p.speeds[i]))
        .collect()
}

/// The mean of `v` over the states `idx`.
fn mean_over(idx: &[usize], v: &[f64]) -> f64 {
    idx.iter().map(|&i| v[i]).sum::<f64>() / idx.len() as f64
}

/// Drives `episodes` greedy episodes of `env` (seeds `seed`, `seed` + 1, ...), takes the
/// posterior state every `every` decisions and at every decision closing in on the car
/// ahead or before a bend, and probes each of `accels` from all of them, and each of
/// `steers` from those taken every `every` decisions and those before a bend.
#[allow(clippy::too_many_arguments)]
pub fn probe_actions(
    agent: &Agent,
    env: &mut dyn Env,
    seed: u64,
    episodes: u64,
    every: usize,
    horizon: usize,
    accels: &[f64],
    steers: &[f64],
) -> Result<Probe> {
    let _g = tch::no_grad_guard();
    tch::manual_seed(seed as i64);
    let Some(p) = probed_states(agent, env, seed, episodes, every, horizon)? else {
        return Ok(Probe::default());
    };
    let n = p.speeds.len();
    let controls = agent.controls();
    // The world runs `action_repeat` periods per decision.
    let periods = horizon * agent.cfg.env.action_repeat as usize;
    let mut accel_rows = Vec::new();
    for &accel in accels {
        let im = imagine_held(agent, &p, horizon, (1, accel, horizon))?;
        let physics: Vec<f64> = p
            .speeds
            .iter()
            .map(|&v| physics_speed(&controls, accel, v, periods))
            .collect();
        let physics_gap: Vec<f64> = (0..n)
            .map(|i| {
                physics_gap_min(
                    &controls,
                    accel,
                    p.speeds[i],
                    p.gaps[i],
                    p.closings[i],
                    periods,
                )
            })
            .collect();
        for group in ProbeGroup::EACH {
            for band in SPEED_BANDS {
                let idx = in_band(&p, group, band);
                if idx.is_empty() {
                    continue;
                }
                let mean = |v: &[f64]| mean_over(&idx, v);
                accel_rows.push(ProbeRow {
                    speed_band: band,
                    group,
                    accel,
                    states: idx.len(),
                    speed_now: mean(&p.speeds),
                    physics_speed: mean(&physics),
                    model_speed: mean(&im.speed_end),
                    model_return: mean(&im.ret),
                    model_return_value: mean(&im.with_value),
                    model_alive: mean(&im.alive),
                    gap_now: mean(&p.gaps),
                    physics_gap_min: mean(&physics_gap),
                    model_gap_min: mean(&im.gap_min),
                    lateral_now: mean(&p.laterals),
                    model_lateral_max: mean(&im.lateral_max),
                    real_alive: mean(&p.real_alive),
                });
            }
        }
    }
    // All states band by band, then those closing in, then those before a bend; each
    // band's values in the order given.
    accel_rows.sort_by(|a, b| {
        a.group
            .cmp(&b.group)
            .then(a.speed_band.0.total_cmp(&b.speed_band.0))
    });
    let imagined = steers
        .iter()
        .map(|&steer| imagine_held(agent, &p, horizon, (0, steer, STEER_HELD.min(horizon))))
        .collect::<Result<Vec<_>>>()?;
    Ok(Probe {
        accel: accel_rows,
        steer: steer_rows(&p, steers, &imagined),
    })
}

/// The steering rows from each held steer's imagination (`imagined[j]` for `steers[j]`;
/// the policy's probabilities are read where `steers` are its own values).
fn steer_rows(p: &Probed, steers: &[f64], imagined: &[Imagined]) -> Vec<SteerRow> {
    let nearest = |s: f64| {
        (0..steers.len())
            .min_by(|&a, &b| (steers[a] - s).abs().total_cmp(&(steers[b] - s).abs()))
            .unwrap_or(0)
    };
    let best = |i: usize| {
        (0..steers.len())
            .max_by(|&a, &b| imagined[a].with_value[i].total_cmp(&imagined[b].with_value[i]))
            .unwrap_or(0)
    };
    let mut rows = Vec::new();
    for side in SteerGroup::EACH {
        let group = match side {
            SteerGroup::All => ProbeGroup::All,
            SteerGroup::BendLeft | SteerGroup::BendRight => ProbeGroup::BendAhead,
        };
        for band in SPEED_BANDS {
            let idx: Vec<usize> = in_band(p, group, band)
                .into_iter()
                .filter(|&i| side.holds(p.bearings[i]))
                .collect();
            if idx.is_empty() {
                continue;
            }
            let share = |f: &dyn Fn(usize) -> bool| {
                idx.iter().filter(|&&i| f(i)).count() as f64 / idx.len() as f64
            };
            let own_values = p
                .steer_probs
                .first()
                .is_some_and(|q| q.len() == steers.len());
            for (j, (&steer, im)) in steers.iter().zip(imagined).enumerate() {
                let mean = |v: &[f64]| mean_over(&idx, v);
                let policy_prob = own_values.then(|| {
                    idx.iter().map(|&i| p.steer_probs[i][j]).sum::<f64>() / idx.len() as f64
                });
                rows.push(SteerRow {
                    speed_band: band,
                    group: side,
                    steer,
                    states: idx.len(),
                    policy_share: share(&|i| nearest(p.policy_steer[i]) == j),
                    policy_prob,
                    best_share: share(&|i| best(i) == j),
                    model_return: mean(&im.ret),
                    model_return_value: mean(&im.with_value),
                    model_alive: mean(&im.alive),
                    lateral_now: mean(&p.laterals),
                    model_lateral_max: mean(&im.lateral_max),
                    real_alive: mean(&p.real_alive),
                });
            }
        }
    }
    rows
}

/// Decisions a probed steer is held for before the policy steers again: 1 s at the `cpu`
/// preset's 0.2 s a decision, 6 m at 6 m/s, less than a bend's arc, where a steer held
/// over the whole horizon would turn on past the bend's end.
const STEER_HELD: usize = 5;

/// The states a steering row is over: one in `every` of all, or those before a bend to
/// the left (the route's bearing positive, as a positive steer turns), or to the right.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SteerGroup {
    All,
    BendLeft,
    BendRight,
}

impl SteerGroup {
    const EACH: [SteerGroup; 3] = [SteerGroup::All, SteerGroup::BendLeft, SteerGroup::BendRight];

    /// What a table row adds after its speed band.
    fn words(self) -> &'static str {
        match self {
            SteerGroup::All => "",
            SteerGroup::BendLeft => ", bend left",
            SteerGroup::BendRight => ", bend right",
        }
    }

    /// Whether a state before a bend with the route at `bearing` is on this side (every
    /// state is in `All`).
    fn holds(self, bearing: f64) -> bool {
        match self {
            SteerGroup::All => true,
            SteerGroup::BendLeft => bearing > 0.0,
            SteerGroup::BendRight => bearing < 0.0,
        }
    }
}

/// One steer value's means over the probed states of one speed band, held for
/// `STEER_HELD` decisions with the policy on the pedals, then the policy's own steer for
/// the rest of the imagination's horizon.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SteerRow {
    pub speed_band: (f64, f64),
    pub group: SteerGroup,
    pub steer: f64,
    pub states: usize,
    /// The share of the states where the greedy policy steered with this value (the
    /// nearest of the values probed).
    pub policy_share: f64,
    /// The mean probability the policy gives the value (a binned policy whose values are
    /// those probed; None otherwise).
    pub policy_prob: Option<f64>,
    /// The share of the states where this value had the highest imagined return with the
    /// value after, of the values probed: the model's own choice of steer.
    pub best_share: f64,
    pub model_return: f64,
    pub model_return_value: f64,
    pub model_alive: f64,
    pub lateral_now: f64,
    pub model_lateral_max: f64,
    pub real_alive: f64,
}

/// What `probe_actions` measures: the acceleration rows and the steering rows.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Probe {
    pub accel: Vec<ProbeRow>,
    pub steer: Vec<SteerRow>,
}

/// A speed band's label in a table ("4-8", "12+" for the open one) and its group's words.
fn band_label((lo, hi): (f64, f64), words: &str) -> String {
    if hi.is_finite() {
        format!("{lo:.0}-{hi:.0}{words}")
    } else {
        format!("{lo:.0}+{words}")
    }
}

/// The rows as a Markdown table.
pub fn probe_table(rows: &[ProbeRow], horizon: usize) -> String {
    let mut out = format!(
        "| speed band (m/s) | acceleration held | states | speed now (m/s) | physics after {horizon} (m/s) | model after {horizon} (m/s) | imagined return | with the value after | imagined still running | really still running | gap now (m) | least gap, physics (m) | least gap, model (m) | off centre now (m) | most off centre, model (m) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for r in rows {
        let band = band_label(r.speed_band, r.group.words());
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

/// The steering rows as a Markdown table.
pub fn steer_table(rows: &[SteerRow], horizon: usize) -> String {
    let mut out = format!(
        "| speed band (m/s) | steer held {} decisions, then the policy's ({horizon} in all) | states | the policy's steer | its probability | the model's best | imagined return | with the value after | imagined still running | really still running | off centre now (m) | most off centre, model (m) |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        STEER_HELD.min(horizon)
    );
    for r in rows {
        let band = band_label(r.speed_band, r.group.words());
        out += &format!(
            "| {band} | {:+.2} | {} | {:.2} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            r.steer,
            r.states,
            r.policy_share,
            r.policy_prob.map_or("-".to_string(), |q| format!("{q:.2}")),
            r.best_share,
            r.model_return,
            r.model_return_value,
            r.model_alive,
            r.real_alive,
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
        let probe = probe_actions(
            &agent,
            &mut env,
            3,
            2,
            10,
            5,
            &[-0.5, 0.0, 0.5],
            &[-0.4, 0.0, 0.4],
        )
        .unwrap();
        let rows = probe.accel;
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
        // The toy's route never bends: one steering row per value over the same 8 states,
        // whose shares of the policy's steer and of the model's best add up to 1.
        let steer = &probe.steer;
        assert_eq!(steer.len(), 3);
        assert!(steer
            .iter()
            .all(|r| r.states == 8 && r.group == SteerGroup::All));
        let total = |f: fn(&SteerRow) -> f64| steer.iter().map(f).sum::<f64>();
        assert!((total(|r| r.policy_share) - 1.0).abs() < 1e-9);
        assert!((total(|r| r.best_share) - 1.0).abs() < 1e-9);
        // The tiny preset's policy is not binned: no probabilities.
        assert!(steer.iter().all(|r| r.policy_prob.is_none()));
        assert_eq!(steer_table(steer, 5).lines().count(), 2 + 3);
        // The physics runs every period of the held decisions: held 2 periods each, the
        // 5 decisions are 10 periods of accelerating. The states' speeds may differ a
        // little between the two probes (the posterior samples draw from libtorch's
        // generator, which other tests share); the physics is near linear in the start
        // speed over this range, so the mean speed's physics stands in for the mean.
        let once = rows[2].clone();
        agent.cfg.env.action_repeat = 2;
        let twice = probe_actions(&agent, &mut env, 3, 2, 10, 5, &[0.5], &[])
            .unwrap()
            .accel[0]
            .clone();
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

    #[test]
    fn steering_rows_split_the_bends_by_side_and_count_choices_by_hand() {
        let _torch = crate::torch_serial();
        let zeros = Tensor::zeros([3, 1], (Kind::Float, Device::Cpu));
        // State 0 taken on a straight, 1 before a bend to the left, 2 before one to the
        // right; all at 6 m/s.
        let p = Probed {
            start: State {
                h: zeros.shallow_clone(),
                z: zeros,
            },
            groups: vec![
                ProbeGroup::All,
                ProbeGroup::BendAhead,
                ProbeGroup::BendAhead,
            ],
            speeds: vec![6.0; 3],
            gaps: vec![30.0; 3],
            closings: vec![0.0; 3],
            laterals: vec![0.1, 0.8, 1.2],
            bearings: vec![0.02, 0.4, -0.3],
            policy_steer: vec![0.05, 0.0, -0.38],
            steer_probs: vec![
                vec![0.2, 0.5, 0.3],
                vec![0.1, 0.6, 0.3],
                vec![0.7, 0.2, 0.1],
            ],
            real_alive: vec![1.0, 0.0, 1.0],
        };
        let steers = [-0.4, 0.0, 0.4];
        // Imagined worth with the value after, per state: the straight best held straight,
        // the left bend best steered left, the right bend best steered right.
        let worth = [[1.0, 3.0, 2.0], [-5.0, -4.0, -1.0], [-0.5, -2.0, -3.0]];
        let imagined: Vec<Imagined> = (0..3)
            .map(|j| Imagined {
                ret: vec![j as f64; 3],
                with_value: (0..3).map(|i| worth[i][j]).collect(),
                alive: vec![0.5; 3],
                gap_min: vec![30.0; 3],
                lateral_max: vec![0.2 * j as f64; 3],
                speed_end: vec![6.0; 3],
            })
            .collect();
        let rows = steer_rows(&p, &steers, &imagined);
        assert_eq!(rows.len(), 9);
        let row = |g: SteerGroup, steer: f64| {
            rows.iter()
                .find(|r| r.group == g && r.steer == steer)
                .unwrap()
        };
        assert!(rows.iter().all(|r| r.states == 1));
        // The model's best, and the policy's steer by the nearest value (0.05 is 0,
        // -0.38 is -0.4).
        assert_eq!(row(SteerGroup::All, 0.0).best_share, 1.0);
        assert_eq!(row(SteerGroup::BendLeft, 0.4).best_share, 1.0);
        assert_eq!(row(SteerGroup::BendLeft, 0.0).best_share, 0.0);
        assert_eq!(row(SteerGroup::BendRight, -0.4).best_share, 1.0);
        assert_eq!(row(SteerGroup::All, 0.0).policy_share, 1.0);
        assert_eq!(row(SteerGroup::BendLeft, 0.0).policy_share, 1.0);
        assert_eq!(row(SteerGroup::BendRight, -0.4).policy_share, 1.0);
        assert_eq!(row(SteerGroup::BendLeft, 0.4).policy_prob, Some(0.3));
        assert_eq!(row(SteerGroup::BendRight, -0.4).policy_prob, Some(0.7));
        // Each row's means are its own state's and its own value's.
        assert_eq!(row(SteerGroup::BendLeft, 0.4).model_return_value, -1.0);
        assert_eq!(row(SteerGroup::BendRight, 0.0).model_return, 1.0);
        assert_eq!(row(SteerGroup::BendRight, 0.0).lateral_now, 1.2);
        assert_eq!(row(SteerGroup::BendLeft, 0.4).real_alive, 0.0);
        assert!((row(SteerGroup::All, 0.4).model_lateral_max - 0.4).abs() < 1e-12);
        let table = steer_table(&rows, 15);
        assert_eq!(table.lines().count(), 2 + 9);
        assert!(
            table.contains("| 4-8, bend left | +0.40 | 1 | 0.00 | 0.30 | 1.00 |"),
            "{table}"
        );
    }

    #[test]
    fn a_value_held_for_no_decision_leaves_the_policy_steering() {
        let _torch = crate::torch_serial();
        tch::manual_seed(0);
        let cfg = Config::build("tiny", Algo::Dreamerv3, &[]).unwrap();
        let agent = Agent::new(&cfg, 1, SIZE, Device::Cpu);
        let mut env = CentreEnv::default();
        let _g = tch::no_grad_guard();
        let p = probed_states(&agent, &mut env, 3, 1, 10, 5)
            .unwrap()
            .unwrap();
        // The same draws of the imagined states for every run.
        let run = |value: f64, held: usize| {
            tch::manual_seed(7);
            imagine_held(&agent, &p, 5, (0, value, held)).unwrap()
        };
        // Held for none of the decisions, the value is never used; held for some, it is.
        assert_eq!(run(-0.4, 0).lateral_max, run(0.4, 0).lateral_max);
        assert_ne!(run(-0.4, 2).lateral_max, run(0.4, 2).lateral_max);
        assert_ne!(run(0.4, 2).lateral_max, run(0.4, 5).lateral_max);
    }
}
