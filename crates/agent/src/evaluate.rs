//! Evaluation: episodes of a greedy (or sampled) policy, one after another or side by
//! side in several worlds, tallied into success and infraction rates, returns under every
//! task, distances and end causes, with each episode's end and where it happened.

use std::collections::BTreeMap;

use anyhow::Result;
use indrive_world::control::ACTION_DIM;
use indrive_world::env::Env;
use indrive_world::task::{EndCause, Task};
use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use crate::agent::{task_index, Agent};

/// Episode outcomes of an evaluation.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct EvalResult {
    pub episodes: u64,
    pub success_rate: f64,
    pub infraction_rate: f64,
    pub mean_return: f64,
    /// Mean distance driven per episode, metres (a car that never moves can still end an
    /// episode without infraction).
    pub mean_distance_m: f64,
    /// Mean return of the same episodes under every task's reward.
    pub task_returns: BTreeMap<String, f64>,
    pub end_causes: BTreeMap<String, u64>,
    /// Mean distance of the episodes that ended each way, metres: whether the successes
    /// drove or crept through their time.
    pub mean_distance_by_end_m: BTreeMap<String, f64>,
    /// The collisions by what was hit (`Collider::name`): they add up to
    /// `end_causes["collision"]`.
    pub collisions: BTreeMap<String, u64>,
    /// Stop lines crossed on red over all the episodes (an infraction in CARLA's
    /// leaderboard; in evaluations, as in the paper, it ends no episode).
    pub red_lights_run: u64,
    /// The ego's mean speed over all steps, m/s.
    pub mean_speed_m_s: f64,
    /// The share of steps closing in on the car ahead: its time to collision under
    /// `CLOSING_TTC_S`, the collision-avoidance reward's threshold.
    pub closing_share: f64,
    /// The ego's mean speed over those steps, m/s: a policy that slows for the car ahead
    /// shows it here below `mean_speed_m_s`; one that drives the same speed whatever is
    /// ahead, not.
    pub mean_speed_closing_m_s: f64,
    /// Each episode's end, in the order of the episodes (not in the JSON line: `indrive
    /// eval --ends` writes them as CSV).
    #[serde(skip)]
    pub episode_ends: Vec<EpisodeEnd>,
}

/// How and where one evaluation episode ended: its totals and what the world measured at
/// its last step (the place in the lane graph, the car's offset, heading and speed, what it
/// hit), so that ends of one kind can be told apart by where they happen (the wrong-way
/// ends of one junction, the bends a car leaves the road at).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEnd {
    /// The episode's index (its world seed is `episode_seed(seed, episode)`).
    pub episode: u64,
    pub end: EndCause,
    pub metres: f64,
    pub seconds: f64,
    pub red_lights_run: u64,
    pub last: indrive_world::env::StepInfo,
}

impl EpisodeEnd {
    pub const CSV_HEADER: &'static str = "episode,end,metres,seconds,road,lane,s_m,\
         lateral_offset_m,heading_error_deg,speed_m_s,route_progress_m,red_lights_run,collision";

    /// One CSV row under `CSV_HEADER` (the heading error in degrees, for reading).
    pub fn csv_row(&self) -> String {
        let i = &self.last;
        format!(
            "{},{},{:.1},{:.1},{},{},{:.1},{:.2},{:.1},{:.2},{:.1},{},{}",
            self.episode,
            self.end.name(),
            self.metres,
            self.seconds,
            i.road,
            i.lane,
            i.s,
            i.lateral_offset,
            i.heading_error.to_degrees(),
            i.speed,
            i.route_progress,
            self.red_lights_run,
            i.collision.map_or("", |c| c.name()),
        )
    }
}

/// Seconds to collision with the car ahead under which a step counts as closing in on it:
/// the collision-avoidance reward's default threshold (`RewardParams::ttc_threshold`).
pub const CLOSING_TTC_S: f64 = 2.0;

