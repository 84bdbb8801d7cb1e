//! The training loop: vectorised interaction, replay, updates at a train ratio after a
//! prefill, periodic evaluation, progress, metrics (JSONL and TensorBoard), atomic
//! checkpoints every N minutes and on Ctrl-C, and `resume` that continues where it stopped.
//!
//! Randomness is a function of the counters: torch is seeded from (seed, env step) before
//! acting and from (seed, update) before updating, replay sampling likewise, so a resumed
//! run draws what the uninterrupted one would have. Worlds restart with fresh episodes on
//! resume (their inner state is not part of a checkpoint).

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indrive_world::env::{slot, Action, Env, Observation, VECTOR};
use indrive_world::sensor::classes::NUM_CLASSES;
use indrive_world::task::{EndCause, Task};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use crate::behavior::{
    standing_steer_penalty, steer_change_penalty, steering_penalty, task_head_reward, ActorCritic,
    EarlierSteps, ReplayTargets,
};
use crate::bursts::{Bursts, DriveOffs};
use crate::config::{Config, WorldModelMode};
use crate::curiosity::Curiosity;
use crate::nn::optim::Adam;
use crate::replay::{Replay, Stored};
use crate::tb::EventWriter;
use crate::world_model::{Batch, Shapes, State, WorldModel};

/// Actions of the policy: steer and acceleration (throttle when positive, brake when not).
pub const ACTION_DIM: i64 = 2;

pub use crate::control::to_env_action;

fn task_index(task: Task) -> usize {
    match task {
        Task::LaneFollowing => 0,
        Task::CollisionAvoidance => 1,
        Task::Both => 2,
    }
}

/// Phase 1's extra parts: the intrinsic signal (the disagreement ensemble, or RND / ICM)
/// and the exploration actor-critic.
pub struct Explorer {
    pub curiosity: Box<dyn Curiosity>,
    pub ac: ActorCritic,
}

/// World model and actor-critic together (and, exploring, the explorer), with what turns
/// observations into tensors.
pub struct Agent {
    pub cfg: Config,
    pub device: Device,
    pub wm: WorldModel,
    /// The task actor-critic (on the reward head).
    pub ac: ActorCritic,
    pub explorer: Option<Explorer>,
    /// Act with the exploration policy (when there is one) instead of the task policy.
    pub act_explore: bool,
    /// Adapting with the world model frozen: the optimiser of the reward head alone.
    pub head_opt: Option<Adam>,
    frames: i64,
    size: i64,
}

impl Agent {
    pub fn new(cfg: &Config, frames: usize, size: usize, device: Device) -> Self {
        let shapes = Shapes {
            image_channels: frames as i64 * NUM_CLASSES as i64,
            image_size: size as i64,
            vector: VECTOR as i64,
            action: ACTION_DIM,
        };
        let wm = WorldModel::new(&cfg.model, &cfg.optim, shapes, device);
        let ac = ActorCritic::new(
            &cfg.model,
            &cfg.actor_critic,
            &cfg.optim,
            ACTION_DIM,
            device,
        );
        Agent {
            cfg: cfg.clone(),
            device,
            wm,
            ac,
            explorer: None,
            act_explore: false,
            head_opt: None,
            frames: frames as i64,
            size: size as i64,
        }
    }

    /// Adds the explorer and acts with it.
    pub fn with_explorer(mut self) -> Self {
        let seed = seed_of(self.cfg.train.seed, 6, 0);
        let curiosity = crate::curiosity::build(
            &self.cfg.model,
            &self.cfg.explore,
            ACTION_DIM,
            seed,
            self.device,
        );
        let ac = ActorCritic::new(
            &self.cfg.model,
            &self.cfg.actor_critic,
            &self.cfg.optim,
            ACTION_DIM,
            self.device,
        );
        self.explorer = Some(Explorer { curiosity, ac });
        self.act_explore = true;
        self
    }

    /// Adapts with the world model frozen: only the reward head (and the actor-critic)
    /// learn from here on.
    pub fn freeze_world_model(&mut self) {
        let o = &self.cfg.optim;
        self.head_opt = Some(Adam::new(
            self.wm.reward_params(),
            o.model_lr,
            o.model_eps,
            o.model_clip,
        ));
    }

    /// How its actions reach the world: the pedals, or target speeds under a cruise
    /// control (`env.cruise_speed`).
    pub fn controls(&self) -> crate::control::Controls {
        crate::control::Controls {
            cruise: self.cfg.env.cruise_speed,
            steer_rate: self.cfg.env.steer_rate,
            steer_limit: self.cfg.env.steer_limit,
            ..crate::control::Controls::pedals()
        }
    }

    fn acting(&self) -> &ActorCritic {
        match (&self.explorer, self.act_explore) {
            (Some(x), true) => &x.ac,
            _ => &self.ac,
        }
    }

    /// Class ids [N * frames * S * S] to one-hot images [N, frames * classes, S, S].
    fn images(&self, ids: &[u8], n: i64) -> Tensor {
        let (k, s, c) = (self.frames, self.size, NUM_CLASSES as i64);
        Tensor::from_slice(ids)
            .to_device(self.device)
            .to_kind(Kind::Int64)
            .onehot(c)
            .reshape([n, k, s, s, c])
            .permute([0, 1, 4, 2, 3])
            .reshape([n, k * c, s, s])
    }

    /// One policy step for every world: posterior update from the observation, then an
    /// action (a sample, or the mode when `greedy`), with the dimensions held at
    /// `decision` (`actor_critic.action_hold`) taken from `prev` except where `first`.
    /// Returns the new state and actions.
    pub fn act(
        &self,
        state: &State,
        prev: &Tensor,
        obs: &[Observation],
        first: &[bool],
        greedy: bool,
        decision: u64,
    ) -> (State, Tensor) {
        let _g = tch::no_grad_guard();
        let n = obs.len() as i64;
        let ids: Vec<u8> = obs.iter().flat_map(|o| o.bev.iter().copied()).collect();
        let vec: Vec<f32> = obs.iter().flat_map(|o| o.vector).collect();
        let image = self.images(&ids, n).unsqueeze(1);
        let vector = Tensor::from_slice(&vec)
            .to_device(self.device)
            .reshape([n, 1, VECTOR as i64]);
        let embed = self.wm.encode(&image, &vector).squeeze_dim(1);
        let f: Vec<f32> = first.iter().map(|&b| b as u8 as f32).collect();
        let first = Tensor::from_slice(&f).to_device(self.device);
        let (s, _) = self.wm.obs_step(state, prev, &embed, &first);
        let pi = self.acting().policy(&s.feat());
        let a = if greedy {
            pi.mode()
        } else {
            pi.rsample().clamp(-1.0, 1.0)
        };
        let hold = &self.acting().hold;
        let a = if hold.is_active() {
            hold.apply(&a, prev, Some(&first), decision)
        } else {
            a
        };
        (s, a)
    }

