//! `[train]`: the training loop: batch, train ratio, prefill, worlds, replay, evaluations,
//! checkpoints and the seed.

use serde::{Deserialize, Serialize};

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
            checkpoint_minutes: 3.0,
            log_every: 1000,
            seed: 0,
        }
    }
}

impl TrainConfig {
    pub(super) fn check(&self) -> Result<(), String> {
        if self.batch < 1 || self.seq < 2 {
            return Err(format!(
                "train.batch must be >= 1 and train.seq >= 2, got {} and {}",
                self.batch, self.seq
            ));
        }
        if !(0.0..=1.0).contains(&self.terminal_share) {
            return Err(format!(
                "train.terminal_share must be from 0 to 1, got {}",
                self.terminal_share
            ));
        }
        if self.train_ratio.is_nan() || self.train_ratio <= 0.0 {
            return Err(format!(
                "train.train_ratio must be positive, got {}",
                self.train_ratio
            ));
        }
        if self.envs == 0 {
            return Err("train.envs must be at least 1".into());
        }
        Ok(())
    }
}
