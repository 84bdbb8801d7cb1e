//! The intrinsic signals exploration can run on, behind one interface: latent disagreement
//! (InDRiVE's, in `explore.rs`), random network distillation and the intrinsic curiosity
//! module, all three on the world model's latent state so that one report compares the
//! signals and nothing else.
//!
//! Each learns from the posterior states of a replay batch at every update and scores an
//! imagined step (state before, action, state after) without building gradients.

use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::config::{ExploreConfig, ModelConfig, Signal};
use crate::explore::Disagreement;
use crate::nn::features::Features;
use crate::nn::layers::Mlp;
use crate::nn::optim::Adam;
use crate::world_model::{named_params, State};

/// The store and optimiser accessors, the same in every signal (each has `vs` and `opt`).
macro_rules! stores {
    () => {
        fn vs(&self) -> &nn::VarStore {
            &self.vs
        }
        fn opt(&self) -> &Adam {
            &self.opt
        }
        fn opt_mut(&mut self) -> &mut Adam {
            &mut self.opt
        }
    };
}

pub trait Curiosity: Send {
    /// One update on the posterior states `starts` of a [B, T] batch (flattened) and its
    /// stored actions [B, T, A]. Returns the loss.
    fn train(&mut self, starts: &State, actions: &Tensor, b: i64, t: i64) -> f64;
    /// Intrinsic reward of imagined steps: features before [N, F], action [N, A], features
    /// after [N, F]; returns [N], no graph.
    fn reward(&self, before: &Features, action: &Tensor, after: &Features) -> Tensor;
    /// Its variables (for checkpoints) and optimiser.
    fn vs(&self) -> &nn::VarStore;
    fn opt(&self) -> &Adam;
    fn opt_mut(&mut self) -> &mut Adam;
}

/// An intrinsic reward [..] in units of its own mean over the imagined batch (no graph).
/// The signal's raw size falls by orders of magnitude as its predictors learn (latent
/// disagreement: about 0.003 per step after 30,000 steps of the `cpu` preset), which
/// would leave it far below the steering penalty it is weighed against; in its own units
/// its mean per step is 1 throughout and what it ranks (which states are novel) is kept.
/// Returns the reward so put and its raw mean.
pub fn in_mean_units(r: &Tensor) -> (Tensor, f64) {
    let _g = tch::no_grad_guard();
    let mean = f64::try_from(r.mean(Kind::Float)).unwrap_or(f64::NAN);
    (r / mean.max(1e-12), mean)
}

/// Consecutive posterior features of a batch: before [N, F], the action taken [N, A],
/// after [N, F], for t < T - 1 (the action stored with step t + 1 is the one taken at t).
pub fn feature_pairs(starts: &State, actions: &Tensor, b: i64, t: i64) -> (Tensor, Tensor, Tensor) {
    let f = starts.feat().reshape([b, t, -1]).detach();
    let before = f.narrow(1, 0, t - 1).reshape([b * (t - 1), -1]);
    let after = f.narrow(1, 1, t - 1).reshape([b * (t - 1), -1]);
    let a = actions.narrow(1, 1, t - 1).reshape([b * (t - 1), -1]);
    (before, a, after)
}

/// The signal `cfg.signal` asks for, on features of `model`'s world model.
pub fn build(
    model: &ModelConfig,
    cfg: &ExploreConfig,
    action: i64,
    seed: i64,
    device: Device,
) -> Box<dyn Curiosity> {
    let z = model.stoch * model.classes;
    let feat = model.deter + z;
    match cfg.signal {
        Signal::Disagreement => Box::new(Disagreement::new(
            model,
            &cfg.ensemble,
            feat + action,
            z,
            seed,
            device,
        )),
        Signal::Rnd => Box::new(Rnd::new(model, cfg, feat, seed, device)),
        Signal::Icm => Box::new(Icm::new(model, cfg, feat, action, seed, device)),
    }
}

impl Curiosity for Disagreement {
    fn train(&mut self, starts: &State, actions: &Tensor, b: i64, t: i64) -> f64 {
        let (inputs, targets) = Disagreement::transitions(starts, actions, b, t);
        let inputs = self.model_inputs(&inputs);
        Disagreement::train_on(self, &inputs, &targets)
    }
    fn reward(&self, before: &Features, action: &Tensor, _after: &Features) -> Tensor {
        Disagreement::reward_on(self, &before.with_tail(action))
    }
    stores!();
}

