//! Every hyperparameter, in one tree read from TOML presets (`presets/*.toml`, built into
//! the binary) and overridden from the command line with `--set section.key=value`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::nn::layers::Act;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Dreamerv3,
    Dreamerv2,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorGrad {
    Dynamics,
    Reinforce,
    /// DreamerV2's mix: `actor_grad_mix` of REINFORCE, the rest through the dynamics.
    Both,
}

/// Where the sequences that `train.terminal_share` over-weights hold their terminal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TerminalPlace {
    /// At a uniform place in the sequence. With imagination from the last few states
    /// only, most of those starts then lie after the crash, in the next episode's first
    /// decisions.
    #[default]
    Anywhere,
    /// The sequence ends at the terminal or up to `seq - 1` steps before it, so that its
    /// last states, where imagination starts, are the decisions before the crash, and a
    /// rollout from them can reach it.
    Ahead,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    pub deter: i64,
    /// Groups of the stochastic state, and classes per group.
    pub stoch: i64,
    pub classes: i64,
    /// Width and depth of the MLPs.
    pub units: i64,
    pub layers: usize,
    pub cnn_depth: i64,
    pub norm: bool,
    pub act: Act,
    pub unimix: f64,
    pub free_nats: f64,
    pub dyn_scale: f64,
    pub rep_scale: f64,
    /// Weights of the reward and continue heads' losses in the world model's loss
    /// (DreamerV3's `loss_scales.rew` and `.con`, both 1). The image's loss is summed over
    /// its pixels, so beside it these two are small, and the episode's rare ends (a
    /// collision, leaving the road) shape the shared state little; a weight above 1 gives
    /// them more of its gradient. Each head's own weights are trained by Adam, which does
    /// not see a constant weight, so what changes is the shared state.
    pub reward_scale: f64,
    pub cont_scale: f64,
    /// Weight of the vector decoder's loss (DreamerV3: 1, one loss per observation key).
    /// The vector holds the driving state (the gap to the car ahead, the closing speed)
    /// in 9 numbers whose loss is about 0.2 beside an image loss of about 120 (session
    /// 28): the shared state then follows the image, and the probe's model imagined the
    /// least gap to the car ahead within 2 m alike at every speed target where the
    /// physics put 4 m between braking and the top speed.
    pub vector_scale: f64,
    /// The infraction penalty (`env.infraction_penalty`) learnt by the continue head
    /// instead of the reward head: the reward head's targets leave it out (the replay
    /// flags the steps it was charged at), and imagination charges it back as
    /// penalty x (1 - continue probability) at every step. DreamerV3 (false) leaves the
    /// -50 to the reward head, whose two-hot mean (taken in symlog space) reads a chance
    /// p of -50 as far less than -50 p, so the two heads disagree about an end; here both
    /// heads say the same about it. A stall's end, which the world charges
    /// nothing, is charged the penalty too (the head cannot tell it from an infraction;
    /// it is the task's other failure).
    pub penalty_by_continue: bool,
    /// Symlog the vector inputs and targets; two-hot reward and value heads (DreamerV3).
    pub symlog: bool,
    pub twohot: bool,
    pub bins: i64,
    /// How the networks compute, their weights float32 in every case: "float32";
    /// "bfloat16", products and convolutions in bfloat16 and all between them in float32
    /// (PyTorch's autocast, sheeprl's bf16-mixed); "bfloat16_activations", the activations
    /// between layers in bfloat16 too (DreamerV3's own). Both bfloat16 modes are faster on
    /// CPUs with AMX and on GPUs; "auto", "bfloat16" where the device has bfloat16
    /// arithmetic of its own and "float32" elsewhere (see `Precision::resolve`).
    pub precision: Precision,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    Float32,
    Bfloat16,
    #[serde(rename = "bfloat16_activations")]
    Bfloat16Activations,
    Auto,
}

impl Precision {
    /// The precision to run on `device`: itself, or for `Auto` bfloat16 products where the
    /// device computes in bfloat16 natively, float32 where it would be emulated. On a CPU
    /// without AVX-512 BF16 (AMX chips have it; most laptops' and many servers' x86 chips
    /// do not), libtorch widens every bfloat16 product in software: measured 2026-12-17 on
    /// an AVX2-only AMD EPYC, `indrive bench learner --size small --updates 3` took 1,523 ms
    /// per update in float32 and 43,766 ms with `--bf16`.
    pub fn resolve(self, device: tch::Device) -> Precision {
        match self {
            Precision::Auto if native_bf16(device) => Precision::Bfloat16,
            Precision::Auto => Precision::Float32,
            p => p,
        }
    }