    /// Every variable and optimiser state, named for a checkpoint.
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        let mut stores = vec![
            ("wm", &self.wm.vs),
            ("ac", &self.ac.vs),
            ("slow", &self.ac.slow_vs),
        ];
        if let Some(x) = &self.explorer {
            stores.extend([
                ("ens", x.curiosity.vs()),
                ("xac", &x.ac.vs),
                ("xslow", &x.ac.slow_vs),
            ]);
        }
        for (prefix, vs) in stores {
            for (k, t) in vs.variables() {
                out.push((format!("{prefix}/{k}"), t.detach()));
            }
        }
        out.extend(self.wm.opt.state("opt_wm"));
        if let Some(h) = &self.head_opt {
            out.extend(h.state("opt_head"));
        }
        let mut acs = vec![("", &self.ac)];
        if let Some(x) = &self.explorer {
            out.extend(x.curiosity.opt().state("opt_ens"));
            acs.push(("x", &x.ac));
        }
        for (p, ac) in acs {
            out.extend(ac.opt_actor.state(&format!("opt_{p}actor")));
            out.extend(ac.opt_critic.state(&format!("opt_{p}critic")));
            out.push((
                format!("{p}norm"),
                Tensor::from_slice(&[ac.norm.low, ac.norm.high]),
            ));
            out.push((
                format!("{p}ac_updates"),
                Tensor::from_slice(&[ac.updates as i64]),
            ));
            if ac.entropy_floor.is_active() {
                out.push((
                    format!("{p}entropy_log_alpha"),
                    Tensor::from_slice(ac.entropy_floor.log_alphas()),
                ));
            }
        }
        out
    }

    /// Restores what `named_tensors` saved.
    pub fn load_tensors(&mut self, named: &HashMap<String, Tensor>, origin: &str) -> Result<()> {
        let _g = tch::no_grad_guard();
        let e = |m: String| anyhow::anyhow!("{origin}: {m}");
        let load_vars = |prefix: &str, vs: &tch::nn::VarStore| load_vars(named, origin, prefix, vs);
        let load_ac = |ac: &mut ActorCritic, p: &str| -> Result<()> {
            ac.opt_actor
                .load_state(&format!("opt_{p}actor"), named)
                .map_err(e)?;
            ac.opt_critic
                .load_state(&format!("opt_{p}critic"), named)
                .map_err(e)?;
            let key = format!("{p}norm");
            let norm = named
                .get(&key)
                .with_context(|| format!("{origin}: {key} is missing"))?;
            let v =
                Vec::<f64>::try_from(norm.to_kind(Kind::Double)).map_err(|x| e(x.to_string()))?;
            (ac.norm.low, ac.norm.high) = (v[0], v[1]);
            let key = format!("{p}ac_updates");
            let u = named
                .get(&key)
                .with_context(|| format!("{origin}: {key} is missing"))?;
            ac.updates = i64::try_from(u.get(0)).map_err(|x| e(x.to_string()))? as u64;
            if ac.entropy_floor.is_active() {
                let key = format!("{p}entropy_log_alpha");
                let t = named.get(&key).with_context(|| {
                    format!("{origin}: {key} is missing (a checkpoint from a run without actor_critic.entropy_floor)")
                })?;
                let v =
                    Vec::<f64>::try_from(t.to_kind(Kind::Double)).map_err(|x| e(x.to_string()))?;
                ac.entropy_floor.set_log_alphas(&v).map_err(e)?;
            }
            Ok(())
        };
        load_vars("wm", &self.wm.vs)?;
        load_vars("ac", &self.ac.vs)?;
        load_vars("slow", &self.ac.slow_vs)?;
        self.wm.opt.load_state("opt_wm", named).map_err(e)?;
        if let Some(h) = self.head_opt.as_mut() {
            h.load_state("opt_head", named).map_err(e)?;
        }
        load_ac(&mut self.ac, "")?;
        if let Some(x) = self.explorer.as_mut() {
            load_vars("ens", x.curiosity.vs())?;
            load_vars("xac", &x.ac.vs)?;
            load_vars("xslow", &x.ac.slow_vs)?;
            x.curiosity
                .opt_mut()
                .load_state("opt_ens", named)
                .map_err(e)?;
            load_ac(&mut x.ac, "x")?;
        }
        Ok(())
    }
}

/// Copies the variables `prefix/NAME` of a checkpoint into `vs`; every one must be there
/// with the model's shape.
fn load_vars(
    named: &HashMap<String, Tensor>,
    origin: &str,
    prefix: &str,
    vs: &tch::nn::VarStore,
) -> Result<()> {
    let _g = tch::no_grad_guard();
    for (k, mut t) in vs.variables() {
        let key = format!("{prefix}/{k}");
        let src = named
            .get(&key)
            .with_context(|| format!("{origin}: {key} is missing"))?;
        if src.size() != t.size() {
            bail!(
                "{origin}: {key} has shape {:?}, the model wants {:?}",
                src.size(),
                t.size()
            );
        }
        t.copy_(src);
    }
    Ok(())
}

/// A run's configuration: the config.toml that `train` wrote in its --logdir.
pub fn read_run_config(dir: &Path) -> Result<Config> {
    let p = dir.join("config.toml");
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let cfg: Config =
        toml::from_str(&text).with_context(|| format!("{}: not a configuration", p.display()))?;
    cfg.check()?;
    Ok(cfg)
}