/// Random network distillation (Burda et al. 2019) on the latent state: a predictor learns
/// a fixed random network of the features; its error is high where the agent has rarely
/// been. Scored on the state an imagined step arrives in.
pub struct Rnd {
    pub vs: nn::VarStore,
    target: Mlp,
    predictor: Mlp,
    pub opt: Adam,
}

impl Rnd {
    pub fn new(
        model: &ModelConfig,
        cfg: &ExploreConfig,
        feat: i64,
        seed: i64,
        device: Device,
    ) -> Self {
        let vs = nn::VarStore::new(device);
        let mlp = |p: nn::Path, s: i64| {
            tch::manual_seed(s);
            Mlp::new(
                p,
                feat,
                model.units,
                model.layers.max(1),
                Some(cfg.feature_dim),
                model.norm,
                model.act,
                false,
            )
        };
        let target = mlp(vs.root() / "target", seed);
        let predictor = mlp(vs.root() / "predictor", seed.wrapping_add(1));
        // The target never learns: only the predictor's variables are optimised.
        let params = named_params(&vs)
            .into_iter()
            .filter(|(n, _)| n.starts_with("predictor"))
            .collect();
        let e = &cfg.ensemble;
        Rnd {
            opt: Adam::new(params, e.lr, e.eps, e.clip),
            vs,
            target,
            predictor,
        }
    }

    fn error(&self, feat: &Tensor) -> Tensor {
        let y = tch::no_grad(|| self.target.forward(feat));
        (self.predictor.forward(feat) - y)
            .square()
            .mean_dim(&[-1i64][..], false, Kind::Float)
    }
}

impl Curiosity for Rnd {
    fn train(&mut self, starts: &State, _actions: &Tensor, _b: i64, _t: i64) -> f64 {
        let loss = self.error(&starts.feat().detach()).mean(Kind::Float);
        self.opt.step(&loss, false);
        f64::try_from(loss.detach()).unwrap_or(f64::NAN)
    }
    fn reward(&self, _before: &Features, _action: &Tensor, after: &Features) -> Tensor {
        let _g = tch::no_grad_guard();
        self.error(&after.detach())
    }
    stores!();
}

/// The intrinsic curiosity module (Pathak et al. 2017) on the latent state: an embedding
/// phi shaped by an inverse model (which action led from phi(s) to phi(s')?) and a forward
/// model predicting phi(s') from phi(s) and the action; the reward is half the forward
/// model's squared error. Loss (1 - beta) inverse + beta forward, as in the paper.
pub struct Icm {
    pub vs: nn::VarStore,
    phi: Mlp,
    inverse: Mlp,
    forward: Mlp,
    pub opt: Adam,
    beta: f64,
}

impl Icm {
    pub fn new(
        model: &ModelConfig,
        cfg: &ExploreConfig,
        feat: i64,
        action: i64,
        seed: i64,
        device: Device,
    ) -> Self {
        tch::manual_seed(seed);
        let vs = nn::VarStore::new(device);
        let k = cfg.feature_dim;
        let (u, l, n, a) = (model.units, model.layers.max(1), model.norm, model.act);
        let phi = Mlp::new(vs.root() / "phi", feat, u, l, Some(k), n, a, false);
        let inverse = Mlp::new(
            vs.root() / "inverse",
            2 * k,
            u,
            l,
            Some(action),
            n,
            a,
            false,
        );
        let forward = Mlp::new(
            vs.root() / "forward",
            k + action,
            u,
            l,
            Some(k),
            n,
            a,
            false,
        );
        let e = &cfg.ensemble;
        Icm {
            opt: Adam::new(named_params(&vs), e.lr, e.eps, e.clip),
            vs,
            phi,
            inverse,
            forward,
            beta: cfg.icm_beta,
        }
    }