/// What evaluation episodes add up to: returns under every task, distance, end causes.
#[derive(Default)]
pub(crate) struct Tally {
    totals: [f64; 3],
    distance: f64,
    pub(crate) end_causes: BTreeMap<String, u64>,
    /// The running episode in each world evaluated side by side.
    running: Vec<RunningEpisode>,
    ends: Vec<EpisodeEnd>,
    distance_by_end: BTreeMap<String, f64>,
    collisions: BTreeMap<String, u64>,
    pub(crate) red_lights_run: u64,
    steps: u64,
    /// Control periods of DT the steps covered (a decision covers k under a repeat of k).
    periods: u64,
    closing_steps: u64,
    closing_speed: f64,
}

/// What a tally keeps of the episode a world is running.
#[derive(Default, Clone)]
struct RunningEpisode {
    metres: f64,
    periods: u64,
    red_lights_run: u64,
}

impl Tally {
    /// One step of the episode running in world `lane`; `episode` is its index where its
    /// end is to be kept (evaluations), None where only the counts are (the training log).
    pub(crate) fn add(
        &mut self,
        lane: usize,
        episode: Option<u64>,
        step: &indrive_world::env::Step,
    ) {
        for t in Task::ALL {
            self.totals[task_index(t)] += step.rewards.get(t);
        }
        // The world measures the distance itself: the speed at the decision times DT
        // would count one period of the k an action repeat runs.
        let metres = step.info.distance;
        self.distance += metres;
        self.periods += step.info.periods as u64;
        if self.running.len() <= lane {
            self.running.resize(lane + 1, RunningEpisode::default());
        }
        let run = &mut self.running[lane];
        run.metres += metres;
        run.periods += step.info.periods as u64;
        run.red_lights_run += step.info.ran_red_light as u64;
        if let Some(end) = step.end {
            let run = std::mem::take(run);
            let name = end.name().to_string();
            *self.distance_by_end.entry(name.clone()).or_default() += run.metres;
            *self.end_causes.entry(name).or_default() += 1;
            if let Some(episode) = episode {
                self.ends.push(EpisodeEnd {
                    episode,
                    end,
                    metres: run.metres,
                    seconds: run.periods as f64 * indrive_world::env::DT,
                    red_lights_run: run.red_lights_run,
                    last: step.info,
                });
            }
        }
        self.red_lights_run += step.info.ran_red_light as u64;
        self.steps += 1;
        if step.info.time_to_collision < CLOSING_TTC_S {
            self.closing_steps += 1;
            self.closing_speed += step.info.speed;
        }
        if let Some(with) = step.info.collision {
            *self.collisions.entry(with.name().to_string()).or_default() += 1;
        }
    }

    fn result(mut self, task: Task, episodes: u64) -> EvalResult {
        let n = episodes.max(1) as f64;
        self.ends.sort_by_key(|e| e.episode);
        let count = |c: EndCause| *self.end_causes.get(c.name()).unwrap_or(&0);
        let inf: u64 = EndCause::ALL
            .iter()
            .filter(|c| c.is_infraction())
            .map(|&c| count(c))
            .sum();
        EvalResult {
            episodes,
            success_rate: count(EndCause::Success) as f64 / n * 100.0,
            infraction_rate: inf as f64 / n * 100.0,
            mean_return: self.totals[task_index(task)] / n,
            mean_distance_m: self.distance / n,
            task_returns: Task::ALL
                .iter()
                .map(|&t| (t.short().to_string(), self.totals[task_index(t)] / n))
                .collect(),
            mean_distance_by_end_m: self
                .distance_by_end
                .iter()
                .map(|(k, d)| (k.clone(), d / self.end_causes[k].max(1) as f64))
                .collect(),
            end_causes: self.end_causes,
            collisions: self.collisions,
            red_lights_run: self.red_lights_run,
            mean_speed_m_s: self.distance / (self.periods.max(1) as f64 * indrive_world::env::DT),
            closing_share: self.closing_steps as f64 / self.steps.max(1) as f64,
            mean_speed_closing_m_s: self.closing_speed / self.closing_steps.max(1) as f64,
            episode_ends: self.ends,
        }
    }
}

