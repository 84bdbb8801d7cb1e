//! The `indrive` binary: JSON on the last line, clear errors with non-zero exits.

use std::process::Command;

fn indrive(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_indrive"))
        .args(args)
        .output()
        .expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn last_json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout.lines().last().expect("output")).expect("last line is JSON")
}

#[test]
fn map_commands_report_json() {
    let (code, out, _) = indrive(&["map", "list", "--json"]);
    assert_eq!(code, 0);
    assert_eq!(last_json(&out)["towns"][0], "town-seen");
    let (code, out, _) = indrive(&["map", "info", "town-unseen", "--json"]);
    assert_eq!(code, 0);
    let v = last_json(&out);
    assert_eq!(v["junctions"], 8);
    assert!(v["driving_length_m"].as_f64().unwrap() > 2000.0);
}

#[test]
fn waypoints_follow_the_reading_schema() {
    let dir = std::env::temp_dir().join(format!("indrive-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let q = dir.join("q.json");
    std::fs::write(&q, r#"[{"qx": 10.0, "qy": 0.0}, {"qx": 50.0, "qy": 62.0}]"#).unwrap();
    let out = dir.join("w.json");
    let (code, _, err) = indrive(&[
        "map",
        "waypoints",
        "town-unseen",
        "--project",
        q.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let r: indrive_world::map::reading::Reading =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(r.waypoints.len() > 1000 && !r.topology.is_empty());
    assert_eq!(r.projections.len(), 2);
    // Our own reading agrees with itself through `map compare`.
    let (code, out, _) = indrive(&[
        "map",
        "compare",
        "town-unseen",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0);
    assert_eq!(last_json(&out)["position_failures"], 0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_maps_and_arguments_fail_clearly() {
    let dir = std::env::temp_dir().join(format!("indrive-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.xodr");
    std::fs::write(
        &bad,
        "<OpenDRIVE>\n<road id=\"1\" length=\"-3\"/>\n</OpenDRIVE>\n",
    )
    .unwrap();
    let (code, _, err) = indrive(&["map", "info", bad.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(
        err.contains("bad.xodr:2: road 1: length must be positive"),
        "{err}"
    );
    let (code, _, err) = indrive(&["map", "info", "no-such-town"]);
    assert_eq!(code, 1);
    assert!(err.contains("neither a file nor a built-in town"), "{err}");
    let (code, _, err) = indrive(&["sim", "run", "town-unseen", "--task", "parking"]);
    assert_eq!(code, 1);
    assert!(err.contains("--task must be lf, ca or lfca"), "{err}");
    let (code, _, err) = indrive(&["sim", "run", "town-unseen", "--density", "rush-hour"]);
    assert_eq!(code, 1);
    assert!(err.contains("--density"), "{err}");
    let (code, _, _) = indrive(&["map", "waypoints", "town-unseen", "--spacing", "0"]);
    assert_eq!(code, 1);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn sim_run_reports_rates() {
    let (code, out, err) = indrive(&[
        "sim",
        "run",
        "town-unseen",
        "--episodes",
        "2",
        "--episode-steps",
        "200",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v = last_json(&out);
    assert_eq!(v["episodes"], 2);
    let s = v["success_rate"].as_f64().unwrap();
    let i = v["infraction_rate"].as_f64().unwrap();
    assert!((0.0..=100.0).contains(&s) && (0.0..=100.0).contains(&i) && s + i <= 100.0);
    let total: u64 = v["end_causes"]
        .as_object()
        .unwrap()
        .values()
        .map(|c| c.as_u64().unwrap())
        .sum();
    assert_eq!(total, 2);
    // The rule-based driver stops for red lights (0 over 60 full episodes of both towns,
    // 2026-12-17) and its collisions, if any, are counted by what was hit.
    assert_eq!(v["red_lights_run"], 0, "{v}");
    assert!(v["collisions"].is_object(), "{v}");
}

#[test]
fn sim_bench_reports_one_thread_all_threads_and_their_ratio() {
    let (code, out, err) = indrive(&[
        "sim",
        "bench",
        "town-unseen",
        "--steps",
        "60",
        "--worlds",
        "3",
        "--peer-python",
        "/no/such/python",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v = last_json(&out);
    let (one, all) = (
        v["steps_per_s"].as_f64().unwrap(),
        v["steps_per_s_all_threads"].as_f64().unwrap(),
    );
    assert!(one > 0.0 && all > 0.0, "{v}");
    assert_eq!(v["worlds"], 3);
    assert!((v["all_threads_ratio"].as_f64().unwrap() - all / one).abs() < 1e-9);
    let independent = v["steps_per_s_independent"].as_f64().unwrap();
    assert!(independent > 0.0, "{v}");
    assert!((v["independent_ratio"].as_f64().unwrap() - independent / one).abs() < 1e-9);
    let (code, _, err) = indrive(&["sim", "bench", "town-unseen", "--worlds", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--worlds"), "{err}");
}

#[test]
fn train_resume_and_eval_from_the_command_line() {
    let dir = std::env::temp_dir().join(format!("indrive-cli-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let logdir = dir.join("run");
    let l = logdir.to_str().unwrap();
    let common = [
        "--preset",
        "tiny",
        "--map",
        "town-unseen",
        "--logdir",
        l,
        "--device",
        "cpu",
        "--json",
    ];
    let mut args = vec!["train", "--steps", "300"];
    args.extend(common);
    let (code, out, err) = indrive(&args);
    assert_eq!(code, 0, "{err}");
    let v = last_json(&out);
    assert_eq!(
        (v["env_steps"].as_u64(), v["resumed_from_step"].as_u64()),
        (Some(300), Some(0))
    );
    assert!(v["updates"].as_u64().unwrap() > 0 && v["seconds"].as_f64().is_some());
    for f in ["checkpoint.safetensors", "config.toml", "metrics.jsonl"] {
        assert!(logdir.join(f).exists(), "{f}");
    }
    assert!(std::fs::read_dir(logdir.join("tb")).unwrap().count() > 0);
    let mut args = vec!["train", "--steps", "400", "--resume"];
    args.extend(common);
    let (code, out, err) = indrive(&args);
    assert_eq!(code, 0, "{err}");
    assert_eq!(last_json(&out)["resumed_from_step"].as_u64(), Some(300));
    // A --set that would change the resumed run is refused, naming the key, both values
    // and the run's file; the run is left as it was.
    let mut args = vec![
        "train",
        "--steps",
        "500",
        "--resume",
        "--set",
        "train.batch=3",
    ];
    args.extend(common);
    let (code, _, err) = indrive(&args);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("train.batch = 3 (the run's: ") && err.contains("config.toml"),
        "{err}"
    );
    let gif = dir.join("eval.gif");
    let ends = dir.join("ends.csv");
    let (code, out, err) = indrive(&[
        "eval",
        "--from",
        l,
        "--map",
        "town-unseen",
        "--episodes",
        "1",
        "--device",
        "cpu",
        "--video",
        gif.to_str().unwrap(),
        "--ends",
        ends.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v = last_json(&out);
    assert!(v["success_rate"].as_f64().is_some() && v["end_causes"].is_object());
    // The episode's row: its end is the one the summary counts, a field for every column.
    let csv = std::fs::read_to_string(&ends).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 2, "{csv}");
    assert!(lines[0].starts_with("episode,end,metres,") && lines[0].ends_with(",side"));
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(row.len(), lines[0].split(',').count(), "{csv}");
    assert_eq!(row[0], "0");
    assert_eq!(v["end_causes"][row[1]].as_u64(), Some(1), "{csv} {v}");
    assert!(row[13].parse::<f64>().is_ok(), "the lane's turn: {csv}");
    assert!(
        v["collisions"].is_object() && v["red_lights_run"].is_u64(),
        "{v}"
    );
    assert!(std::fs::metadata(&gif).unwrap().len() > 1000);
    // The video of another episode than the first: of the second of two, written; of one
    // beyond the episodes asked for, refused before anything runs.
    let second = dir.join("second.gif");
    for (episodes, code_want) in [("2", 0), ("1", 1)] {
        let (code, _, err) = indrive(&[
            "eval",
            "--from",
            l,
            "--episodes",
            episodes,
            "--device",
            "cpu",
            "--video",
            second.to_str().unwrap(),
            "--video-episode",
            "1",
        ]);
        assert_eq!(code, code_want, "{err}");
        if code_want == 1 {
            assert!(
                err.contains("--video-episode 1: there are only 1 episodes"),
                "{err}"
            );
        } else {
            assert!(std::fs::metadata(&second).unwrap().len() > 1000);
            std::fs::remove_file(&second).unwrap();
        }
    }
    assert!(!second.exists());
    // A misspelt key is named.
    let (code, _, err) = indrive(&[
        "train",
        "--steps",
        "10",
        "--preset",
        "tiny",
        "--logdir",
        dir.join("x").to_str().unwrap(),
        "--set",
        "model.detr=3",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("unknown key 'model.detr'"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn experiment_smoke_writes_the_report_and_resumes() {
    let dir = std::env::temp_dir().join(format!("indrive-cli-exp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let exp = [
        "experiment",
        "--preset",
        "smoke",
        "--logdir",
        d,
        "--device",
        "cpu",
        "--json",
    ];
    let (code, out, err) = indrive(&exp);
    assert_eq!(code, 0, "{err}");
    // 5 agents x 3 tasks x 2 towns.
    assert_eq!(last_json(&out)["rows"].as_u64(), Some(30));
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    for heading in [
        "Table I: hyperparameters",
        "Table II: success and infraction rates",
        "### Lane following (LF)",
        "### Collision avoidance (CA)",
        "### Lane following and collision avoidance (LF+CA)",
        "Exploration coverage",
        "| curiosity (disagreement) | 800 |",
        "| setting | DreamerV3 default | explore | indrive-lf | dreamerv3-lf | dreamerv2-lf |",
        "| `model.deter` | 512 |",
        "a vector of 10: speed, steer, throttle, brake, lateral_offset,",
        "![lf](curves-lf.png)",
    ] {
        assert!(md.contains(heading), "report lacks {heading}");
    }
    for model in [
        "InDRiVE zero-shot (exploration policy)",
        "InDRiVE zero-shot (imagination)",
        "InDRiVE few-shot",
        "DreamerV3 from scratch",
        "DreamerV2 from scratch",
    ] {
        assert_eq!(md.matches(&format!("| {model} |")).count(), 3, "{model}");
    }
    // The exploration policy's one evaluation per town serves every task: its episode
    // ends too, from which the report reads the metres per success.
    let ends =
        |t: &str| std::fs::read(dir.join(format!("ends/indrive-zeroshot-explore-{t}-seen.csv")));
    let lf = ends("lf").unwrap();
    assert!(lf.starts_with(b"episode,end,metres"));
    assert_eq!(ends("ca").unwrap(), lf);
    assert_eq!(ends("lfca").unwrap(), lf);
    assert!(md.contains("| m per success seen |"));
    for png in [
        "coverage.png",
        "curves-lf.png",
        "curves-ca.png",
        "curves-lfca.png",
    ] {
        let bytes = std::fs::read(dir.join(png)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 5000, "{png}");
    }
    let csv = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 31);
    // No rule-based action entered any run after its prefill: every row says 0.
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "overridden_decisions")
        .unwrap();
    assert!(csv
        .lines()
        .skip(1)
        .all(|l| l.split(',').nth(col) == Some("0")));
    let done: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("explore/done.json")).unwrap())
            .unwrap();
    assert_eq!(done["overridden_decisions"].as_u64(), Some(0));
    assert!(md.contains("| overridden |"));
    let curves = std::fs::read_to_string(dir.join("curves.csv")).unwrap();
    assert!(curves.lines().any(|l| l.starts_with("dreamerv2-ca,ca,")));
    assert!(dir.join("videos/indrive-fewshot-lf-seen.gif").exists());
    let ends = std::fs::read_to_string(dir.join("ends/dreamerv2-ca-unseen.csv")).unwrap();
    assert!(
        ends.starts_with("episode,end,") && ends.lines().count() == 3,
        "{ends}"
    );

    // Run again: nothing is trained again, a lost result is made again.
    let metrics = dir.join("dreamerv3-lf/metrics.jsonl");
    let lines = std::fs::read_to_string(&metrics).unwrap().lines().count();
    let lost = dir.join("results/dreamerv2-lfca-unseen.json");
    std::fs::remove_file(&lost).unwrap();
    let (code, out, err) = indrive(&exp);
    assert_eq!(code, 0, "{err}");
    assert_eq!(last_json(&out)["rows"].as_u64(), Some(30));
    assert!(lost.exists());
    assert_eq!(
        std::fs::read_to_string(&metrics).unwrap().lines().count(),
        lines
    );
    // Another plan in the same folder is refused.
    let (code, _, err) = indrive(&["experiment", "--preset", "cpu", "--logdir", d]);
    assert_eq!(code, 1);
    assert!(err.contains("another plan"), "{err}");

    // Adaptation and evaluation from the command line, on the experiment's exploration run.
    let x = dir.join("explore");
    let ft = dir.join("ft");
    let (code, out, err) = indrive(&[
        "finetune",
        "--from",
        x.to_str().unwrap(),
        "--task",
        "ca",
        "--steps",
        "0",
        "--logdir",
        ft.to_str().unwrap(),
        "--device",
        "cpu",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(last_json(&out)["env_steps"].as_u64(), Some(0));
    let (code, out, err) = indrive(&[
        "eval",
        "--from",
        x.to_str().unwrap(),
        "--policy",
        "explore",
        "--episodes",
        "1",
        "--device",
        "cpu",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(last_json(&out)["mean_distance_m"].as_f64().is_some());
    let scratch = dir.join("dreamerv3-lf");
    let (code, _, err) = indrive(&[
        "eval",
        "--from",
        scratch.to_str().unwrap(),
        "--policy",
        "explore",
        "--device",
        "cpu",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("needs a run of `indrive explore`"), "{err}");
    let (code, _, err) = indrive(&[
        "finetune",
        "--from",
        dir.join("nothing").to_str().unwrap(),
        "--logdir",
        dir.join("ft2").to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("no checkpoint.safetensors"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn exploration_runs_on_rnd_and_icm() {
    for signal in ["rnd", "icm"] {
        let dir = std::env::temp_dir().join(format!("indrive-cli-{signal}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let set = format!("explore.signal={signal}");
        let (code, out, err) = indrive(&[
            "explore",
            "--preset",
            "tiny",
            "--map",
            "town-unseen",
            "--steps",
            "300",
            "--logdir",
            dir.to_str().unwrap(),
            "--device",
            "cpu",
            "--json",
            "--set",
            &set,
            "--set",
            "train.prefill=200",
            "--set",
            "explore.collect_chunk=100",
            "--set",
            "train.eval_episodes=0",
        ]);
        assert_eq!(code, 0, "{signal}: {err}");
        let v = last_json(&out);
        assert!(v["updates"].as_u64().unwrap() > 0, "{signal}");
        assert!(v["random"]["coverage/lane_share"].as_f64().is_some());
        let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
        assert!(text.contains("explore/curiosity_loss"), "{signal}");
        std::fs::remove_dir_all(&dir).ok();
    }
}

/// The tiny preset's training flags into `logdir`, beside `steps` and any others.
fn tiny_train<'a>(steps: &'a str, logdir: &'a str, more: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "train",
        "--steps",
        steps,
        "--preset",
        "tiny",
        "--map",
        "town-unseen",
        "--logdir",
        logdir,
        "--device",
        "cpu",
        "--json",
    ];
    args.extend(more);
    args
}

#[test]
#[cfg(unix)]
fn sigterm_and_sighup_stop_a_run_with_a_checkpoint_that_resumes() {
    for (signal, name) in [(libc::SIGTERM, "term"), (libc::SIGHUP, "hup")] {
        let dir = std::env::temp_dir().join(format!("indrive-cli-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let l = dir.join("run");
        let l = l.to_str().unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_indrive"))
            .args(tiny_train("100000", l, &[]))
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Once the run has begun (its first metrics row), the signal.
        let metrics = dir.join("run/metrics.jsonl");
        let t = std::time::Instant::now();
        while std::fs::metadata(&metrics).map_or(true, |m| m.len() == 0) {
            assert!(
                t.elapsed().as_secs() < 120,
                "no metrics row within 2 minutes"
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        // SAFETY: a signal to the child this test started and still holds.
        assert_eq!(unsafe { libc::kill(child.id() as i32, signal) }, 0);
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_ne!(
            out.status.code(),
            Some(0),
            "{name}: a stopped run is not a success"
        );
        assert!(
            err.contains("stopped at") && err.contains("--resume"),
            "{name}: {err}"
        );
        let v = last_json(&String::from_utf8_lossy(&out.stdout));
        let at = v["env_steps"].as_u64().unwrap();
        assert!(
            v["stopped"].as_bool().unwrap() && at > 0 && at < 100_000,
            "{v}"
        );
        assert!(dir.join("run/checkpoint.safetensors").exists());
        let target = (at + 50).to_string();
        let (code, out, err) = indrive(&tiny_train(&target, l, &["--resume"]));
        assert_eq!(code, 0, "{name}: {err}");
        let v = last_json(&out);
        assert_eq!(v["resumed_from_step"].as_u64(), Some(at), "{v}");
        assert!(
            !v["stopped"].as_bool().unwrap() && v["checkpoint_seconds"].as_f64().unwrap() > 0.0
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn resume_goes_on_from_the_replay_where_no_checkpoint_was_written() {
    let dir = std::env::temp_dir().join(format!("indrive-cli-nockpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let l = dir.join("run");
    let l = l.to_str().unwrap();
    // Neither a configuration nor a checkpoint: nothing to resume, said so.
    let (code, _, err) = indrive(&tiny_train("300", l, &["--resume"]));
    assert_ne!(code, 0);
    assert!(
        err.contains("config.toml") && err.contains("checkpoint.safetensors"),
        "{err}"
    );
    // A run whose checkpoint is gone (as if killed before its first): its configuration
    // and replay rebuild it, and the steps the replay holds count as taken.
    let (code, _, err) = indrive(&tiny_train("1100", l, &[]));
    assert_eq!(code, 0, "{err}");
    std::fs::remove_file(dir.join("run/checkpoint.safetensors")).unwrap();
    let (code, out, err) = indrive(&tiny_train("1200", l, &["--resume"]));
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("has no checkpoint") && err.contains("keeps the replay"),
        "{err}"
    );
    let v = last_json(&out);
    assert_eq!(
        (v["resumed_from_step"].as_u64(), v["env_steps"].as_u64()),
        (Some(1100), Some(1200)),
        "{v}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
#[cfg(unix)]
fn a_full_disk_ends_the_run_with_an_error_and_the_last_checkpoint_resumes() {
    use std::os::unix::process::CommandExt;
    let dir = std::env::temp_dir().join(format!("indrive-cli-full-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let l = dir.join("run");
    let l = l.to_str().unwrap();
    // Checkpoints every 3 s, so that one falls in the limited run.
    let set = ["--set", "train.checkpoint_minutes=0.05"];
    let (code, _, err) = indrive(&tiny_train("300", l, &set));
    assert_eq!(code, 0, "{err}");
    let size = std::fs::metadata(dir.join("run/checkpoint.safetensors"))
        .unwrap()
        .len();
    // Files may not grow past half a checkpoint: the next checkpoint cannot be written,
    // as on a full disk.
    let limit = size / 2;
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_indrive"));
    cmd.args(tiny_train("100000", l, &["--resume"]));
    // SAFETY: only setrlimit between fork and exec, which is async-signal-safe.
    unsafe {
        cmd.pre_exec(move || {
            let r = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &r) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains("error:") && err.contains("checkpoint") && err.contains("large"),
        "{err}"
    );
    // The last checkpoint is as it was, and nothing half-written is left beside it.
    assert_eq!(
        std::fs::metadata(dir.join("run/checkpoint.safetensors"))
            .unwrap()
            .len(),
        size
    );
    assert!(!dir.join("run/.checkpoint.safetensors.tmp").exists());
    // With room again, the run goes on from its last checkpoint, whose replay reads back.
    let (code, out, err) = indrive(&tiny_train("350", l, &["--resume"]));
    assert_eq!(code, 0, "{err}");
    assert_eq!(last_json(&out)["resumed_from_step"].as_u64(), Some(300));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bench_learner_times_a_presets_update_part_by_part() {
    let (code, out, err) = indrive(&[
        "bench",
        "learner",
        "--preset",
        "tiny",
        "--ensemble",
        "2",
        "--updates",
        "1",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v = last_json(&out);
    let parts: Vec<&str> = v["parts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["part"].as_str().unwrap())
        .collect();
    assert_eq!(
        parts,
        [
            "batch",
            "world_model",
            "curiosity",
            "explore_actor_critic",
            "actor_critic"
        ]
    );
    // Every part that learns dispatches operations, runs backward nodes and does work.
    for p in &v["parts"].as_array().unwrap()[1..] {
        assert!(p["forward_ops"].as_i64().unwrap() > 10, "{p}");
        assert!(p["backward_nodes"].as_i64().unwrap() > 0, "{p}");
        assert!(p["gflop"].as_f64().unwrap() > 0.0, "{p}");
    }
    assert!(v["matmul_gflops_f32"].as_f64().unwrap() > 0.1);
    assert!(v["update_over_floor"].as_f64().unwrap() > 1.0);
    // A preset that does not exist is named in the error.
    let (code, _, err) = indrive(&["bench", "learner", "--preset", "no-such", "--updates", "1"]);
    assert_ne!(code, 0);
    assert!(err.contains("no-such"), "{err}");
}

#[test]
fn experiment_estimate_gives_every_stage_its_time() {
    let dir = std::env::temp_dir().join(format!("indrive-cli-est-{}", std::process::id()));
    let (code, out, err) = indrive(&[
        "experiment",
        "--preset",
        "smoke",
        "--logdir",
        dir.to_str().unwrap(),
        "--estimate",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let stages = last_json(&out)["stages"].as_array().unwrap().clone();
    let names: Vec<&str> = stages.iter().map(|s| s["name"].as_str().unwrap()).collect();
    // Exploration, coverage, then per task imagination, few-shot and both from scratch.
    assert_eq!(names.len(), 2 + 3 * 4, "{names:?}");
    assert_eq!(
        &names[..3],
        ["explore", "coverage", "indrive-lf (imagination)"]
    );
    assert!(names.contains(&"dreamerv2-lfca"));
    for s in &stages {
        assert!(s["seconds"].as_f64().unwrap() > 0.0, "{s}");
    }
    // Training stages make updates; the from-scratch ones as many as each other.
    let get = |n: &str| stages.iter().find(|s| s["name"] == n).unwrap().clone();
    assert!(get("explore")["updates"].as_u64().unwrap() > 0);
    assert_eq!(
        get("dreamerv3-lf")["updates"],
        get("dreamerv2-lf")["updates"]
    );
    // Estimating writes nothing.
    assert!(!dir.exists());
}