    /// Squared forward error per step [N], and the inverse model's squared error [N].
    fn errors(&self, before: &Tensor, action: &Tensor, after: &Tensor) -> (Tensor, Tensor) {
        let (p0, p1) = (self.phi.forward(before), self.phi.forward(after));
        let pred = self.forward.forward(&Tensor::cat(&[&p0, action], -1));
        // The forward model does not move the embedding toward what is easy to predict.
        let fwd = (pred - p1.detach())
            .square()
            .mean_dim(&[-1i64][..], false, Kind::Float);
        let inv = (self.inverse.forward(&Tensor::cat(&[&p0, &p1], -1)) - action)
            .square()
            .mean_dim(&[-1i64][..], false, Kind::Float);
        (fwd, inv)
    }
}

impl Curiosity for Icm {
    fn train(&mut self, starts: &State, actions: &Tensor, b: i64, t: i64) -> f64 {
        let (before, a, after) = feature_pairs(starts, actions, b, t);
        let (fwd, inv) = self.errors(&before, &a, &after);
        let loss = fwd.mean(Kind::Float) * self.beta + inv.mean(Kind::Float) * (1.0 - self.beta);
        self.opt.step(&loss, false);
        f64::try_from(loss.detach()).unwrap_or(f64::NAN)
    }
    fn reward(&self, before: &Features, action: &Tensor, after: &Features) -> Tensor {
        let _g = tch::no_grad_guard();
        let (fwd, _) = self.errors(&before.detach(), &action.detach(), &after.detach());
        fwd * 0.5
    }
    stores!();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_intrinsic_reward_in_mean_units_by_hand() {
        // Mean 0.004: each value over it; the order and the ratios stay.
        let r = Tensor::from_slice(&[0.002f32, 0.004, 0.006, 0.004]).reshape([2, 2]);
        let (units, mean) = in_mean_units(&r);
        assert!((mean - 0.004).abs() < 1e-9, "{mean}");
        let v = Vec::<f32>::try_from(units.reshape([-1])).unwrap();
        for (got, want) in v.iter().zip([0.5f32, 1.0, 1.5, 1.0]) {
            assert!((got - want).abs() < 1e-6, "{v:?}");
        }
        // A signal that has fallen to nothing everywhere stays finite.
        let zeros = Tensor::zeros([3], (Kind::Float, Device::Cpu));
        let (units, mean) = in_mean_units(&zeros);
        assert_eq!(
            (Vec::<f32>::try_from(units).unwrap(), mean),
            (vec![0.0; 3], 0.0)
        );
    }

    fn cfgs(signal: Signal) -> (ModelConfig, ExploreConfig) {
        let model = ModelConfig {
            deter: 12,
            stoch: 2,
            classes: 2,
            units: 64,
            layers: 2,
            ..Default::default()
        };
        let mut cfg = ExploreConfig {
            signal,
            feature_dim: 16,
            ..Default::default()
        };
        cfg.ensemble.lr = 3e-3;
        (model, cfg)
    }

    /// States of a [B, T] batch whose deterministic features live in the first half of
    /// their dimensions (`seen`) or the second (`novel`), moving by a fixed rule under
    /// random actions; z is one-hot, as a world model's is (the class of each of two
    /// groups: the sign of one of the moving features).
    fn batch(novel: bool, b: i64, t: i64) -> (State, Tensor) {
        let o = (Kind::Float, Device::Cpu);
        let a = Tensor::rand([b, t, 2], o) * 2.0 - 1.0;
        let mut x = Tensor::randn([b, 1, 6], o);
        let mut xs = vec![x.shallow_clone()];
        for k in 1..t {
            x = (&x * 0.9 + a.narrow(1, k, 1).repeat([1, 1, 3]) * 0.3).tanh();
            xs.push(x.shallow_clone());
        }
        let x = Tensor::cat(&xs, 1).reshape([b * t, 6]);
        let zeros = Tensor::zeros([b * t, 6], o);
        let f = if novel {
            Tensor::cat(&[&zeros, &x], -1)
        } else {
            Tensor::cat(&[&x, &zeros], -1)
        };
        let z = x
            .narrow(1, 0, 2)
            .gt(0.0)
            .to_kind(Kind::Int64)
            .onehot(2)
            .to_kind(Kind::Float)
            .reshape([b * t, 4]);
        (State { h: f, z }, a)
    }