/// The world seed of evaluation episode `ep`: the same scenarios however the episodes are
/// run, one after another or side by side.
pub(crate) fn episode_seed(seed: u64, ep: u64) -> u64 {
    seed.wrapping_mul(1_000_033).wrapping_add(ep)
}

/// Runs `episodes` episodes of `env` with the greedy policy; `record` sees the world
/// after each step with the number of its episode (for videos).
pub fn evaluate<E: Env + ?Sized>(
    agent: &Agent,
    env: &mut E,
    task: Task,
    episodes: u64,
    seed: u64,
    record: &mut dyn FnMut(u64, &E),
) -> Result<EvalResult> {
    let mut tally = Tally::default();
    let controls = agent.controls();
    for ep in 0..episodes {
        tch::manual_seed((seed.wrapping_mul(31).wrapping_add(ep)) as i64);
        let mut obs = env.reset(episode_seed(seed, ep));
        let mut state = agent.wm.initial(1);
        let mut prev = Tensor::zeros([1, ACTION_DIM], (Kind::Float, agent.device));
        let mut first = true;
        for decision in 0.. {
            let (s, a) = agent.act(
                &state,
                &prev,
                std::slice::from_ref(&obs),
                &[first],
                true,
                decision,
            );
            let av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu))?;
            let step = env.step(&controls.action(&av, &obs.vector))?;
            record(ep, &*env);
            tally.add(0, Some(ep), &step);
            state = s;
            prev = a;
            first = false;
            obs = step.obs;
            if step.end.is_some() {
                break;
            }
        }
    }
    Ok(tally.result(task, episodes))
}

/// How many worlds an evaluation runs side by side at most.
pub const EVAL_WORLDS: u64 = 16;