    pub fn compute(self, device: tch::Device) -> crate::nn::layers::Compute {
        use crate::nn::layers::Compute;
        match self.resolve(device) {
            Precision::Float32 | Precision::Auto => Compute::Float32,
            Precision::Bfloat16 => Compute::Bf16Products,
            Precision::Bfloat16Activations => Compute::Bf16,
        }
    }
}

/// Whether `device` has bfloat16 arithmetic of its own: a GPU (DreamerV3's own default
/// there; its tensor cores take bfloat16 from Ampere on; not yet measured in this project,
/// which has had no GPU), or an x86 CPU with AVX-512 BF16. Other CPUs (ARM included) are
/// counted as without, so that `auto` does not pick the emulated path by guess.
pub fn native_bf16(device: tch::Device) -> bool {
    match device {
        tch::Device::Cpu => cpu_has_bf16(),
        _ => true,
    }
}

#[cfg(target_arch = "x86_64")]
fn cpu_has_bf16() -> bool {
    std::arch::is_x86_feature_detected!("avx512bf16")
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has_bf16() -> bool {
    false
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            deter: 512,
            stoch: 32,
            classes: 32,
            units: 512,
            layers: 2,
            cnn_depth: 32,
            norm: true,
            act: Act::Silu,
            unimix: 0.01,
            free_nats: 1.0,
            dyn_scale: 0.5,
            rep_scale: 0.1,
            reward_scale: 1.0,
            cont_scale: 1.0,
            vector_scale: 1.0,
            penalty_by_continue: false,
            symlog: true,
            twohot: true,
            bins: 255,
            precision: Precision::Float32,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorCriticConfig {
    pub horizon: i64,
    pub gamma: f64,
    pub lambda: f64,
    pub entropy: f64,
    pub min_std: f64,
    pub max_std: f64,
    pub actor_grad: ActorGrad,
    /// REINFORCE's weight in the actor's objective when `actor_grad = "both"` (DreamerV2:
    /// 0.1); the rest is the gradient through the dynamics.
    pub actor_grad_mix: f64,
    /// Percentile return normalisation (DreamerV3); off: advantages as they are.
    pub return_norm: bool,
    /// Slow critic: EMA mix per update and weight of the regulariser toward it (DreamerV3),
    /// or a hard copy every `target_every` updates used for the returns (DreamerV2).
    pub slow_mix: f64,
    pub slow_reg: f64,
    pub target_every: u64,
    /// The task actor-critic's steering penalty (the paper's eq. 5, which InDRiVE adds to
    /// the exploration reward): -steer_penalty in imagination wherever |steer| >
    /// steer_delta; 0, the default, leaves the task reward as it is. A step in the action,
    /// it shapes REINFORCE and passes no gradient through the dynamics.
    pub steer_penalty: f64,
    pub steer_delta: f64,
    /// -this x |steer change| per decision on the task actor-critic's imagined reward (and
    /// the replay value loss's real one): a comfort term against steering that swings
    /// from one side to the other each step. 0, the default: none. Like the steering
    /// penalty, a function of the actions, exact in imagination, with no gradient through
    /// the dynamics. It needs the replayed batch (the first imagined step's change is
    /// from the action that led to its start), which the training loop always hands in.
    pub steer_change_penalty: f64,
    /// A binned actor: one list of values per action dimension (steer, then acceleration),
    /// and a categorical over each list (CarDreamer's discrete driving actions are such a
    /// grid). Empty, the default: the bounded normal.
    pub action_bins: Vec<Vec<f64>>,
    /// Weight of the replay value loss (DreamerV3's `repval`, 0.3 there): the critic also
    /// learns lambda-returns of the real rewards along the replayed sequences, bootstrapped
    /// from each start's imagined return (with `imag_last`, from the critic's own value at
    /// the steps before the starts). 0, the default: imagined returns only (the design
    /// note's critic).
    pub replay_value: f64,
    /// Imagination starts from the last this many posterior states of each replayed
    /// sequence only (DreamerV3's `imag_last`); 0, the default: from every one. Adjacent
    /// states of a sequence are much alike, and the actor-critic's cost grows with its
    /// starts: with 4 of 16 it is about a quarter, while the world model still learns
    /// from the whole batch. The last states have seen the most of their sequence.
    pub imag_last: i64,
    /// How many decisions each action dimension's choice lasts (steer, then
    /// acceleration; `hold.rs`): the policy chooses dimension d every `action_hold[d]`-th
    /// decision and at each episode's first, holding it in between, in the worlds, the
    /// evaluations and imagination. Empty, the default: every decision.
    pub action_hold: Vec<u64>,
}

impl Default for ActorCriticConfig {
    fn default() -> Self {
        ActorCriticConfig {
            horizon: 15,
            gamma: 0.99,
            lambda: 0.95,
            entropy: 3e-4,
            min_std: 0.1,
            max_std: 1.0,
            actor_grad: ActorGrad::Dynamics,
            actor_grad_mix: 0.1,
            return_norm: true,
            slow_mix: 0.02,
            slow_reg: 1.0,
            target_every: 0,
            steer_penalty: 0.0,
            steer_delta: 0.5,
            steer_change_penalty: 0.0,
            action_bins: Vec::new(),
            replay_value: 0.0,
            imag_last: 0,
            action_hold: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    pub model_lr: f64,
    pub model_eps: f64,
    pub model_clip: f64,
    pub actor_lr: f64,
    pub actor_eps: f64,
    pub actor_clip: f64,
    pub critic_lr: f64,
    pub critic_eps: f64,
    pub critic_clip: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            model_lr: 1e-4,
            model_eps: 1e-8,
            model_clip: 1000.0,
            actor_lr: 3e-5,
            actor_eps: 1e-5,
            actor_clip: 100.0,
            critic_lr: 3e-5,
            critic_eps: 1e-5,
            critic_clip: 100.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub batch: i64,
    pub seq: i64,
    /// Replayed steps per environment step.
    pub train_ratio: f64,
    /// Environment steps before the first update (at least batch x seq).
    pub prefill: u64,
    pub envs: usize,
    pub replay_capacity: usize,
    /// The share of each batch's sequences that hold an episode's terminal step (a crash,
    /// leaving the road, a stall), drawn among the replay's terminals (`Replay::sample`);
    /// the rest are uniform. 0: all uniform, as in DreamerV3. An episode ends in a terminal
    /// about once in a hundred decisions, too seldom in uniform sequences for the continue
    /// head to learn its chance; the `cpu` preset draws a quarter around terminals.
    pub terminal_share: f64,
    /// Where those sequences hold their terminal (`TerminalPlace`).
    pub terminal_place: TerminalPlace,
    pub eval_every: u64,
    pub eval_episodes: u64,
    pub checkpoint_minutes: f64,
    pub log_every: u64,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            batch: 16,
            seq: 64,
            train_ratio: 512.0,
            prefill: 2048,
            envs: 1,
            replay_capacity: 100_000,
            terminal_share: 0.0,
            terminal_place: TerminalPlace::Anywhere,
            eval_every: 10_000,
            eval_episodes: 5,
            checkpoint_minutes: 10.0,
            log_every: 1000,
            seed: 0,
        }
    }
}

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

/// Task-agnostic exploration (InDRiVE phase 1, design note section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExploreConfig {
    pub ensemble: crate::explore::DisagreementConfig,
    /// r = alpha r_ext + (1 - alpha) r_int (+ steering penalty); 0 in phase 1.
    pub alpha: f64,
    /// -steer_penalty whenever |steer| > steer_delta (paper eq. 5).
    pub steer_penalty: f64,
    pub steer_delta: f64,
    /// Also train a task actor-critic in imagination on the reward head (zero-shot).
    pub task_actor_critic: bool,
    /// Environment steps collected between rounds of updates (the paper: 1000).
    pub collect_chunk: u64,
    /// The intrinsic signal: latent disagreement (InDRiVE), RND or ICM.
    pub signal: Signal,
    /// Width of the feature RND and ICM predict.
    pub feature_dim: i64,
    /// ICM: weight of the forward loss against the inverse loss (Pathak et al.: 0.2).
    pub icm_beta: f64,
}

/// Which intrinsic reward drives exploration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Signal {
    /// Variance across an ensemble of latent forward models (Plan2Explore, InDRiVE).
    Disagreement,
    /// Error of a predictor of a fixed random network of the latent state.
    Rnd,
    /// Error of a forward model in a feature space shaped by an inverse model.
    Icm,
}

