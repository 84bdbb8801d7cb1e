//! What an experiment is made of: the experiment presets (`Plan`), the agents of the
//! paper's Table II, and one evaluated agent in one town (`Row`), shared by the protocol's
//! stages (`experiment_cmd.rs`) and the report (`report.rs`).

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// The experiment presets shipped with indrive.
pub const PLANS: [(&str, &str); 4] = [
    (
        "smoke",
        include_str!("../../../presets/experiment/smoke.toml"),
    ),
    (
        "quick",
        include_str!("../../../presets/experiment/quick.toml"),
    ),
    ("cpu", include_str!("../../../presets/experiment/cpu.toml")),
    (
        "paper",
        include_str!("../../../presets/experiment/paper.toml"),
    ),
];

/// What an experiment preset decides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// The experiment preset's name.
    #[serde(default)]
    pub name: String,
    /// The agent preset of every run, and overrides applied to all of them.
    pub agent_preset: String,
    pub sets: Vec<String>,
    /// Overrides over `sets` for the runs that learn a task (InDRiVE's adaptation and the
    /// baselines from scratch), not for the exploration.
    #[serde(default)]
    pub task_sets: Vec<String>,
    pub explore_steps: u64,
    /// Task steps of few-shot adaptation; the baselines from scratch get
    /// explore_steps + finetune_steps.
    pub finetune_steps: u64,
    /// Updates in imagination on the exploration data before any task step.
    pub offline_updates: u64,
    pub eval_episodes: u64,
    pub tasks: Vec<String>,
    pub seen: String,
    pub unseen: String,
    pub videos: bool,
    /// The agents trained from scratch beside InDRiVE: `dreamerv3`, `dreamerv2`.
    #[serde(default = "both_baselines")]
    pub baselines: Vec<String>,
    /// Each baseline also at the few-shot's task steps alone, not only at InDRiVE's total.
    #[serde(default)]
    pub baselines_at_task_steps: bool,
}

fn both_baselines() -> Vec<String> {
    vec!["dreamerv3".into(), "dreamerv2".into()]
}

impl Plan {
    pub fn scratch_steps(&self) -> u64 {
        self.explore_steps + self.finetune_steps
    }

    /// The overrides of a run that learns a task: `sets`, then `task_sets`.
    pub fn task_run_sets(&self) -> Vec<String> {
        [&self.sets[..], &self.task_sets[..]].concat()
    }
}

/// One evaluated agent in one town: a row of Table II.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    pub id: String,
    pub model: String,
    pub task: String,
    /// "seen" or "unseen".
    pub town: String,
    pub map: String,
    /// Env steps without task reward (exploration) and with it.
    pub explore_steps: u64,
    pub task_steps: u64,
    pub eval_episodes: u64,
    pub success_rate: f64,
    pub infraction_rate: f64,
    pub mean_return: f64,
    #[serde(default)]
    pub mean_distance_m: f64,
    /// The same episodes' mean return under every task's reward.
    pub task_returns: BTreeMap<String, f64>,
    pub end_causes: BTreeMap<String, u64>,
    /// The collisions by what was hit (rows written before this was counted have none).
    #[serde(default)]
    pub collisions: BTreeMap<String, u64>,
    /// Decisions after the random prefill, in every training run behind this agent
    /// (exploration and adaptation for InDRiVE), whose action was not the acting policy's
    /// own sample.
    #[serde(default)]
    pub overridden_decisions: u64,
    /// How the successful episodes drove, read from the evaluation's episode ends
    /// (`ends/ID.csv`) by the report: a success that creeps drives little, slowly. None
    /// where no episode succeeded or the ends were not written.
    #[serde(skip)]
    pub success: Option<SuccessDrive>,
}

/// The successful episodes of an evaluation: their mean distance, and their speed (their
/// metres over their seconds, all of them together).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuccessDrive {
    pub metres: f64,
    pub speed_m_s: f64,
}

/// The agents of Table II, in the report's order.
pub const MODELS: [(&str, &str); 7] = [
    (
        "indrive-zeroshot-explore",
        "InDRiVE zero-shot (exploration policy)",
    ),
    ("indrive-zeroshot", "InDRiVE zero-shot (imagination)"),
    ("indrive-fewshot", "InDRiVE few-shot"),
    ("dreamerv3", "DreamerV3 from scratch"),
    ("dreamerv2", "DreamerV2 from scratch"),
    (
        "dreamerv3-task",
        "DreamerV3 from scratch, the few-shot's task steps",
    ),
    (
        "dreamerv2-task",
        "DreamerV2 from scratch, the few-shot's task steps",
    ),
];

/// The runs that train on `task` (InDRiVE's few-shot adaptation and the baselines from
/// scratch), by folder name, with the model names the report gives them.
pub fn task_runs(task: indrive_world::task::Task) -> [(String, &'static str); 3] {
    let t = task.short();
    [
        (format!("indrive-{t}"), model_name("indrive-fewshot")),
        (format!("dreamerv3-{t}"), model_name("dreamerv3")),
        (format!("dreamerv2-{t}"), model_name("dreamerv2")),
    ]
}

pub fn model_name(key: &str) -> &'static str {
    MODELS
        .iter()
        .find(|(k, _)| *k == key)
        .map_or("?", |(_, n)| *n)
}

pub fn plan_of(name: &str) -> Result<Plan> {
    let text = PLANS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .with_context(|| format!("--preset must be smoke, quick, cpu or paper, got '{name}'"))?;
    let mut plan: Plan = toml::from_str(text)
        .with_context(|| format!("presets/experiment/{name}.toml: not an experiment plan"))?;
    plan.name = name.to_string();
    if let Some(b) = plan
        .baselines
        .iter()
        .find(|b| !["dreamerv3", "dreamerv2"].contains(&b.as_str()))
    {
        anyhow::bail!(
            "presets/experiment/{name}.toml: baselines holds '{b}'; they are dreamerv3 and dreamerv2"
        );
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_plan_reads_and_names_its_baselines() {
        for (name, _) in PLANS {
            let p = plan_of(name).unwrap();
            assert_eq!(p.name, name);
            assert!(!p.baselines.is_empty(), "{name}");
        }
        // A plan that does not say trains both, at InDRiVE's total steps only.
        let smoke = plan_of("smoke").unwrap();
        assert_eq!(smoke.baselines, ["dreamerv3", "dreamerv2"]);
        assert!(!smoke.baselines_at_task_steps);
        let quick = plan_of("quick").unwrap();
        assert_eq!(quick.baselines, ["dreamerv3"]);
        assert_eq!(quick.tasks, ["lf"]);
        assert!(plan_of("paper").unwrap().baselines_at_task_steps);
        let e = plan_of("fast").unwrap_err().to_string();
        assert!(e.contains("smoke, quick, cpu or paper"), "{e}");
    }
}
