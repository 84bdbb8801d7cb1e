//! Checkpoints: every variable and optimiser state of an agent by name, as safetensors
//! written atomically (a temporary file, fsync, rename), and a run's own configuration.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use tch::{Kind, Tensor};

use crate::agent::Agent;
use crate::behavior::ActorCritic;
use crate::config::Config;
use crate::replay::Replay;

impl Agent {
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
        }
        out
    }

    /// Restores what `named_tensors` saved.
    pub fn load_tensors(&mut self, named: &HashMap<String, Tensor>, origin: &str) -> Result<()> {
        let _g = tch::no_grad_guard();
        let e = |m: String| anyhow::anyhow!("{origin}: {m}");
        let load_vars = |prefix: &str, vs: &tch::nn::VarStore| load_vars(named, origin, prefix, vs);
        load_vars("wm", &self.wm.vs)?;
        self.wm.opt.load_state("opt_wm", named).map_err(e)?;
        if let Some(h) = self.head_opt.as_mut() {
            h.load_state("opt_head", named).map_err(e)?;
        }
        load_actor_critic(named, origin, "", &mut self.ac)?;
        if let Some(x) = self.explorer.as_mut() {
            load_vars("ens", x.curiosity.vs())?;
            x.curiosity
                .opt_mut()
                .load_state("opt_ens", named)
                .map_err(e)?;
            load_actor_critic(named, origin, "x", &mut x.ac)?;
        }
        Ok(())
    }
}

/// Restores an actor-critic saved by `named_tensors` under prefix `p` ("" for the task's,
/// "x" for exploration's): actor and critic, the slow critic, both optimisers, the return
/// normaliser and the update count.
pub(crate) fn load_actor_critic(
    named: &HashMap<String, Tensor>,
    origin: &str,
    p: &str,
    ac: &mut ActorCritic,
) -> Result<()> {
    let _g = tch::no_grad_guard();
    let e = |m: String| anyhow::anyhow!("{origin}: {m}");
    load_vars(named, origin, &format!("{p}ac"), &ac.vs)?;
    load_vars(named, origin, &format!("{p}slow"), &ac.slow_vs)?;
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
    let v = Vec::<f64>::try_from(norm.to_kind(Kind::Double)).map_err(|x| e(x.to_string()))?;
    (ac.norm.low, ac.norm.high) = (v[0], v[1]);
    let key = format!("{p}ac_updates");
    let u = named
        .get(&key)
        .with_context(|| format!("{origin}: {key} is missing"))?;
    ac.updates = i64::try_from(u.get(0)).map_err(|x| e(x.to_string()))? as u64;
    Ok(())
}

/// Copies the variables `prefix/NAME` of a checkpoint into `vs`; every one must be there
/// with the model's shape.
pub(crate) fn load_vars(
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
    if !p.exists() && !checkpoint_path(dir).exists() {
        bail!(
            "{} holds no run: neither config.toml nor checkpoint.safetensors is there (start the run without --resume)",
            dir.display()
        );
    }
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

pub(crate) fn checkpoint_path(logdir: &Path) -> PathBuf {
    logdir.join("checkpoint.safetensors")
}

/// Writes the agent, the run's counters and what each world keeps over a run (`worlds`,
/// `Env::memory`, stored as `world/{i}`) in one file, after the replay's unwritten steps.
pub(crate) fn save_checkpoint(
    agent: &Agent,
    counters: [i64; 4],
    worlds: &[Vec<u8>],
    replay: &Replay,
    logdir: &Path,
) -> Result<()> {
    replay.flush()?;
    let mut named = agent.named_tensors();
    named.push(("counters".into(), Tensor::from_slice(&counters)));
    for (i, m) in worlds.iter().enumerate().filter(|(_, m)| !m.is_empty()) {
        named.push((format!("world/{i}"), Tensor::from_slice(m)));
    }
    let path = checkpoint_path(logdir);
    let tmp = logdir.join(".checkpoint.safetensors.tmp");
    let write = || -> Result<()> {
        Tensor::write_safetensors(&named, &tmp)?;
        std::fs::File::open(&tmp)?.sync_all()?;
        std::fs::rename(&tmp, &path)?;
        Ok(())
    };
    // A write that failed (a full disk) leaves the last checkpoint as it was and no
    // partial temporary file.
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        e.context(format!("writing {}", path.display()))
    })
}