impl Signal {
    pub fn name(self) -> &'static str {
        match self {
            Signal::Disagreement => "disagreement",
            Signal::Rnd => "rnd",
            Signal::Icm => "icm",
        }
    }
}

/// Adaptation after exploration (`indrive finetune`, design note section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptConfig {
    /// Frozen (the paper): encoder, dynamics and decoders stay as exploration left them;
    /// only the reward head learns the task. Trained: the whole world model keeps learning.
    pub world_model: WorldModelMode,
    /// Updates of the reward head and the task actor-critic on the exploration run's own
    /// replay (its logged task rewards) before any task step: zero-shot in imagination.
    pub offline_updates: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WorldModelMode {
    Frozen,
    Trained,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        AdaptConfig {
            world_model: WorldModelMode::Frozen,
            offline_updates: 500,
        }
    }
}

impl Default for ExploreConfig {
    fn default() -> Self {
        ExploreConfig {
            ensemble: Default::default(),
            alpha: 0.0,
            steer_penalty: 0.5,
            steer_delta: 0.5,
            task_actor_critic: true,
            collect_chunk: 1000,
            signal: Signal::Disagreement,
            feature_dim: 64,
            icm_beta: 0.2,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub algo: Algo,
    pub model: ModelConfig,
    pub actor_critic: ActorCriticConfig,
    pub optim: OptimConfig,
    pub train: TrainConfig,
    pub env: EnvConfig,
    pub explore: ExploreConfig,
    pub adapt: AdaptConfig,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            algo: Algo::Dreamerv3,
            model: ModelConfig::default(),
            actor_critic: ActorCriticConfig::default(),
            optim: OptimConfig::default(),
            train: TrainConfig::default(),
            env: EnvConfig::default(),
            explore: ExploreConfig::default(),
            adapt: AdaptConfig::default(),
        }
    }
}