/// Reads a checkpoint written by `train`.
pub fn read_checkpoint(path: &Path) -> Result<HashMap<String, Tensor>> {
    Ok(Tensor::read_safetensors(path)
        .with_context(|| format!("reading {}", path.display()))?
        .into_iter()
        .collect())
}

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
struct Tally {
    totals: [f64; 3],
    distance: f64,
    end_causes: BTreeMap<String, u64>,
    /// The running episode in each world evaluated side by side.
    running: Vec<RunningEpisode>,
    ends: Vec<EpisodeEnd>,
    distance_by_end: BTreeMap<String, f64>,
    collisions: BTreeMap<String, u64>,
    red_lights_run: u64,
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
    fn add(&mut self, lane: usize, episode: Option<u64>, step: &indrive_world::env::Step) {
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
fn episode_seed(seed: u64, ep: u64) -> u64 {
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

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub task: Task,
    /// Total environment steps to reach (a resumed run continues up to it).
    pub steps: u64,
    pub logdir: PathBuf,
    pub resume: bool,
    pub progress: bool,
    /// Phase 1: act with the exploration policy on the intrinsic reward; the task
    /// actor-critic (if configured) learns in imagination beside it.
    pub explore: bool,
    /// Adaptation: the exploration run (its --logdir) whose world model and task
    /// actor-critic this run starts from; `cfg.adapt` says what stays frozen and how many
    /// updates on that run's replay come before the first task step. Pass it on resume too.
    pub init: Option<PathBuf>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub env_steps: u64,
    pub updates: u64,
    pub resumed_from_step: u64,
    pub seconds: f64,
    pub recent_return: f64,
    pub eval: Option<EvalResult>,
}

/// What a world is made for: training episodes may end where evaluations go on
/// (`env.red_light_ends`); evaluations always keep the paper's episode ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorldUse {
    Training,
    Evaluation,
}

/// A factory of worlds: the learner knows the Env trait, not what is behind it.
pub type MakeEnv<'a> = dyn Fn(WorldUse) -> Result<Box<dyn Env + Send>> + Sync + 'a;

/// Resident and peak resident memory of this process in MiB (Linux: /proc/self/status).
pub fn resident_memory_mb() -> Option<(f64, f64)> {
    Some((proc_status_mb("VmRSS:")?, proc_status_mb("VmHWM:")?))
}

/// One memory field of /proc/self/status (`"VmRSS:"`, `"RssAnon:"`, ...) in MiB (Linux).
pub fn proc_status_mb(name: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(name))?;
    let kb: f64 = line[name.len()..]
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

fn checkpoint_path(logdir: &Path) -> PathBuf {
    logdir.join("checkpoint.safetensors")
}

fn save_checkpoint(
    agent: &Agent,
    counters: [i64; 3],
    replay: &Replay,
    logdir: &Path,
) -> Result<()> {
    replay.flush()?;
    let mut named = agent.named_tensors();
    named.push(("counters".into(), Tensor::from_slice(&counters)));
    let path = checkpoint_path(logdir);
    let tmp = logdir.join(".checkpoint.safetensors.tmp");
    Tensor::write_safetensors(&named, &tmp)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::File::open(&tmp)?.sync_all()?;
    std::fs::rename(&tmp, &path)?;
    Ok(())
}

fn seed_of(base: u64, salt: u64, k: u64) -> i64 {
    (base.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ k) as i64
        & i64::MAX
}

/// The random actions of the prefill at `decision` for `n` worlds, uniform in [-1, 1]:
/// torch's draw of the step when `hold` is 1 (DreamerV3's prefill), else one draw per
/// world kept for `hold` decisions in a row. A held draw is seeded by its block's number
/// alone, so a prefill resumed midway goes on with the draws it would have made.
fn prefill_actions(seed: u64, decision: u64, hold: u64, n: usize, device: Device) -> Tensor {
    if hold <= 1 {
        return Tensor::rand([n as i64, ACTION_DIM], (Kind::Float, device)) * 2.0 - 1.0;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed_of(seed, 3, decision / hold) as u64);
    let draws: Vec<f32> = (0..n * ACTION_DIM as usize)
        .map(|_| rand::Rng::gen_range(&mut rng, -1.0f32..=1.0))
        .collect();
    Tensor::from_slice(&draws)
        .reshape([n as i64, ACTION_DIM])
        .to_device(device)
}

/// Exploration bursts on one action dimension.
struct HeldBursts {
    bursts: Bursts,
    dim: usize,
}

/// Puts the held value of every world in a burst at `decision` into its action in `av`
/// ([world][dimension], flat), as drawn (the caller snaps it); whether any was.
fn hold_bursts(av: &mut [f32], held: &HeldBursts, decision: u64) -> bool {
    let mut any = false;
    for (world, action) in av.chunks_mut(ACTION_DIM as usize).enumerate() {
        if let Some(v) = held.bursts.value(world, decision) {
            action[held.dim] = v;
            any = true;
        }
    }
    any
}

/// Puts a drawn forward value into the speed dimension of every world in `av` whose car
/// stands (`DriveOffs`) where the speed is chosen at `decision` (by `hold`, or a new
/// episode's first decision); whether any was. `guided` counts each world's decisions
/// its drive-off still steers (`steer_drive_offs`) and still holds its speed
/// (`hold_drive_off_speeds`): their counts from a drive-off on, none from a new episode
/// on.
fn drive_off(
    av: &mut [f32],
    offs: &DriveOffs,
    hold: &crate::hold::ActionHold,
    obs: &[Observation],
    first: &[bool],
    decision: u64,
    guided: &mut Guided,
) -> bool {
    let mut any = false;
    let chosen = hold.chooses(1, decision);
    for (world, action) in av.chunks_mut(ACTION_DIM as usize).enumerate() {
        if first[world] {
            guided.left[world] = 0;
            guided.speed_left[world] = 0;
        }
        if !(chosen || first[world]) {
            continue;
        }
        if let Some(v) = offs.value(world, decision, obs[world].vector[slot::SPEED]) {
            action[1] = v;
            guided.left[world] = guided.decisions;
            guided.speed[world] = v;
            guided.speed_left[world] = guided.speed_decisions;
            any = true;
        }
    }
    any
}

/// The drive-offs' steered decisions (`train.driveoff_steer`): how many each world's
/// drive-off still steers, and how many a new one does; and their held speeds
/// (`train.driveoff_hold`): each world's drawn value, how many decisions it still holds
/// it, and how many a new one does.
#[derive(Debug, Clone, PartialEq)]
struct Guided {
    left: Vec<u64>,
    decisions: u64,
    speed: Vec<f32>,
    speed_left: Vec<u64>,
    speed_decisions: u64,
}

impl Guided {
    fn new(worlds: usize, decisions: u64, speed_decisions: u64) -> Self {
        Guided {
            left: vec![0; worlds],
            decisions,
            speed: vec![0.0; worlds],
            speed_left: vec![0; worlds],
            speed_decisions,
        }
    }
}

/// A held drive-off ends where the car ahead is nearer than this (m): held into it, one
/// behind a queue at a light would end in a collision, and the model would learn that
/// driving off from standing ends the episode (as session 27's did).
const HELD_DRIVE_OFF_GAP_M: f32 = 10.0;

/// Puts each world's drive-off speed into the speed dimension of `av` while its drive-off
/// still holds it (`guided.speed_left` above 0, counted down here), over the policy's own
/// choices too, and the car ahead is `HELD_DRIVE_OFF_GAP_M` away or more (nearer, the
/// hold ends); whether any was.
fn hold_drive_off_speeds(av: &mut [f32], guided: &mut Guided, obs: &[Observation]) -> bool {
    let mut any = false;
    let chunks = av.chunks_mut(ACTION_DIM as usize);
    let held = guided.speed_left.iter_mut().zip(&guided.speed);
    for ((action, (left, &v)), o) in chunks.zip(held).zip(obs) {
        if *left == 0 {
            continue;
        }
        if o.vector[slot::GAP] < HELD_DRIVE_OFF_GAP_M {
            *left = 0;
            continue;
        }
        *left -= 1;
        action[1] = v;
        any = true;
    }
    any
}

/// Puts the route's steer (`Env::route_steer`, the rule-based driver's, as the policy's
/// first number) into the steer dimension of every world in `av` whose drive-off still
/// steers (`guided` above 0, counted down here) and whose world tells that steer;
/// whether any was. Session 34's drive-offs before right-hand bends kept the policy's
/// standing steer, straight on (-0.003 over their first 5 decisions), and half of them
/// left the road within 15 decisions, so the model learnt that driving off there ends
/// the episode and the greedy car stood there; steered, a drive-off shows what following
/// the lane from a standstill leads to.
fn steer_drive_offs(
    av: &mut [f32],
    guided: &mut Guided,
    obs: &[Observation],
    route_steer: impl Fn(usize) -> Option<f64>,
    controls: &crate::control::Controls,
) -> bool {
    let mut any = false;
    let chunks = av.chunks_mut(ACTION_DIM as usize);
    for (world, (action, left)) in chunks.zip(&mut guided.left).enumerate() {
        if *left == 0 {
            continue;
        }
        *left -= 1;
        if let Some(steer) = route_steer(world) {
            let last = obs[world].vector[slot::STEER] as f64;
            action[0] = controls.steer_action(steer, last);
            any = true;
        }
    }
    any
}

/// Trains an agent with `cfg` on worlds from `make_env`, under `opts.logdir`.
pub fn train(
    cfg: &Config,
    make_env: &MakeEnv,
    opts: &TrainOptions,
    device: Device,
    stop: Arc<AtomicBool>,
) -> Result<Summary> {
    let t0 = Instant::now();
    std::fs::create_dir_all(&opts.logdir)
        .with_context(|| format!("creating {}", opts.logdir.display()))?;
    let cfg_path = opts.logdir.join("config.toml");
    let cfg = if opts.resume {
        read_run_config(&opts.logdir).context("--resume")?
    } else {
        if checkpoint_path(&opts.logdir).exists() {
            bail!(
                "{} holds a run already: pass --resume to continue it, or choose another --logdir",
                opts.logdir.display()
            );
        }
        indrive_world::atomic_write(&cfg_path, cfg.to_toml().as_bytes())?;
        cfg.clone()
    };
    let tc = &cfg.train;
    let mut envs: Vec<Box<dyn Env + Send>> = (0..tc.envs)
        .map(|_| make_env(WorldUse::Training))
        .collect::<Result<_>>()?;
    let spec = envs[0].spec();
    if spec.size != cfg.env.image || spec.frames != cfg.env.frames {
        bail!(
            "the worlds give {}x{} views of {} frames, the configuration wants {}x{} of {}",
            spec.size,
            spec.size,
            spec.frames,
            cfg.env.image,
            cfg.env.image,
            cfg.env.frames
        );
    }
    let image_len = spec.frames * spec.size * spec.size;
    // The initial weights from the run's seed, not from whatever drew from torch's
    // generator before (another run in the same process, a test beside this one).
    tch::manual_seed(seed_of(tc.seed, 0, 0));
    let mut agent = Agent::new(&cfg, spec.frames, spec.size, device);
    if opts.explore {
        agent = agent.with_explorer();
    }
    if opts.init.is_some() && cfg.adapt.world_model == WorldModelMode::Frozen {
        agent.freeze_world_model();
    }
    let replay_dir = opts.logdir.join("replay");
    let (mut env_steps, mut updates, mut episodes) = (0u64, 0u64, 0u64);
    let mut replay = if opts.resume {
        let path = checkpoint_path(&opts.logdir);
        let named = read_checkpoint(&path).context("--resume")?;
        agent.load_tensors(&named, &path.display().to_string())?;
        let c = Vec::<i64>::try_from(named.get("counters").context("checkpoint lacks counters")?)?;
        (env_steps, updates, episodes) = (c[0] as u64, c[1] as u64, c[2] as u64);
        Replay::load(tc.envs, tc.replay_capacity, image_len, replay_dir)?
    } else {
        Replay::new(tc.envs, tc.replay_capacity, image_len, Some(replay_dir))?
    };
    let resumed_from = env_steps;
    let ti = task_index(opts.task);
    if let (Some(init), false) = (&opts.init, opts.resume) {
        adapt_offline(&mut agent, init, ti, opts.progress, &stop)?;
        save_checkpoint(&agent, [0, 0, 0], &replay, &opts.logdir)?;
    }
    let mut metrics_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(opts.logdir.join("metrics.jsonl"))?;
    let mut tb = EventWriter::create(&opts.logdir.join("tb"))?;
    let n = envs.len();
    let mut obs: Vec<Observation> = envs
        .iter_mut()
        .enumerate()
        .map(|(i, e)| e.reset(seed_of(tc.seed, 1, episodes + i as u64) as u64))
        .collect();
    episodes += n as u64;
    for (i, o) in obs.iter().enumerate() {
        replay.add(i, Stored::first_of(o))?;
    }
    let mut first = vec![true; n];
    let mut state = agent.wm.initial(n as i64);
    let mut prev = Tensor::zeros([n as i64, ACTION_DIM], (Kind::Float, device));
    let mut running = vec![0.0f64; n];
    let mut recent: Vec<f64> = Vec::new();
    let mut last_metrics = BTreeMap::new();
    let mut last_eval = None;
    let mut last_ckpt = Instant::now();
    let per_update = (tc.batch * tc.seq) as f64;
    // Adapting, the few task steps are the policy's own and updates begin as soon as one
    // batch of data is there; from scratch, random actions fill the prefill.
    let controls = agent.controls();
    let (prefill, random_steps) = if opts.init.is_some() {
        ((tc.batch * tc.seq) as u64, 0)
    } else {
        let p = tc.prefill.max((tc.batch * tc.seq) as u64);
        (p, p)
    };
    let bar = if opts.progress {
        indicatif::ProgressBar::new(opts.steps)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(env_steps);
    let mut next_eval = (env_steps / tc.eval_every.max(1) + 1) * tc.eval_every.max(1);
    let mut next_log = (env_steps / tc.log_every.max(1) + 1) * tc.log_every.max(1);
    let (mut log_steps, mut log_t) = (env_steps, Instant::now());
    let mut log_updates = updates;
    // The training steps since the last log row, counted as evaluations count theirs: how
    // the episodes ended and the red lights run, what the policy does wrong as it learns.
    let mut log_tally = Tally::default();
    let held_bursts = HeldBursts {
        bursts: Bursts {
            seed: tc.seed,
            chance: tc.burst_chance,
            len: tc.burst_len,
        },
        dim: tc.burst_dim,
    };
    let drive_offs = DriveOffs {
        seed: tc.seed,
        chance: tc.driveoff_chance,
        below: tc.driveoff_below as f32,
    };
    // Decisions each world's drive-off still steers and holds its speed; none after a
    // resume, whose worlds begin new episodes.
    let mut guided = Guided::new(n, tc.driveoff_steer, tc.driveoff_hold);
    while env_steps < opts.steps && !stop.load(Ordering::SeqCst) {
        tch::manual_seed(seed_of(tc.seed, 2, env_steps));
        // Every world's decisions so far: the counter of holds, bursts and the prefill.
        let decision = env_steps / n as u64;
        let (s, mut a) = agent.act(&state, &prev, &obs, &first, false, decision);
        if env_steps < random_steps {
            // Drawn uniformly, then moved onto the policy's values when it is binned, so
            // the model learns from the actions the policy can take.
            a = agent.acting().snap(&prefill_actions(
                tc.seed,
                decision,
                tc.prefill_hold,
                n,
                device,
            ));
        }
        let mut av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu))?;
        // `|`, not `||`: a burst and a drive-off may both change this decision (the
        // drive-off's speed wins).
        let exploring = env_steps >= random_steps
            && (hold_bursts(&mut av, &held_bursts, decision)
                | drive_off(
                    &mut av,
                    &drive_offs,
                    &agent.acting().hold,
                    &obs,
                    &first,
                    decision,
                    &mut guided,
                )
                | hold_drive_off_speeds(&mut av, &mut guided, &obs)
                | steer_drive_offs(
                    &mut av,
                    &mut guided,
                    &obs,
                    |w| envs[w].route_steer(),
                    &controls,
                ));
        if exploring {
            // The held values, moved onto the actor's values as the prefill's are, replace
            // the policy's in what the worlds do, in the replay and in the action the
            // next posterior step is conditioned on.
            a = agent.acting().snap(
                &Tensor::from_slice(&av)
                    .reshape([n as i64, ACTION_DIM])
                    .to_device(device),
            );
            av = Vec::<f32>::try_from(a.flatten(0, -1).to_device(Device::Cpu))?;
        }
        let actions: Vec<Action> = av
            .chunks(ACTION_DIM as usize)
            .zip(&obs)
            .map(|(a, o)| controls.action(a, &o.vector))
            .collect();
        let steps: Vec<_> = envs
            .par_iter_mut()
            .zip(&actions)
            .map(|(e, act)| e.step(act))
            .collect();
        let mut next_first = vec![false; n];
        for (i, st) in steps.into_iter().enumerate() {
            let st = st?;
            let r = &st.rewards;
            running[i] += r.get(opts.task);
            log_tally.add(i, None, &st);
            let done = st.end.is_some();
            replay.add(
                i,
                Stored {
                    image: st.obs.bev.clone(),
                    vector: st.obs.vector,
                    action: [av[2 * i], av[2 * i + 1]],
                    rewards: [r.lf as f32, r.ca as f32, r.lfca as f32],
                    first: false,
                    last: done,
                    terminal: st.terminated,
                    infraction: st.end.is_some_and(|e| e.is_infraction()),
                },
            )?;
            obs[i] = st.obs;
            if done {
                recent.push(running[i]);
                if recent.len() > 20 {
                    recent.remove(0);
                }
                running[i] = 0.0;
                obs[i] = envs[i].reset(seed_of(tc.seed, 1, episodes) as u64);
                episodes += 1;
                let o = &obs[i];
                replay.add(i, Stored::first_of(o))?;
                next_first[i] = true;
            }
        }
        first = next_first;
        state = s;
        // The action that led to each world's observation; zero where a new episode began.
        let keep: Vec<f32> = first.iter().map(|&f| if f { 0.0 } else { 1.0 }).collect();
        prev = &a * Tensor::from_slice(&keep).to_device(device).unsqueeze(-1);
        env_steps += n as u64;
        bar.set_position(env_steps);
        // Exploring, data come in chunks: updates run after each chunk's steps.
        let chunk = if opts.explore {
            cfg.explore.collect_chunk.max(1)
        } else {
            1
        };
        let chunk_done = chunk == 1 || env_steps % chunk < n as u64 || env_steps >= opts.steps;
        if env_steps >= prefill && chunk_done {
            let due = ((env_steps - prefill) as f64 * tc.train_ratio / per_update) as u64 + 1;
            // Ctrl-C is heard between updates too: a chunk's updates can take minutes. The
            // updates left over run after the first step of the resumed run.
            while updates < due && !stop.load(Ordering::SeqCst) {
                last_metrics = update(&mut agent, &replay, tc.seed, updates, ti)?;
                updates += 1;
            }
        }
        if env_steps >= next_eval && tc.eval_episodes > 0 {
            next_eval += tc.eval_every.max(1);
            let mut eval_envs = (0..tc.eval_episodes.min(EVAL_WORLDS))
                .map(|_| make_env(WorldUse::Evaluation))
                .collect::<Result<Vec<_>>>()?;
            let res = evaluate_side_by_side(
                &agent,
                &mut eval_envs,
                opts.task,
                tc.eval_episodes,
                seed_of(tc.seed, 3, env_steps) as u64,
                true,
                &mut |_, _| {},
            )?;
            tb.scalars(
                env_steps as i64,
                [
                    ("eval/success_rate", res.success_rate),
                    ("eval/infraction_rate", res.infraction_rate),
                    ("eval/return", res.mean_return),
                ],
            )?;
            writeln!(
                metrics_file,
                "{}",
                serde_json::json!({"env_steps": env_steps, "eval": res})
            )?;
            last_eval = Some(res);
        }
        if env_steps >= next_log {
            next_log += tc.log_every.max(1);
            let dt = log_t.elapsed().as_secs_f64().max(1e-9);
            let fps = (env_steps - log_steps) as f64 / dt;
            let ups = (updates - log_updates) as f64 / dt;
            (log_steps, log_t, log_updates) = (env_steps, Instant::now(), updates);
            let ret = if recent.is_empty() {
                f64::NAN
            } else {
                recent.iter().sum::<f64>() / recent.len() as f64
            };
            let mut row = serde_json::json!({"env_steps": env_steps, "updates": updates, "episodes": episodes, "steps_per_s": fps, "updates_per_s": ups, "return": ret});
            // The process's memory: a run's footprint over the hours is then on record.
            if let Some((rss, peak)) = resident_memory_mb() {
                row["memory/rss_mb"] = rss.into();
                row["memory/peak_rss_mb"] = peak.into();
            }
            for (k, v) in &last_metrics {
                row[k] = (*v).into();
            }
            let tally = std::mem::take(&mut log_tally);
            for (k, v) in tally.end_causes {
                row[format!("train/end/{k}")] = v.into();
            }
            row["train/red_lights_run"] = tally.red_lights_run.into();
            // What the worlds report (coverage of the town), averaged over the worlds.
            let mut stats: BTreeMap<&str, f64> = BTreeMap::new();
            for e in &envs {
                for (k, v) in e.stats() {
                    *stats.entry(k).or_default() += v / n as f64;
                }
            }
            for (k, v) in &stats {
                row[*k] = (*v).into();
            }
            last_metrics.extend(stats.iter().map(|(k, v)| (k.to_string(), *v)));
            writeln!(metrics_file, "{row}")?;
            let mut scal: Vec<(&str, f64)> = vec![
                ("train/return", ret),
                ("train/steps_per_s", fps),
                ("train/updates_per_s", ups),
            ];
            scal.extend(last_metrics.iter().map(|(k, v)| (k.as_str(), *v)));
            tb.scalars(env_steps as i64, scal)?;
            bar.set_message(format!("{ups:.2} upd/s, return {ret:.1}"));
        }
        if last_ckpt.elapsed().as_secs_f64() > tc.checkpoint_minutes * 60.0 {
            save_checkpoint(
                &agent,
                [env_steps as i64, updates as i64, episodes as i64],
                &replay,
                &opts.logdir,
            )?;
            last_ckpt = Instant::now();
        }
    }
    save_checkpoint(
        &agent,
        [env_steps as i64, updates as i64, episodes as i64],
        &replay,
        &opts.logdir,
    )?;
    bar.finish_and_clear();
    let recent_return = if recent.is_empty() {
        f64::NAN
    } else {
        recent.iter().sum::<f64>() / recent.len() as f64
    };
    Ok(Summary {
        env_steps,
        updates,
        resumed_from_step: resumed_from,
        seconds: t0.elapsed().as_secs_f64(),
        recent_return,
        eval: last_eval,
    })
}

