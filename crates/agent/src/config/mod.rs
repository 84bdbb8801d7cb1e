//! The run configuration: one section a file, each with its own checks, the presets merged
//! over the defaults, and `--set key.path=value` overrides. Every key is named as `--set`
//! names it in errors and in docs/learner.md.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

mod actor_critic;
mod env;
mod explore;
mod model;
mod optim;
mod train;

pub use actor_critic::{ActorCriticConfig, ActorGrad};
pub use env::EnvConfig;
pub use explore::{AdaptConfig, DisagreementConfig, ExploreConfig, Signal, WorldModelMode};
pub use model::{native_bf16, ModelConfig, Precision};
pub use optim::OptimConfig;
pub use train::{TerminalPlace, TrainConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Dreamerv3,
    Dreamerv2,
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

/// A finite number within `range`, or an error naming the key and what it must be.
fn within(
    key: &str,
    v: f64,
    range: std::ops::RangeInclusive<f64>,
    what: &str,
) -> Result<(), String> {
    if v.is_finite() && range.contains(&v) {
        Ok(())
    } else {
        Err(format!("{key} must be {what}, got {v}"))
    }
}

/// The presets shipped with indrive, by name.
pub const PRESETS: [(&str, &str); 4] = [
    ("tiny", include_str!("../../../../presets/tiny.toml")),
    ("cpu", include_str!("../../../../presets/cpu.toml")),
    ("paper", include_str!("../../../../presets/paper.toml")),
    (
        "dreamerv2",
        include_str!("../../../../presets/dreamerv2.toml"),
    ),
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
            self.env.world.rewards.infraction_penalty
        } else {
            0.0
        }
    }

    /// Every section's own checks, then those across sections; the first that fails is
    /// the error, naming the key.
    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |message: String| ConfigError::Bad {
            origin: "configuration".into(),
            message,
        };
        self.model.check().map_err(bad)?;
        self.actor_critic.check().map_err(bad)?;
        self.train.check().map_err(bad)?;
        self.env.check().map_err(bad)?;
        let last = self.actor_critic.imag_last;
        if last < 0 || last > self.train.seq {
            return Err(bad(format!(
                "actor_critic.imag_last must be 0 (every state) or a number of states up to train.seq = {}, got {last}",
                self.train.seq
            )));
        }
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
    use crate::nn::layers::Act;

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
        assert_eq!(paper.env.world.bev.size, 128);
        assert_eq!(paper.env.world.bev.frames, 4);
        // Every preset's view is 32 m across.
        for c in [&tiny, &cpu, &paper] {
            assert_eq!(c.env.world.bev.size as f64 * c.env.world.bev.res, 32.0);
        }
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
                "env.world.rewards.infraction_penalty=30".into(),
            ],
        )
        .unwrap();
        assert_eq!((c.model.cont_scale, c.model.reward_scale), (5.0, 1.0));
        assert_eq!(c.env.world.rewards.infraction_penalty, 30.0);
        for key in [
            "model.reward_scale",
            "model.cont_scale",
            "model.vector_scale",
            "env.world.rewards.infraction_penalty",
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
        let e = error_of(&["env.world.bev.size=48"]);
        assert!(
            e.contains("env.world.bev.size must be a power of two"),
            "{e}"
        );
        // The world's own checks, named under env.world.
        let e = error_of(&["env.world.episode_steps=0"]);
        assert!(
            e.contains("env.world") && e.contains("episode_steps"),
            "{e}"
        );
        let e = error_of(&["env.world.density=rush"]);
        assert!(e.contains("density") && e.contains("rush"), "{e}");
        // The old flat keys of the world are gone: the world's settings live under it.
        let e = error_of(&["env.image=32"]);
        assert!(e.contains("env.image"), "{e}");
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
        let e = error_of(&["env.world.bev.route_width=-1"]);
        assert!(e.contains("env.world.bev.route_width"), "{e}");
        for (set, key) in [
            ("env.cruise_speed=-1", "env.cruise_speed"),
            ("env.cruise_speed=40", "env.cruise_speed"),
            (
                "actor_critic.replay_value=-0.3",
                "actor_critic.replay_value",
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
            "actor_critic.steer_change_penalty=0.5",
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