/// The presets shipped with indrive, by name.
pub const PRESETS: [(&str, &str); 4] = [
    ("tiny", include_str!("../../../presets/tiny.toml")),
    ("cpu", include_str!("../../../presets/cpu.toml")),
    ("paper", include_str!("../../../presets/paper.toml")),
    ("dreamerv2", include_str!("../../../presets/dreamerv2.toml")),
];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("unknown preset '{0}' (presets: tiny, cpu, paper)")]
    UnknownPreset(String),
    #[error("{origin}: {message}")]
    Bad { origin: String, message: String },
}

fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, o) => *b = o,
    }
}

fn parse_value(text: &str) -> toml::Value {
    // A bare word that is not a TOML value is a string: --set model.act=elu.
    toml::from_str::<toml::Table>(&format!("v = {text}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_string()))
}

/// Applies `key.path=value` overrides; every key must exist already (presets name them all).
fn apply_sets(value: &mut toml::Value, sets: &[String]) -> Result<(), ConfigError> {
    let bad = |origin: &str, e: String| ConfigError::Bad {
        origin: origin.to_string(),
        message: e,
    };
    for s in sets {
        let (path, raw) = s
            .split_once('=')
            .ok_or_else(|| bad("--set", format!("'{s}' is not key.path=value")))?;
        let mut over = parse_value(raw.trim());
        for key in path.trim().rsplit('.') {
            let mut t = toml::Table::new();
            t.insert(key.to_string(), over);
            over = toml::Value::Table(t);
        }
        // The key must already exist: presets name every key.
        let mut probe = &*value;
        for key in path.trim().split('.') {
            probe = probe
                .get(key)
                .ok_or_else(|| bad("--set", format!("unknown key '{path}'")))?;
        }
        merge(value, over);
    }
    Ok(())
}

impl Config {
    /// A preset, DreamerV2's changes on top when `algo` is dreamerv2, then each
    /// `key.path=value` override. Unknown keys and bad values are errors that name them.
    pub fn build(preset: &str, algo: Algo, sets: &[String]) -> Result<Config, ConfigError> {
        let text = PRESETS
            .iter()
            .find(|(n, _)| *n == preset && *n != "dreamerv2")
            .map(|(_, t)| *t)
            .ok_or_else(|| ConfigError::UnknownPreset(preset.to_string()))?;
        let mut value = toml::Value::try_from(Config::default()).expect("defaults serialise");
        let origin = format!("presets/{preset}.toml");
        let bad = |origin: &str, e: String| ConfigError::Bad {
            origin: origin.to_string(),
            message: e,
        };
        let over: toml::Value = toml::from_str(text).map_err(|e| bad(&origin, e.to_string()))?;
        merge(&mut value, over);
        if algo == Algo::Dreamerv2 {
            let v2: toml::Value = toml::from_str(PRESETS[3].1)
                .map_err(|e| bad("presets/dreamerv2.toml", e.to_string()))?;
            merge(&mut value, v2);
        }
        apply_sets(&mut value, sets)?;
        let cfg: Config = value
            .try_into()
            .map_err(|e: toml::de::Error| bad("configuration", e.to_string()))?;
        cfg.check()?;
        Ok(cfg)
    }

    /// This configuration with `key.path=value` overrides on top (adaptation starts from
    /// the exploration run's own configuration).
    pub fn with_sets(&self, sets: &[String]) -> Result<Config, ConfigError> {
        let mut value = toml::Value::try_from(self).expect("configurations serialise");
        apply_sets(&mut value, sets)?;
        let cfg: Config = value
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Bad {
                origin: "configuration".into(),
                message: e.to_string(),
            })?;
        cfg.check()?;
        Ok(cfg)
    }

    /// What the continue head charges an imagined end (`model.penalty_by_continue`): the
    /// world's infraction penalty, or 0 where the reward head learns it.
    pub fn end_penalty(&self) -> f64 {
        if self.model.penalty_by_continue {
            self.env.infraction_penalty
        } else {
            0.0
        }
    }

    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |m: String| {
            Err(ConfigError::Bad {
                origin: "configuration".into(),
                message: m,
            })
        };
        let img = self.env.image;
        if !(16..=256).contains(&img) || !img.is_power_of_two() {
            return bad(format!(
                "env.image must be a power of two from 16 to 256, got {img}"
            ));
        }
        if self.train.batch < 1 || self.train.seq < 2 {
            return bad(format!(
                "train.batch must be >= 1 and train.seq >= 2, got {} and {}",
                self.train.batch, self.train.seq
            ));
        }
        if !(0.0..=1.0).contains(&self.train.terminal_share) {
            return bad(format!(
                "train.terminal_share must be from 0 to 1, got {}",
                self.train.terminal_share
            ));
        }
        if self.train.train_ratio.is_nan() || self.train.train_ratio <= 0.0 {
            return bad(format!(
                "train.train_ratio must be positive, got {}",
                self.train.train_ratio
            ));
        }
        if self.model.deter < 1
            || self.model.stoch < 1
            || self.model.classes < 2
            || self.model.units < 1
        {
            return bad("model sizes must be positive (classes at least 2)".into());
        }
        if self.train.envs == 0 {
            return bad("train.envs must be at least 1".into());
        }
        if self.env.action_repeat == 0 {
            return bad("env.action_repeat must be at least 1".into());
        }
        // Lists with one entry per action dimension, or none.
        let per_dimension = |key: &str, what: &str, len: usize| {
            if len != 0 && len != indrive_world::control::ACTION_DIM as usize {
                return bad(format!(
                    "actor_critic.{key} must hold {} {what} (steer, acceleration) or none, got {len}",
                    indrive_world::control::ACTION_DIM
                ));
            }
            Ok(())
        };
        let bins = &self.actor_critic.action_bins;
        per_dimension("action_bins", "lists", bins.len())?;
        for (d, v) in bins.iter().enumerate() {
            let ascending = v.windows(2).all(|w| w[0] < w[1]);
            if v.len() < 2 || !ascending || v.iter().any(|x| !(-1.0..=1.0).contains(x)) {
                return bad(format!(
                    "actor_critic.action_bins[{d}] must be at least 2 ascending values in [-1, 1], got {v:?}"
                ));
            }
        }
        let hold = &self.actor_critic.action_hold;
        per_dimension("action_hold", "entries", hold.len())?;
        if hold.contains(&0) {
            return bad(format!(
                "actor_critic.action_hold must be at least 1 decision per choice, got {hold:?}"
            ));
        }
        let mix = self.actor_critic.actor_grad_mix;
        if !(0.0..=1.0).contains(&mix) {
            return bad(format!(
                "actor_critic.actor_grad_mix must be from 0 to 1, got {mix}"
            ));
        }
        // A finite number within `range`, or an error naming the key and what it must be.
        let within = |key: &str, v: f64, range: std::ops::RangeInclusive<f64>, what: &str| {
            if v.is_finite() && range.contains(&v) {
                Ok(())
            } else {
                bad(format!("{key} must be {what}, got {v}"))
            }
        };
        within(
            "env.cruise_speed",
            self.env.cruise_speed,
            0.0..=30.0,
            "a speed from 0 (off) to 30 m/s",
        )?;
        within(
            "actor_critic.steer_change_penalty",
            self.actor_critic.steer_change_penalty,
            0.0..=f64::INFINITY,
            "0 or more",
        )?;
        for (key, v, what) in [
            (
                "model.reward_scale",
                self.model.reward_scale,
                "a weight (0 or more)",
            ),
            (
                "model.cont_scale",
                self.model.cont_scale,
                "a weight (0 or more)",
            ),
            (
                "model.vector_scale",
                self.model.vector_scale,
                "a weight (0 or more)",
            ),
            (
                "env.infraction_penalty",
                self.env.infraction_penalty,
                "a penalty (0 or more)",
            ),
        ] {
            within(key, v, 0.0..=f64::INFINITY, what)?;
        }
        within(
            "actor_critic.replay_value",
            self.actor_critic.replay_value,
            0.0..=f64::INFINITY,
            "a weight (0 or more)",
        )?;
        let last = self.actor_critic.imag_last;
        if last < 0 || last > self.train.seq {
            return bad(format!(
                "actor_critic.imag_last must be 0 (every state) or a number of states up to train.seq = {}, got {last}",
                self.train.seq
            ));
        }
        let stall = self.env.train_stall_seconds;
        if !(stall.is_finite() && stall >= 0.0) {
            return bad(format!(
                "env.train_stall_seconds must be 0 (env.stall_seconds) or a time in seconds, got {stall}"
            ));
        }
        within(
            "env.route_width",
            self.env.route_width,
            0.0..=f64::INFINITY,
            "a width in metres (0 or more)",
        )?;
        Ok(())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }

    /// Every setting as `--set` names it (dotted), with its value as TOML writes it.
    pub fn settings(&self) -> BTreeMap<String, String> {
        fn flatten(prefix: &str, v: &toml::Value, out: &mut BTreeMap<String, String>) {
            match v {
                toml::Value::Table(t) => {
                    for (k, v) in t {
                        let key = if prefix.is_empty() {
                            k.clone()
                        } else {
                            format!("{prefix}.{k}")
                        };
                        flatten(&key, v, out);
                    }
                }
                other => {
                    out.insert(prefix.to_string(), other.to_string());
                }
            }
        }
        let mut out = BTreeMap::new();
        flatten(
            "",
            &toml::Value::try_from(self).expect("configurations serialise"),
            &mut out,
        );
        out
    }

    /// The keys (dotted, as `--set` names them) whose values differ from `other`'s, with
    /// this configuration's value and the other's, in key order.
    pub fn differences(&self, other: &Config) -> Vec<(String, String, String)> {
        let (mine, theirs) = (self.settings(), other.settings());
        let keys: std::collections::BTreeSet<&String> = mine.keys().chain(theirs.keys()).collect();
        let missing = || "(none)".to_string();
        keys.into_iter()
            .filter(|k| mine.get(*k) != theirs.get(*k))
            .map(|k| {
                let a = mine.get(k).cloned().unwrap_or_else(missing);
                let b = theirs.get(k).cloned().unwrap_or_else(missing);
                (k.clone(), a, b)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error the tiny preset gives with `sets`, as text (and a failure if it builds).
    fn error_of(sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::build("tiny", Algo::Dreamerv3, &sets)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn presets_load_and_differ() {
        let tiny = Config::build("tiny", Algo::Dreamerv3, &[]).unwrap();
        let cpu = Config::build("cpu", Algo::Dreamerv3, &[]).unwrap();
        let paper = Config::build("paper", Algo::Dreamerv3, &[]).unwrap();
        assert!(tiny.model.deter < cpu.model.deter);
        assert_eq!(paper.env.image, 128);
        assert_eq!(paper.env.frames, 4);
        let v2 = Config::build("cpu", Algo::Dreamerv2, &[]).unwrap();
        assert!(!v2.model.twohot && !v2.model.symlog && v2.model.unimix == 0.0);
        assert_eq!(v2.model.act, Act::Elu);
    }

    #[test]
    fn loss_scales_and_the_infraction_penalty_are_weights() {
        let c = Config::build(
            "tiny",
            Algo::Dreamerv3,
            &[
                "model.cont_scale=5".into(),
                "env.infraction_penalty=30".into(),
            ],
        )
        .unwrap();
        assert_eq!((c.model.cont_scale, c.model.reward_scale), (5.0, 1.0));
        assert_eq!(c.env.infraction_penalty, 30.0);
        for key in [
            "model.reward_scale",
            "model.cont_scale",
            "model.vector_scale",
            "env.infraction_penalty",
        ] {
            let e = error_of(&[&format!("{key}=-1")]);
            assert!(e.contains(key), "{e}");
        }
    }

    #[test]
    fn overrides_and_their_errors() {
        let c = Config::build(
            "tiny",
            Algo::Dreamerv3,
            &["model.deter=96".into(), "model.act=elu".into()],
        )
        .unwrap();
        assert_eq!((c.model.deter, c.model.act), (96, Act::Elu));
        let e = error_of(&["model.detr=96"]);
        assert!(e.contains("unknown key 'model.detr'"), "{e}");
        let e = error_of(&["model.deter=big"]);
        assert!(e.contains("deter"), "{e}");
        let e = error_of(&["env.image=48"]);
        assert!(e.contains("env.image must be a power of two"), "{e}");
        let e = error_of(&["env.action_repeat=0"]);
        assert!(e.contains("env.action_repeat"), "{e}");
        let c = Config::build(
            "tiny",
            Algo::Dreamerv3,
            &["train.terminal_place=ahead".into()],
        )
        .unwrap();
        assert_eq!(c.train.terminal_place, TerminalPlace::Ahead);
        let e = error_of(&["train.terminal_place=behind"]);
        assert!(e.contains("terminal_place"), "{e}");
        for share in ["-0.1", "1.5", "nan"] {
            let set = format!("train.terminal_share={share}");
            let e = error_of(&[&set]);
            assert!(e.contains("train.terminal_share"), "{share}: {e}");
        }
        let e = error_of(&["env.route_width=-1"]);
        assert!(e.contains("env.route_width"), "{e}");
        for (set, key) in [
            ("env.cruise_speed=-1", "env.cruise_speed"),
            ("env.cruise_speed=40", "env.cruise_speed"),
            (
                "actor_critic.replay_value=-0.3",
                "actor_critic.replay_value",
            ),
            (
                "actor_critic.steer_change_penalty=-1",
                "actor_critic.steer_change_penalty",
            ),
            ("actor_critic.imag_last=-1", "actor_critic.imag_last"),
            ("actor_critic.imag_last=1000", "actor_critic.imag_last"),
            ("env.train_stall_seconds=-1", "env.train_stall_seconds"),
            (
                "actor_critic.action_hold=[1, 0]",
                "actor_critic.action_hold",
            ),
            ("actor_critic.action_hold=[5]", "actor_critic.action_hold"),
        ] {
            let e = error_of(&[set]);
            assert!(e.contains(key), "{set}: {e}");
        }
        // The replay value loss runs along whole sequences with imag_last too.
        assert!(Config::build(
            "tiny",
            Algo::Dreamerv3,
            &[
                "actor_critic.imag_last=2".into(),
                "actor_critic.replay_value=0.3".into(),
            ],
        )
        .is_ok());
        let e = error_of(&["model.precision=half"]);
        assert!(e.contains("precision"), "{e}");
        let c = Config::build(
            "tiny",
            Algo::Dreamerv3,
            &["model.precision=bfloat16_activations".into()],
        )
        .unwrap();
        assert_eq!(c.model.precision, Precision::Bfloat16Activations);
        let c = Config::build(
            "tiny",
            Algo::Dreamerv3,
            &[
                "actor_critic.actor_grad=both".into(),
                "actor_critic.actor_grad_mix=0.3".into(),
            ],
        )
        .unwrap();
        assert_eq!(
            (c.actor_critic.actor_grad, c.actor_critic.actor_grad_mix),
            (ActorGrad::Both, 0.3)
        );
        let e = error_of(&["actor_critic.actor_grad_mix=1.5"]);
        assert!(e.contains("actor_grad_mix"), "{e}");
        let bins = |v: &str| {
            Config::build(
                "tiny",
                Algo::Dreamerv3,
                &[format!("actor_critic.action_bins={v}")],
            )
        };
        let c = bins("[[-0.6, 0.0, 0.6], [-0.5, 0.0, 0.5]]").unwrap();
        assert_eq!(c.actor_critic.action_bins[0], vec![-0.6, 0.0, 0.6]);
        for bad in [
            "[[-0.6, 0.0, 0.6]]",
            "[[0.6, 0.0], [0.0, 1.0]]",
            "[[0.0, 2.0], [0.0, 1.0]]",
        ] {
            let e = bins(bad).unwrap_err().to_string();
            assert!(e.contains("actor_critic.action_bins"), "{bad}: {e}");
        }
        assert!(Config::build("huge", Algo::Dreamerv3, &[]).is_err());
    }

    /// The settings table of docs/learner.md, its first three columns from the code: key,
    /// default, and the presets that change it with their values.
    fn settings_rows() -> Vec<(String, String, String)> {
        let default = Config::default();
        let presets: Vec<(&str, Config)> = ["tiny", "cpu", "paper"]
            .iter()
            .map(|p| (*p, Config::build(p, Algo::Dreamerv3, &[]).unwrap()))
            .collect();
        let v2 = Config::build("tiny", Algo::Dreamerv2, &[]).unwrap();
        let tiny = &presets[0].1;
        default
            .settings()
            .into_iter()
            .filter(|(k, _)| k != "algo")
            .map(|(key, value)| {
                let mut changed: Vec<String> = presets
                    .iter()
                    .filter_map(|(name, c)| {
                        let v = &c.settings()[&key];
                        (*v != value).then(|| format!("{name} `{v}`"))
                    })
                    .collect();
                let (v2v, tv) = (&v2.settings()[&key], &tiny.settings()[&key]);
                if v2v != tv {
                    changed.push(format!("v2 `{v2v}`"));
                }
                (format!("`{key}`"), format!("`{value}`"), changed.join(", "))
            })
            .collect()
    }

    #[test]
    fn the_learner_doc_lists_every_setting() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/learner.md");
        let doc = std::fs::read_to_string(&path).unwrap();
        let (begin, end) = ("<!-- settings:begin -->\n", "<!-- settings:end -->");
        let (a, b) = (
            doc.find(begin).unwrap() + begin.len(),
            doc.find(end).unwrap(),
        );
        // The description column of each key, as the doc has it.
        let described: BTreeMap<String, String> = doc[a..b]
            .lines()
            .filter(|l| l.starts_with("| `"))
            .filter_map(|l| {
                let cells: Vec<&str> = l.trim_matches('|').split(" | ").collect();
                Some((
                    cells.first()?.trim().to_string(),
                    cells.get(3)?.trim().to_string(),
                ))
            })
            .collect();
        let mut table =
            String::from("| key | default | presets | what it does |\n|---|---|---|---|\n");
        for (key, default, presets) in settings_rows() {
            let what = described.get(&key).cloned().unwrap_or_default();
            table += &format!("| {key} | {default} | {presets} | {what} |\n");
        }
        let want = format!("{}{}{}", &doc[..a], table, &doc[b..]);
        if std::env::var_os("INDRIVE_BLESS").is_some() {
            std::fs::write(&path, &want).unwrap();
        }
        assert!(
            doc == want,
            "{} is out of date with the configuration (INDRIVE_BLESS=1 rewrites it)",
            path.display()
        );
        for (key, what) in &described {
            assert!(
                !what.is_empty(),
                "{key} has no description in {}",
                path.display()
            );
        }
    }

    #[test]
    fn retired_settings_are_unknown_keys() {
        // Settings that no preset used and no measurement supported are gone: a run
        // config or --set naming one is refused with the key, not silently ignored.
        for key in [
            "actor_critic.entropy_floor=[0.0, 0.5]",
            "actor_critic.lookahead_eta=0.1",
            "actor_critic.actor_grad_dims=[\"reinforce\", \"dynamics\"]",
            "actor_critic.standing_steer_penalty=0.1",
            "train.burst_chance=0.1",
            "train.cont_importance=true",
            "train.prefill_hold=5",
            "train.driveoff_chance=0.2",
            "train.driveoff_steer=5",
            "train.driveoff_hold=15",
            "env.steer_rate=0.2",
            "env.stop_line=true",
            "env.red_light_ends=true",
        ] {
            let e = error_of(&[key]);
            let name = key.split('=').next().unwrap();
            assert!(e.contains(name), "{key}: {e}");
        }
    }

    #[test]
    fn auto_precision_is_bfloat16_only_where_the_device_has_it() {
        let c = Config::build("cpu", Algo::Dreamerv3, &[]).unwrap();
        assert_eq!(
            c.model.precision,
            Precision::Auto,
            "the cpu preset chooses by machine"
        );
        let gpu = tch::Device::Cuda(0);
        assert_eq!(Precision::Auto.resolve(gpu), Precision::Bfloat16);
        let here = Precision::Auto.resolve(tch::Device::Cpu);
        let expected = if native_bf16(tch::Device::Cpu) {
            Precision::Bfloat16
        } else {
            Precision::Float32
        };
        assert_eq!(here, expected);
        // A precision that is named is kept on every device.
        for p in [
            Precision::Float32,
            Precision::Bfloat16,
            Precision::Bfloat16Activations,
        ] {
            assert_eq!(p.resolve(tch::Device::Cpu), p);
            assert_eq!(p.resolve(gpu), p);
        }
        let c = Config::build("tiny", Algo::Dreamerv3, &["model.precision=auto".into()]).unwrap();
        assert_eq!(c.model.precision, Precision::Auto);
    }

    #[test]
    fn differences_name_the_keys_and_both_values() {
        let a = Config::build("tiny", Algo::Dreamerv3, &[]).unwrap();
        assert!(a.differences(&a.clone()).is_empty());
        let b = a
            .with_sets(&["model.deter=96".into(), "train.batch=3".into()])
            .unwrap();
        let d = a.differences(&b);
        let keys: Vec<&str> = d.iter().map(|(k, _, _)| k.as_str()).collect();
        assert_eq!(keys, vec!["model.deter", "train.batch"]);
        assert_eq!(d[0].2, "96");
        assert_eq!(d[0].1, a.model.deter.to_string());
    }
}