/// The start of adaptation: the world model of the exploration run in `init` (the task
/// actor-critic starts afresh: exploration's own one learnt another reward), then
/// `cfg.adapt.offline_updates` updates on that run's replay with its logged rewards of the
/// task: the reward head learns the task, the actor-critic learns it in imagination.
fn adapt_offline(
    agent: &mut Agent,
    init: &Path,
    task: usize,
    progress: bool,
    stop: &AtomicBool,
) -> Result<()> {
    let ck = checkpoint_path(init);
    let named = read_checkpoint(&ck)?;
    load_vars(&named, &ck.display().to_string(), "wm", &agent.wm.vs)?;
    let src = read_run_config(init)?;
    let n = agent.cfg.adapt.offline_updates;
    if n == 0 {
        return Ok(());
    }
    let image_len = (agent.frames * agent.size * agent.size) as usize;
    let replay = Replay::load(
        src.train.envs,
        src.train.replay_capacity,
        image_len,
        init.join("replay"),
    )
    .with_context(|| format!("reading the replay of {}", init.display()))?
    .read_only();
    let bar = if progress {
        indicatif::ProgressBar::new(n)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_message("updates in imagination on the exploration data");
    let seed = agent.cfg.train.seed;
    for k in 0..n {
        if stop.load(Ordering::SeqCst) {
            bail!("stopped during the offline updates (they start again on the next run)");
        }
        // Counters apart from the online updates' so the two never draw the same batch.
        update(agent, &replay, seed, k | 1 << 62, task)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(())
}

/// The world model's batch of sequences `seqs` [B][T] for task `task` (`cont_weight`:
/// each sequence's weight in the continue head's loss, none for 1), with the real
/// rewards [B, T] (the batch's own differ under `model.penalty_by_continue`) and where
/// each step is an episode's last, [B, T].
fn batch_of(
    agent: &Agent,
    seqs: &[Vec<&Stored>],
    cont_weight: Option<&[f64]>,
    task: usize,
) -> (Batch, Tensor, Tensor) {
    let (b, t) = (seqs.len(), seqs[0].len());
    let mut ids = Vec::with_capacity(b * t * seqs[0][0].image.len());
    let (mut vec, mut act, mut rew, mut cont, mut first) = (vec![], vec![], vec![], vec![], vec![]);
    let mut last = Vec::with_capacity(b * t);
    // Under `model.penalty_by_continue` the reward head learns each step's reward with
    // the infraction penalty given back where it was charged; the replay value loss keeps
    // the real rewards.
    let end_penalty = agent.cfg.end_penalty();
    let mut given_back = Vec::with_capacity(b * t);
    for s in seqs {
        for (j, st) in s.iter().enumerate() {
            ids.extend_from_slice(&st.image);
            vec.extend_from_slice(&st.vector);
            act.extend_from_slice(&st.action);
            rew.push(st.rewards[task]);
            given_back.push(if st.infraction {
                end_penalty as f32
            } else {
                0.0
            });
            cont.push(if st.terminal { 0.0 } else { 1.0 });
            first.push(if j == 0 || st.first { 1.0f32 } else { 0.0 });
            // An episode's last step: so marked, or followed by another episode's first.
            let next_first = s.get(j + 1).is_some_and(|n| n.first);
            last.push(if st.last || st.terminal || next_first {
                1.0f32
            } else {
                0.0
            });
        }
    }
    let d = agent.device;
    let (bi, ti) = (b as i64, t as i64);
    let image = agent.images(&ids, bi * ti);
    let sz = image.size();
    let real_reward = Tensor::from_slice(&rew).to_device(d).reshape([bi, ti]);
    let batch = Batch {
        image: image
            .reshape([bi, ti, sz[1], sz[2], sz[3]])
            .to_kind(Kind::Float),
        vector: Tensor::from_slice(&vec)
            .to_device(d)
            .reshape([bi, ti, VECTOR as i64]),
        action: Tensor::from_slice(&act)
            .to_device(d)
            .reshape([bi, ti, ACTION_DIM]),
        reward: if end_penalty > 0.0 {
            &real_reward
                + Tensor::from_slice(&given_back)
                    .to_device(d)
                    .reshape([bi, ti])
        } else {
            real_reward.shallow_clone()
        },
        cont: Tensor::from_slice(&cont).to_device(d).reshape([bi, ti]),
        first: Tensor::from_slice(&first).to_device(d).reshape([bi, ti]),
        cont_weight: cont_weight.map(|w| Tensor::from_slice(w).to_kind(Kind::Float).to_device(d)),
    };
    let last = Tensor::from_slice(&last).to_device(d).reshape([bi, ti]);
    (batch, real_reward, last)
}

/// One update: a batch from the replay, the world model, then the actor-critic from the
/// batch's posterior states.
fn update(
    agent: &mut Agent,
    replay: &Replay,
    seed: u64,
    k: u64,
    task: usize,
) -> Result<BTreeMap<String, f64>> {
    let tc = &agent.cfg.train;
    let (b, t) = (tc.batch as usize, tc.seq as usize);
    let mut rng = ChaCha8Rng::seed_from_u64(seed_of(seed, 4, k) as u64);
    tch::manual_seed(seed_of(seed, 5, k));
    // The importance weights only where the continue head uses them: they cost a pass
    // over the replay's terminals per sequence.
    let (seqs, weights) = if tc.cont_importance {
        replay
            .sample_weighted(b, t, tc.terminal_share, tc.terminal_place, &mut rng)
            .map(|(seqs, w)| (seqs, Some(w)))
    } else {
        replay
            .sample(b, t, tc.terminal_share, tc.terminal_place, &mut rng)
            .map(|seqs| (seqs, None))
    }
    .context("the replay holds no full sequence yet")?;
    let (batch, real_reward, last) = batch_of(agent, &seqs, weights.as_deref(), task);
    let end_penalty = agent.cfg.end_penalty();
    let (bi, ti) = (b as i64, t as i64);
    // Wall-clock of each part, so a run's metrics say where its updates spend their time.
    let clock = std::time::Instant::now();
    let (mut m, starts) = match agent.head_opt.as_mut() {
        Some(opt) => agent.wm.train_reward_head(&batch, opt),
        None => agent.wm.train_step(&batch),
    };
    m.insert("time/world_model_ms".into(), ms_since(clock));
    let ex = agent.cfg.explore.clone();
    if let Some(x) = agent.explorer.as_mut() {
        let loss = x.curiosity.train(&starts, &batch.action, bi, ti);
        m.insert("explore/curiosity_loss".into(), loss);
        let cur = &x.curiosity;
        // Design note eq. 1 and 5: r = alpha r_ext + (1 - alpha) r_int + steering penalty.
        let reward = |wm: &WorldModel, before: &Tensor, a: &Tensor, after: &Tensor| {
            let r_int = cur.reward(before, a, after);
            let steer = steering_penalty(a, ex.steer_delta, ex.steer_penalty);
            let mut r = r_int * (1.0 - ex.alpha) + steer;
            if ex.alpha > 0.0 {
                r += task_head_reward(wm, after, end_penalty) * ex.alpha;
            }
            r
        };
        for (k, v) in x.ac.train(&agent.wm, &starts, &reward) {
            m.insert(k.replace("ac/", "explore/"), v);
        }
        if !ex.task_actor_critic {
            return Ok(m);
        }
    }
    // The task's reward: the reward head, plus the steering penalty where one is set.
    let (delta, penalty) = (
        agent.cfg.actor_critic.steer_delta,
        agent.cfg.actor_critic.steer_penalty,
    );
    let standing = agent.cfg.actor_critic.standing_steer_penalty;
    let task_reward = |wm: &WorldModel, before: &Tensor, a: &Tensor, after: &Tensor| {
        let mut r = task_head_reward(wm, after, end_penalty);
        if penalty > 0.0 {
            r += steering_penalty(a, delta, penalty);
        }
        if standing > 0.0 {
            // Standing or not where the action was taken: the model's speed there.
            let speed = tch::no_grad(|| wm.decode_vector(before).select(-1, slot::SPEED as i64));
            r += standing_steer_penalty(a, &speed, standing);
        }
        r
    };
    // The replay value loss's rewards are shaped as imagination's: the penalty of the
    // steer that led to each step.
    let mut replay_reward = if penalty > 0.0 {
        &real_reward + steering_penalty(&batch.action, delta, penalty)
    } else {
        real_reward.shallow_clone()
    };
    // A shaping of each step from the one before [B, T - 1] as a reward [B, T]: none at
    // a sequence's first step, nor at an episode's (its action is zeros, its reward is
    // weighed away).
    let from_before = |pen: Tensor| {
        Tensor::cat(&[pen.narrow(1, 0, 1).zeros_like(), pen], 1) * (1.0 - &batch.first)
    };
    let change = agent.cfg.actor_critic.steer_change_penalty;
    if change > 0.0 {
        // The change from the action before.
        let acts = batch.action.transpose(0, 1); // [T, B, A]
        let pen =
            steer_change_penalty(&acts.narrow(0, 1, ti - 1), &acts.get(0), change).transpose(0, 1); // [B, T - 1]
        replay_reward += from_before(pen);
    }
    if standing > 0.0 {
        // Each action at the speed of the step it was taken from (the one before).
        let speed = batch.vector.select(-1, slot::SPEED as i64); // [B, T]
        replay_reward += from_before(standing_steer_penalty(
            &batch.action.narrow(1, 1, ti - 1),
            &speed.narrow(1, 0, ti - 1),
            standing,
        ));
    }
    let mut targets = ReplayTargets {
        reward: replay_reward,
        terminal: 1.0 - &batch.cont,
        last,
        action: batch.action.shallow_clone(),
        earlier: None,
    };
    // Imagination from the last states of each sequence only (`imag_last`): the starts
    // and what the replay says about them, cut alike; the replay value loss keeps the
    // steps before them apart, to run along the whole sequences.
    let n = agent.cfg.actor_critic.imag_last;
    let starts = if n > 0 && n < ti {
        let (cut, before) = (
            |x: &Tensor| x.narrow(1, ti - n, n),
            |x: &Tensor| x.narrow(1, 0, ti - n),
        );
        let earlier = (agent.cfg.actor_critic.replay_value > 0.0).then(|| EarlierSteps {
            feat: starts
                .steps(bi, ti, 0, ti - n)
                .feat()
                .reshape([bi, ti - n, -1])
                .detach(),
            reward: before(&targets.reward),
            terminal: before(&targets.terminal),
            last: before(&targets.last),
        });
        targets = ReplayTargets {
            reward: cut(&targets.reward),
            terminal: cut(&targets.terminal),
            last: cut(&targets.last),
            action: cut(&targets.action),
            earlier,
        };
        starts.last_steps(bi, ti, n)
    } else {
        starts
    };
    let clock = std::time::Instant::now();
    let ac_m = agent
        .ac
        .train_with_replay(&agent.wm, &starts, &task_reward, Some(&targets));
    m.extend(ac_m);
    m.insert("time/actor_critic_ms".into(), ms_since(clock));
    Ok(m)
}

fn ms_since(t: std::time::Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use indrive_world::env::{padded_vector, Collider, EnvError, ObsSpec, Step, StepInfo};
    use indrive_world::task::TaskRewards;

    use super::*;

    #[test]
    fn drive_offs_replace_the_speed_only_where_the_car_stands_and_the_speed_is_chosen() {
        let at = |speed: f32| Observation {
            bev: vec![],
            vector: [speed, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 30.0, 0.0, 0.0, 0.0],
        };
        // World 0 stands, world 1 drives; a drive-off at every chance; speed held 5.
        let obs = [at(0.1), at(4.0)];
        let offs = DriveOffs {
            seed: 1,
            chance: 1.0,
            below: 0.3,
        };
        let hold = crate::hold::ActionHold::new(&[1, 5]);
        let policy = [0.2f32, -1.0, -0.3, -1.0];
        let mut guided = Guided::new(2, 3, 0);
        let mut av = policy;
        assert!(drive_off(
            &mut av,
            &offs,
            &hold,
            &obs,
            &[false, false],
            10,
            &mut guided,
        ));
        assert_eq!(
            guided.left,
            [3, 0],
            "world 0's drive-off steers 3 decisions"
        );
        assert_eq!(
            [av[0], av[2], av[3]],
            [0.2, -0.3, -1.0],
            "steer and world 1 kept"
        );
        assert!((0.0..=1.0).contains(&av[1]), "{}", av[1]);
        // Between choices the hold keeps the speed: nothing is drawn, unless an episode
        // begins there.
        let mut av = policy;
        assert!(!drive_off(
            &mut av,
            &offs,
            &hold,
            &obs,
            &[false, false],
            11,
            &mut guided,
        ));
        assert_eq!(av, policy);
        assert_eq!(guided.left, [3, 0], "a drive-off's steer outlasts its draw");
        // A new episode ends the last one's steer, and an unsteered drive-off steers none.
        let mut unsteered = Guided::new(2, 0, 0);
        unsteered.left[0] = 3;
        assert!(drive_off(
            &mut av,
            &offs,
            &hold,
            &obs,
            &[true, false],
            11,
            &mut unsteered,
        ));
        assert!(av[1] >= 0.0);
        assert_eq!(
            unsteered.left,
            [0, 0],
            "a new episode's drive-off, unsteered"
        );
        // No chance: the policy's actions.
        let mut av = policy;
        let none = DriveOffs {
            chance: 0.0,
            ..offs
        };
        let mut guided = Guided::new(2, 3, 0);
        guided.left[0] = 2;
        assert!(!drive_off(
            &mut av,
            &none,
            &hold,
            &obs,
            &[true, true],
            10,
            &mut guided,
        ));
        assert_eq!(av, policy);
        assert_eq!(
            guided.left,
            [0, 0],
            "a new episode ends the last one's drive-off"
        );
    }

    #[test]
    fn a_held_drive_off_keeps_its_speed_over_the_policys_choices_for_its_decisions_only() {
        // A car at `speed` m/s with the car ahead `gap` m away.
        let at_gap = |speed: f32, gap: f32| {
            let mut vector = padded_vector(&[speed, 0.0]);
            vector[slot::GAP] = gap;
            Observation {
                bev: vec![],
                vector,
            }
        };
        let at = |speed: f32| at_gap(speed, 30.0);
        let offs = DriveOffs {
            seed: 3,
            chance: 1.0,
            below: 0.3,
        };
        let hold = crate::hold::ActionHold::new(&[1, 5]);
        // The policy would stop both cars at every decision; world 0 stands at decision
        // 10, where the speed is chosen, and drives off holding its draw for 7 decisions.
        let policy = [0.1f32, -1.0, -0.2, -1.0];
        let mut guided = Guided::new(2, 0, 7);
        let mut av = policy;
        let obs = [at(0.0), at(4.0)];
        assert!(drive_off(
            &mut av,
            &offs,
            &hold,
            &obs,
            &[false; 2],
            10,
            &mut guided
        ));
        let drawn = av[1];
        assert!((0.0..=1.0).contains(&drawn));
        assert!(hold_drive_off_speeds(&mut av, &mut guided, &obs));
        assert_eq!(av, [0.1, drawn, -0.2, -1.0]);
        // Decisions 11 to 16, the choice at 15 among them: the draw, steer and world 1 the
        // policy's; at 17 the policy's own speed again.
        let moving = [at(2.0), at(4.0)];
        for decision in 11..=17u64 {
            let mut av = policy;
            assert!(!drive_off(
                &mut av,
                &offs,
                &hold,
                &moving,
                &[false; 2],
                decision,
                &mut guided
            ));
            let held = hold_drive_off_speeds(&mut av, &mut guided, &moving);
            let want = if decision <= 16 { drawn } else { -1.0 };
            assert_eq!(held, decision <= 16, "decision {decision}");
            assert_eq!(av, [0.1, want, -0.2, -1.0], "decision {decision}");
        }
        // A new episode ends a held drive-off (here one with no draw of its own).
        let none = DriveOffs {
            chance: 0.0,
            ..offs
        };
        guided.speed_left[0] = 4;
        let mut av = policy;
        assert!(!drive_off(
            &mut av,
            &none,
            &hold,
            &obs,
            &[true, false],
            20,
            &mut guided
        ));
        assert!(!hold_drive_off_speeds(&mut av, &mut guided, &obs));
        assert_eq!(av, policy);
        // A car ahead nearer than 10 m ends it too, for good.
        guided.speed_left[0] = 4;
        let mut av = policy;
        let queued = [at_gap(2.0, 9.0), at(4.0)];
        assert!(!hold_drive_off_speeds(&mut av, &mut guided, &queued));
        assert_eq!((av, guided.speed_left[0]), (policy, 0));
        assert!(
            !hold_drive_off_speeds(&mut av, &mut guided, &obs),
            "ended, not paused"
        );
        // Unheld (the default) a drive-off holds nothing past its own decision.
        let mut unheld = Guided::new(2, 0, 0);
        let mut av = policy;
        assert!(drive_off(
            &mut av,
            &offs,
            &hold,
            &obs,
            &[false; 2],
            10,
            &mut unheld
        ));
        assert!(!hold_drive_off_speeds(&mut av, &mut unheld, &obs));
        assert_eq!(
            av[1], drawn,
            "the same draw for the same (seed, world, decision)"
        );
    }

    #[test]
    fn a_steered_drive_off_takes_the_routes_steer_for_its_decisions_only() {
        let obs = [0.1f32, 0.3, 4.0].map(|speed| Observation {
            bev: vec![],
            vector: padded_vector(&[speed, 0.0]),
        });
        // World 0 drives off before a right-hand bend, world 1 is not driving off, world
        // 2's drive-off is in a world that cannot tell the route's steer.
        let route = |w: usize| [Some(-0.57), Some(0.4), None][w];
        let controls = crate::control::Controls::pedals();
        let policy = [0.0f32, 0.8, 0.1, 0.0, 0.2, 0.5];
        let mut guided = Guided::new(3, 2, 0);
        guided.left = vec![2, 0, 2];
        for left in [1u64, 0] {
            let mut av = policy;
            assert!(steer_drive_offs(
                &mut av,
                &mut guided,
                &obs,
                route,
                &controls
            ));
            assert_eq!(
                av,
                [-0.57, 0.8, 0.1, 0.0, 0.2, 0.5],
                "steer only, world 0 only"
            );
            assert_eq!(guided.left, [left, 0, left]);
        }
        let mut av = policy;
        assert!(!steer_drive_offs(
            &mut av,
            &mut guided,
            &obs,
            route,
            &controls
        ));
        assert_eq!(av, policy, "the policy's steer once the count is spent");
    }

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

    /// One update of a tiny agent on a replay of made-up steps, with `sets` on top.
    fn one_update(sets: &[&str]) -> BTreeMap<String, f64> {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let cfg = Config::build("tiny", crate::config::Algo::Dreamerv3, &sets).unwrap();
        tch::manual_seed(0);
        let mut agent = Agent::new(&cfg, 1, 16, Device::Cpu);
        let image_len = 16 * 16;
        let mut replay = Replay::new(1, 1000, image_len, None).unwrap();
        for k in 0..200u32 {
            let x = (k % 17) as f32 / 17.0;
            replay
                .add(
                    0,
                    Stored {
                        image: (0..image_len)
                            .map(|i| ((i as u32 + k) % 11) as u8)
                            .collect(),
                        vector: padded_vector(&[
                            x,
                            -x,
                            0.5,
                            0.0,
                            0.3 * x,
                            -0.1,
                            0.2,
                            30.0 - 20.0 * x,
                            5.0 * x,
                        ]),
                        action: [x * 2.0 - 1.0, 1.0 - x],
                        rewards: [x, 0.0, x],
                        first: k == 0,
                        last: false,
                        terminal: false,
                        infraction: false,
                    },
                )
                .unwrap();
        }
        update(&mut agent, &replay, 3, 1, 0).unwrap()
    }

    #[test]
    fn under_penalty_by_continue_the_reward_head_learns_the_reward_without_the_penalty() {
        let _torch = crate::torch_serial();
        // One sequence: a drive, a crash (an infraction: reward -50 + 0.3 with the
        // preset's penalty 50), a new episode, a stall's end (no penalty: 0.2).
        let step = |r: f32, first: bool, terminal: bool, infraction: bool| Stored {
            image: vec![0; 16 * 16],
            vector: [0.0; VECTOR],
            action: [0.0, 0.5],
            rewards: [r, 0.0, r],
            first,
            last: terminal,
            terminal,
            infraction,
        };
        let steps = [
            step(0.5, false, false, false),
            step(-49.7, false, true, true),
            step(0.0, true, false, false),
            step(0.2, false, true, false),
        ];
        let seqs = vec![steps.iter().collect::<Vec<_>>()];
        let rewards = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            let cfg = Config::build("tiny", crate::config::Algo::Dreamerv3, &sets).unwrap();
            let agent = Agent::new(&cfg, 1, 16, Device::Cpu);
            let (batch, real, last) = batch_of(&agent, &seqs, None, 0);
            let v = |t: &Tensor| Vec::<f32>::try_from(t.reshape([-1])).unwrap();
            (v(&batch.reward), v(&real), v(&last))
        };
        let pen = "env.infraction_penalty=50";
        let (head, real, last) = rewards(&[pen, "model.penalty_by_continue=true"]);
        assert_eq!(real, vec![0.5, -49.7, 0.0, 0.2]);
        // The penalty given back where it was charged, and nowhere else.
        let want = [0.5, 0.3, 0.0, 0.2];
        for (h, w) in head.iter().zip(want) {
            assert!((h - w).abs() < 1e-5, "{head:?}");
        }
        assert_eq!(last, vec![0.0, 1.0, 0.0, 1.0]);
        // DreamerV3's way: the head learns the real rewards.
        let (head, real, _) = rewards(&[pen]);
        assert_eq!(head, real);
    }

    #[test]
    fn imagining_from_the_last_states_leaves_the_world_model_as_it_was() {
        let _torch = crate::torch_serial();
        let all = one_update(&[]);
        let last = one_update(&["actor_critic.imag_last=2"]);
        // The world model learnt from the same whole batch either way.
        for k in ["wm/image", "wm/reward", "wm/kl_dyn", "wm/grad_norm"] {
            assert_eq!(all[k], last[k], "{k}");
        }
        // Imagination started from other states: its returns differ.
        assert!(last["ac/return"].is_finite());
        assert_ne!(all["ac/return"], last["ac/return"]);
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn resident_memory_is_read_and_grows_with_an_allocation() {
        let (before, _) = resident_memory_mb().expect("/proc/self/status");
        // 64 MiB written to, so resident.
        let block = vec![1u8; 64 << 20];
        let (after, peak) = resident_memory_mb().unwrap();
        assert!(after - before > 60.0, "{before} -> {after} MiB");
        assert!(peak >= after && block.iter().all(|&b| b == 1));
    }

    #[test]
    fn bursts_replace_one_dimension_of_the_worlds_they_cover() {
        let held = |chance: f64| HeldBursts {
            bursts: Bursts {
                seed: 1,
                chance,
                len: 4,
            },
            dim: 1,
        };
        let policy = [0.35f32, 1.0, -0.1, 1.0, 0.0, 1.0];
        let mut av = policy;
        assert!(!hold_bursts(&mut av, &held(0.0), 9));
        assert_eq!(av, policy);
        // Always starting one: every world's second value is its burst's draw; the steer
        // stays the policy's.
        let all = held(1.0);
        assert!(hold_bursts(&mut av, &all, 9));
        for (w, (got, was)) in av.chunks(2).zip(policy.chunks(2)).enumerate() {
            assert_eq!(got[0], was[0]);
            assert_eq!(got[1], all.bursts.value(w, 9).unwrap());
        }
    }

    #[test]
    fn the_policy_holds_a_held_dimension_between_its_choices() {
        let _torch = crate::torch_serial();
        let cfg = Config::build(
            "tiny",
            crate::config::Algo::Dreamerv3,
            &["actor_critic.action_hold=[1, 3]".into()],
        )
        .unwrap();
        let agent = Agent::new(&cfg, 1, 16, Device::Cpu);
        let n = 8;
        let obs: Vec<Observation> = (0..n)
            .map(|_| Observation {
                bev: vec![1; 256],
                vector: padded_vector(&[1.0]),
            })
            .collect();
        // The previous action handed in is out of the policy's range (-5 steer, 5 speed),
        // so a held entry is told from a chosen one by its value alone.
        let prev = Tensor::from_slice(&[-5.0f32, 5.0]).repeat([n as i64, 1]);
        let mut state = agent.wm.initial(n as i64);
        let mut first = vec![true; n];
        let dim = |t: &Tensor, d: i64| Vec::<f32>::try_from(t.select(1, d)).unwrap();
        for decision in 0..8u64 {
            // World 2 begins an episode at decision 4, between two choices.
            if decision == 4 {
                first[2] = true;
            }
            let (s, a) = agent.act(&state, &prev, &obs, &first, false, decision);
            for (w, (speed, starts)) in dim(&a, 1).iter().zip(&first).enumerate() {
                let chooses = decision % 3 == 0 || *starts;
                assert_eq!(*speed != 5.0, chooses, "decision {decision} world {w}");
            }
            assert!(
                dim(&a, 0).iter().all(|&x| x != -5.0),
                "the steer is chosen at every decision"
            );
            (state, first) = (s, vec![false; n]);
        }
    }

    #[test]
    fn held_prefill_actions_change_once_a_block() {
        let _torch = crate::torch_serial();
        let at = |d: u64, hold: u64| {
            Vec::<f32>::try_from(prefill_actions(7, d, hold, 3, Device::Cpu).flatten(0, -1))
                .unwrap()
        };
        // Held for 4: decisions 0-3 share a draw, 4-7 the next; the draw is the block's,
        // whatever torch's generator did in between (a resumed prefill draws the same).
        let first = at(0, 4);
        let _ = Tensor::rand([5], (Kind::Float, Device::Cpu));
        for d in 1..4 {
            assert_eq!(at(d, 4), first, "decision {d}");
        }
        let second = at(4, 4);
        assert_ne!(second, first);
        assert_eq!(at(7, 4), second);
        // Every world its own draw, all inside [-1, 1], spread over the range.
        assert_eq!(first.len(), 6);
        assert!(first.windows(2).all(|w| w[0] != w[1]), "{first:?}");
        let many: Vec<f32> = (0..200).flat_map(|b| at(4 * b, 4)).collect();
        assert!(many.iter().all(|x| (-1.0..=1.0).contains(x)));
        let mean = many.iter().sum::<f32>() / many.len() as f32;
        assert!(mean.abs() < 0.1, "mean {mean}");
        assert!(many.iter().any(|&x| x > 0.9) && many.iter().any(|&x| x < -0.9));
        // Unheld, every decision draws afresh.
        assert_ne!(at(0, 1), at(1, 1));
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