/// The episodes of `evaluate` (the same worlds and seeds; the greedy policy when `greedy`,
/// its samples otherwise), run side by side
/// in `envs`, one episode per world at a time, the policy acting for all of them in one
/// batch: with 5 to 50 episodes this is several times faster than one after another,
/// where a batch of one spends most of its time starting threads. The latent samples
/// differ from `evaluate`'s (one generator draws for the batch), so the two agree on the
/// scenarios, not step for step. `record` sees each episode's world after each of its
/// steps, with the episode's number (a video of episode `k` keeps the calls with `k`).
pub fn evaluate_side_by_side<E: Env + Send + ?Sized>(
    agent: &Agent,
    envs: &mut [Box<E>],
    task: Task,
    episodes: u64,
    seed: u64,
    greedy: bool,
    record: &mut dyn FnMut(u64, &E),
) -> Result<EvalResult> {
    let lanes = envs.len().min(episodes as usize);
    let mut tally = Tally::default();
    if lanes == 0 {
        return Ok(tally.result(task, episodes));
    }
    let device = agent.device;
    let controls = agent.controls();
    tch::manual_seed(seed.wrapping_mul(31) as i64);
    let mut next_episode = 0u64;
    // Each lane runs an episode until it ends, then takes the next one left; a lane with
    // none left idles (its world is not stepped, its row of the batch is ignored).
    let mut running = vec![true; lanes];
    let mut obs = Vec::with_capacity(lanes);
    let mut episode_on = Vec::with_capacity(lanes);
    for env in envs.iter_mut().take(lanes) {
        obs.push(env.reset(episode_seed(seed, next_episode)));
        episode_on.push(next_episode);
        next_episode += 1;
    }
    let mut first = vec![true; lanes];
    let mut state = agent.wm.initial(lanes as i64);
    let mut prev = Tensor::zeros([lanes as i64, ACTION_DIM], (Kind::Float, device));
    // Choices held over decisions are counted in the batch's steps (every lane's episode
    // chooses at its first decision whatever the count).
    let mut decision = 0u64;
    while running.iter().any(|&r| r) {
        let (s, a) = agent.act(&state, &prev, &obs, &first, greedy, decision);
        decision += 1;
        let av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu))?;
        let steps: Vec<_> = envs
            .par_iter_mut()
            .take(lanes)
            .enumerate()
            .map(|(lane, e)| {
                running[lane].then(|| {
                    let a = &av[lane * ACTION_DIM as usize..][..ACTION_DIM as usize];
                    e.step(&controls.action(a, &obs[lane].vector))
                })
            })
            .collect();
        for (lane, step) in steps.into_iter().enumerate() {
            let Some(step) = step else { continue };
            let step = step?;
            record(episode_on[lane], &envs[lane]);
            first[lane] = false;
            tally.add(lane, Some(episode_on[lane]), &step);
            obs[lane] = step.obs;
            if step.end.is_some() {
                if next_episode < episodes {
                    obs[lane] = envs[lane].reset(episode_seed(seed, next_episode));
                    episode_on[lane] = next_episode;
                    next_episode += 1;
                    first[lane] = true;
                } else {
                    running[lane] = false;
                }
            }
        }
        state = s;
        let keep: Vec<f32> = first.iter().map(|&f| if f { 0.0 } else { 1.0 }).collect();
        prev = &a * Tensor::from_slice(&keep).to_device(device).unsqueeze(-1);
    }
    Ok(tally.result(task, episodes))
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use indrive_world::env::{
        padded_vector, Action, Collider, EnvError, ObsSpec, Observation, Step, StepInfo, VECTOR,
    };
    use indrive_world::sensor::classes::NUM_CLASSES;
    use indrive_world::task::TaskRewards;

    use super::*;
    use crate::config::Config;

    /// A world whose episodes do not depend on the actions: seed s lasts 2 + s % 7 steps,
    /// pays 1 + s % 3 per step, drives 1 m/s and ends in success for even seeds, off the
    /// road for odd ones. It writes down every seed it is reset with.
    struct Scripted {
        seed: u64,
        t: u64,
        seeds: Arc<Mutex<Vec<u64>>>,
    }

    impl Env for Scripted {
        fn spec(&self) -> ObsSpec {
            ObsSpec {
                frames: 1,
                size: 16,
                classes: NUM_CLASSES,
                vector: VECTOR,
            }
        }
        fn reset(&mut self, seed: u64) -> Observation {
            self.seeds.lock().unwrap().push(seed);
            (self.seed, self.t) = (seed, 0);
            Observation {
                bev: vec![1; 256],
                vector: padded_vector(&[1.0]),
            }
        }
        fn step(&mut self, _: &Action) -> Result<Step, EnvError> {
            self.t += 1;
            // 5 m/s, but 2.5 m/s at the second step. Each step is a decision of two control
            // periods, as under an action repeat of 2, but the last, which the episode's
            // end cuts to one: 1 m (0.5 m at the second) and 0.5 m (0.25 m), which add up
            // exactly in any order.
            let speed = if self.t == 2 { 2.5 } else { 5.0 };
            let done = self.t >= 2 + self.seed % 7;
            let periods = if done { 1 } else { 2 };
            let r = 1.0 + (self.seed % 3) as f64;
            let end = done.then_some(if self.seed.is_multiple_of(2) {
                EndCause::Success
            } else if self.seed.is_multiple_of(3) {
                EndCause::Collision
            } else {
                EndCause::OffRoad
            });
            Ok(Step {
                obs: Observation {
                    bev: vec![1; 256],
                    vector: padded_vector(&[speed as f32]),
                },
                rewards: TaskRewards {
                    lf: r,
                    ca: 0.0,
                    lfca: r,
                },
                terminated: end.is_some_and(|e| e != EndCause::Success),
                truncated: end == Some(EndCause::Success),
                end,
                info: StepInfo {
                    collision: (end == Some(EndCause::Collision)).then_some(Collider::Ahead),
                    // Each episode runs one red light, at its first step.
                    ran_red_light: self.t == 1,
                    // and closes in on the car ahead at its second, slower.
                    speed,
                    distance: speed / 10.0 * periods as f64,
                    periods,
                    time_to_collision: if self.t == 2 { 1.5 } else { f64::INFINITY },
                    // Where it is: the episode's seed as its road, its step as s.
                    road: self.seed as i64,
                    s: self.t as f64,
                    ..StepInfo::default()
                },
            })
        }
    }

    #[test]
    fn episodes_side_by_side_are_the_same_episodes_as_one_after_another() {
        let _torch = crate::torch_serial();
        let cfg = Config::build("tiny", crate::config::Algo::Dreamerv3, &[]).unwrap();
        let agent = Agent::new(&cfg, 1, 16, Device::Cpu);
        let seeds = Arc::new(Mutex::new(Vec::new()));
        let world = || Scripted {
            seed: 0,
            t: 0,
            seeds: Arc::clone(&seeds),
        };
        let (episodes, seed) = (7, 5);
        // Every step of every episode is recorded under its episode's number: seed s
        // drives 2 + s % 7 steps (below).
        let steps_of = |k: u64| 2 + episode_seed(seed, k) % 7;
        let mut recorded = BTreeMap::new();
        let one = evaluate(
            &agent,
            &mut world(),
            Task::LaneFollowing,
            episodes,
            seed,
            &mut |ep, _| *recorded.entry(ep).or_insert(0) += 1,
        )
        .unwrap();
        assert_eq!(recorded, (0..episodes).map(|k| (k, steps_of(k))).collect());
        let mut want = std::mem::take(&mut *seeds.lock().unwrap());
        want.sort();
        assert_eq!(one.end_causes.values().sum::<u64>(), episodes);
        // By hand: seed s drives 2 + s % 7 steps of two periods each but the last, of one,
        // at 2.5 m/s in the second step and 5 m/s in the others (DT is 0.1 s), and ends in
        // success when even.
        let mut by_end: BTreeMap<String, (f64, f64)> = BTreeMap::new();
        let (mut metres, mut periods) = (0.0, 0);
        let mut ends = Vec::new();
        for &s in &want {
            let end = match (s % 2, s % 3) {
                (0, _) => "success",
                (_, 0) => "collision",
                _ => "off_road",
            };
            let n = 2 + s % 7;
            let mut d = 0.0;
            for t in 1..=n {
                let k = if t == n { 1 } else { 2 };
                d += if t == 2 { 0.25 } else { 0.5 } * k as f64;
                periods += k;
            }
            metres += d;
            let e = by_end.entry(end.into()).or_default();
            (e.0, e.1) = (e.0 + d, e.1 + 1.0);
            // Seconds: the periods of this episode, two per step but the last.
            let seconds = (2 * n - 1) as f64 * 0.1;
            ends.push((
                s - episode_seed(seed, 0),
                end,
                d,
                seconds,
                s as i64,
                n as f64,
            ));
        }
        // Each episode's end, in the order of the episodes, with the last step's place.
        let got: Vec<_> = one
            .episode_ends
            .iter()
            .map(|e| {
                (
                    e.episode,
                    e.end.name(),
                    e.metres,
                    e.seconds,
                    e.last.road,
                    e.last.s,
                )
            })
            .collect();
        assert_eq!(got.len(), ends.len());
        for (g, w) in got.iter().zip(&ends) {
            assert_eq!((g.0, g.1, g.4, g.5), (w.0, w.1, w.4, w.5));
            assert!(
                (g.2 - w.2).abs() < 1e-9 && (g.3 - w.3).abs() < 1e-9,
                "{g:?} {w:?}"
            );
        }
        for e in &one.episode_ends {
            assert_eq!(e.red_lights_run, 1, "{e:?}");
            let hit = e.end == EndCause::Collision;
            assert_eq!(e.last.collision, hit.then_some(Collider::Ahead), "{e:?}");
        }
        let row = one.episode_ends[0].csv_row();
        assert_eq!(
            row.split(',').count(),
            EpisodeEnd::CSV_HEADER.split(',').count(),
            "{row}"
        );
        assert!(
            (one.mean_distance_m - metres / episodes as f64).abs() < 1e-9,
            "{} m",
            one.mean_distance_m
        );
        assert_eq!(one.mean_distance_by_end_m.len(), by_end.len());
        let collided = by_end.get("collision").map_or(0.0, |e| e.1) as u64;
        assert!(collided > 0, "the seeds {want:?} hit nothing");
        assert_eq!(
            one.collisions,
            BTreeMap::from([("car ahead".to_string(), collided)])
        );
        assert_eq!(one.red_lights_run, episodes);
        // Every episode has a second step (at 2.5 m/s, closing in); the others go 5 m/s.
        let steps: u64 = want.iter().map(|s| 2 + s % 7).sum();
        let closing = episodes as f64 / steps as f64;
        assert!(
            (one.closing_share - closing).abs() < 1e-12,
            "{}",
            one.closing_share
        );
        assert!((one.mean_speed_closing_m_s - 2.5).abs() < 1e-12);
        // Over time, not over decisions: the distance over the periods.
        let mean = metres / (periods as f64 * 0.1);
        assert!((mean - 2.5 * closing - 5.0 * (1.0 - closing)).abs() > 1e-3);
        assert!(
            (one.mean_speed_m_s - mean).abs() < 1e-12,
            "{}",
            one.mean_speed_m_s
        );
        assert_eq!(
            CLOSING_TTC_S,
            indrive_world::task::RewardParams::default().ttc_threshold
        );
        for (end, (d, n)) in &by_end {
            let got = one.mean_distance_by_end_m[end];
            assert!((got - d / n).abs() < 1e-9, "{end}: {got} against {}", d / n);
        }
        // Fewer worlds than episodes (worlds take the next episode), as many, and more.
        for lanes in [1, 3, 7, 9] {
            let mut envs: Vec<Box<Scripted>> = (0..lanes).map(|_| Box::new(world())).collect();
            let mut recorded = BTreeMap::new();
            let many = evaluate_side_by_side(
                &agent,
                &mut envs,
                Task::LaneFollowing,
                episodes,
                seed,
                true,
                &mut |ep, _| *recorded.entry(ep).or_insert(0) += 1,
            )
            .unwrap();
            let mut got = std::mem::take(&mut *seeds.lock().unwrap());
            got.sort();
            assert_eq!(got, want, "{lanes} worlds ran other episodes");
            assert_eq!(many.end_causes, one.end_causes, "{lanes} worlds");
            assert_eq!(many.episode_ends, one.episode_ends, "{lanes} worlds");
            assert_eq!(many.collisions, one.collisions, "{lanes} worlds");
            assert_eq!(many.red_lights_run, episodes, "{lanes} worlds");
            assert_eq!(many.closing_share, one.closing_share, "{lanes} worlds");
            assert_eq!(many.mean_speed_m_s, one.mean_speed_m_s, "{lanes} worlds");
            assert_eq!(many.mean_return, one.mean_return, "{lanes} worlds");
            assert_eq!(many.mean_distance_m, one.mean_distance_m, "{lanes} worlds");
            for (end, d) in &one.mean_distance_by_end_m {
                let got = many.mean_distance_by_end_m[end];
                assert!(
                    (got - d).abs() < 1e-9,
                    "{lanes} worlds, {end}: {got} against {d}"
                );
            }
            assert_eq!(many.success_rate, one.success_rate, "{lanes} worlds");
            assert_eq!(many.task_returns, one.task_returns, "{lanes} worlds");
            // Every episode is recorded under its own number, every one of its steps,
            // whichever world ran it.
            let want_recorded: BTreeMap<u64, u64> =
                (0..episodes).map(|k| (k, steps_of(k))).collect();
            assert_eq!(recorded, want_recorded, "{lanes} worlds");
        }
    }
}
