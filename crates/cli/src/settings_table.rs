//! Table I's full list of settings: every setting in which any run of an experiment differs
//! from DreamerV3's defaults (`Config::default()`), with each run's value, so that what
//! each arm was given, and where the arms differ, can be read off one table.

use std::fmt::Write as _;

use indrive_agent::config::Config;

/// A Markdown table with a row for each setting (as `--set` names it) that differs from
/// the default in at least one of `runs`, and a column for each run.
pub fn settings_table(runs: &[(&str, &Config)]) -> String {
    let default = Config::default().settings();
    let each: Vec<_> = runs.iter().map(|(_, c)| c.settings()).collect();
    let mut keys: Vec<&String> = each.iter().flat_map(|s| s.keys()).collect();
    keys.sort();
    keys.dedup();
    let none = "none".to_string();
    let mut md = String::from("| setting | DreamerV3 default |");
    for (name, _) in runs {
        md += &format!(" {name} |");
    }
    md += &format!("\n|---|---|{}\n", "---|".repeat(runs.len()));
    for key in keys {
        let base = default.get(key).unwrap_or(&none);
        let values: Vec<&String> = each.iter().map(|s| s.get(key).unwrap_or(&none)).collect();
        if values.iter().all(|v| *v == base) {
            continue;
        }
        let _ = write!(md, "| `{key}` | {} |", cell(base));
        for v in values {
            let _ = write!(md, " {} |", cell(v));
        }
        md.push('\n');
    }
    md
}

/// A value as a table cell: `|` would end the cell.
fn cell(v: &str) -> String {
    v.replace('|', "\\|")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(sets: &[&str]) -> Config {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::default().with_sets(&sets).unwrap()
    }

    #[test]
    fn lists_each_setting_any_run_changed_with_every_runs_value() {
        let (a, b) = (
            with(&["model.deter=256", "train.batch=32"]),
            with(&["model.deter=256"]),
        );
        let runs = [("a", &a), ("b", &b)];
        let md = settings_table(&runs);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines[0], "| setting | DreamerV3 default | a | b |");
        assert_eq!(lines[1], "|---|---|---|---|");
        let d = Config::default();
        // Two settings differ somewhere, in key order; the rest of the defaults are left out.
        assert_eq!(lines.len(), 4, "{md}");
        assert_eq!(
            lines[2],
            format!("| `model.deter` | {} | 256 | 256 |", d.model.deter)
        );
        assert_eq!(
            lines[3],
            format!("| `train.batch` | {0} | 32 | {0} |", d.train.batch)
        );
    }

    #[test]
    fn runs_at_the_defaults_give_no_rows() {
        let md = settings_table(&[("a", &Config::default())]);
        assert_eq!(md.lines().count(), 2, "{md}");
    }
}