    fn mean_reward(c: &dyn Curiosity, s: &State, a: &Tensor, b: i64, t: i64) -> f64 {
        let (before, act, after) = feature_pairs(s, a, b, t);
        let r = c.reward(&Features::dense(before), &act, &Features::dense(after));
        assert!(!r.requires_grad(), "the reward carries no graph");
        f64::try_from(r.mean(Kind::Float)).unwrap()
    }

    fn falls_where_trained(signal: Signal) {
        tch::manual_seed(3);
        let (model, cfg) = cfgs(signal);
        let mut c = build(&model, &cfg, 2, 7, Device::Cpu);
        let (b, t) = (16, 16);
        let (seen, a) = batch(false, b, t);
        let (novel, an) = batch(true, b, t);
        let before = mean_reward(c.as_ref(), &seen, &a, b, t);
        for _ in 0..300 {
            c.train(&seen, &a, b, t);
        }
        let after = mean_reward(c.as_ref(), &seen, &a, b, t);
        let unseen = mean_reward(c.as_ref(), &novel, &an, b, t);
        assert!(
            after < 0.3 * before,
            "{}: trained data {before:.5} -> {after:.5}",
            signal.name()
        );
        assert!(
            unseen > 3.0 * after,
            "{}: novel {unseen:.5} vs trained {after:.5}",
            signal.name()
        );
    }

    #[test]
    fn rnd_falls_where_trained_and_stays_high_elsewhere() {
        let _torch = crate::torch_serial();
        falls_where_trained(Signal::Rnd);
    }

    #[test]
    fn icm_falls_where_trained_and_stays_high_elsewhere() {
        let _torch = crate::torch_serial();
        falls_where_trained(Signal::Icm);
    }

    #[test]
    fn disagreement_through_the_interface() {
        let _torch = crate::torch_serial();
        falls_where_trained(Signal::Disagreement);
    }

    #[test]
    fn rnd_target_does_not_learn() {
        let _torch = crate::torch_serial();
        let (model, cfg) = cfgs(Signal::Rnd);
        let mut c = Rnd::new(
            &model,
            &cfg,
            model.deter + model.stoch * model.classes,
            0,
            Device::Cpu,
        );
        let snap = |vs: &nn::VarStore, p: &str| -> Vec<Tensor> {
            let mut v: Vec<_> = vs
                .variables()
                .into_iter()
                .filter(|(n, _)| n.starts_with(p))
                .collect();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v.into_iter().map(|(_, t)| t.copy()).collect()
        };
        let (t0, p0) = (snap(&c.vs, "target"), snap(&c.vs, "predictor"));
        let (s, a) = batch(false, 4, 8);
        for _ in 0..5 {
            Curiosity::train(&mut c, &s, &a, 4, 8);
        }
        let (t1, p1) = (snap(&c.vs, "target"), snap(&c.vs, "predictor"));
        assert!(t0.iter().zip(&t1).all(|(x, y)| x.equal(y)));
        assert!(p0.iter().zip(&p1).any(|(x, y)| !x.equal(y)));
    }

    #[test]
    fn icm_reward_is_half_the_forward_error_by_hand() {
        let _torch = crate::torch_serial();
        // Every layer zero except the forward model's output bias (1): phi = 0, so the
        // forward model predicts 1 in every one of the K dimensions against a target of 0:
        // squared error 1 per dimension, mean 1, reward 0.5.
        let (model, cfg) = cfgs(Signal::Icm);
        let c = Icm::new(&model, &cfg, 12, 2, 0, Device::Cpu);
        tch::no_grad(|| {
            for (name, mut v) in c.vs.variables() {
                let _ = v.zero_();
                if name.starts_with("forward") && name.ends_with("out.bias") {
                    let _ = v.fill_(1.0);
                }
            }
        });
        let o = (Kind::Float, Device::Cpu);
        let r = c.reward(
            &Features::dense(Tensor::randn([3, 12], o)),
            &Tensor::randn([3, 2], o),
            &Features::dense(Tensor::randn([3, 12], o)),
        );
        let v = Vec::<f32>::try_from(r).unwrap();
        assert!(v.iter().all(|&x| (x - 0.5).abs() < 1e-6), "{v:?}");
    }
}
