//! The actor-critic, trained in imagination (DreamerV3 section 2 of the design note):
//! rollouts of H steps from every posterior state, lambda-returns, return normalisation,
//! a slow critic, gradients through the dynamics (or REINFORCE), an entropy bonus.
//!
//! The reward of imagined steps comes from a function handed in, `RewardFn` (`reward.rs`),
//! the reward head by default; `update.rs` puts together the intrinsic reward and the
//! steering penalties there. `policy.rs` holds the actor's distribution, `replay_value.rs`
//! DreamerV3's replay value loss.

use std::collections::BTreeMap;

use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::config::{ActorCriticConfig, ActorGrad, ModelConfig, OptimConfig};
use crate::hold::ActionHold;
use crate::nn::dist::{Binned, BoundedNormal, TwoHot};
use crate::nn::features::Features;
use crate::nn::layers::{CastOnce, Mlp};
use crate::nn::optim::Adam;
use crate::nn::returns::{lambda_returns, with_restart, PercentileNormalizer};
use crate::world_model::{named_params, State, WorldModel};

mod policy;
mod replay_value;
mod reward;

pub use policy::Policy;
pub use replay_value::{EarlierSteps, ReplayTargets};
pub use reward::{head_reward, steering_penalty, task_head_reward, RewardFn};

pub struct ActorCritic {
    pub vs: nn::VarStore,
    /// The slow (target) critic, its own store: updated by mixing, never by gradients.
    pub slow_vs: nn::VarStore,
    pub cfg: ActorCriticConfig,
    twohot_critic: bool,
    actor: Mlp,
    critic: Mlp,
    slow: Mlp,
    pub opt_actor: Adam,
    pub opt_critic: Adam,
    pub norm: PercentileNormalizer,
    /// Which decisions choose each action dimension (`actor_critic.action_hold`).
    pub hold: ActionHold,
    twohot: TwoHot,
    pub updates: u64,
    act_dim: i64,
    /// The values of each action dimension when the policy is binned; empty: the bounded
    /// normal.
    bins: Vec<Tensor>,
    unimix: f64,
    /// Returns go on past an imagined end at the critic's mean value over the
    /// imagination's starts (`returns::with_restart`): exploration's are non-episodic.
    pub restart_after_end: bool,
}

impl ActorCritic {
    pub fn new(
        model: &ModelConfig,
        cfg: &ActorCriticConfig,
        optim: &OptimConfig,
        act_dim: i64,
        device: Device,
    ) -> Self {
        let vs = nn::VarStore::new(device);
        let slow_vs = nn::VarStore::new(device);
        let feat = model.deter + model.stoch * model.classes;
        let out = if model.twohot { model.bins } else { 1 };
        let (n, a) = (model.norm, model.act);
        assert!(
            cfg.action_bins.is_empty() || cfg.action_bins.len() == act_dim as usize,
            "actor_critic.action_bins has {} lists for {act_dim} action dimensions (Config::check)",
            cfg.action_bins.len()
        );
        let bins: Vec<Tensor> = cfg
            .action_bins
            .iter()
            .map(|v| {
                let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
                Tensor::from_slice(&v).to_device(device)
            })
            .collect();
        let head = if bins.is_empty() {
            2 * act_dim
        } else {
            bins.iter().map(|b| b.size()[0]).sum()
        };
        let actor = Mlp::new(
            vs.root() / "actor",
            feat,
            model.units,
            model.layers,
            Some(head),
            n,
            a,
            false,
        );
        let critic = Mlp::new(
            vs.root() / "critic",
            feat,
            model.units,
            model.layers,
            Some(out),
            n,
            a,
            model.twohot,
        );
        let slow = Mlp::new(
            slow_vs.root() / "critic",
            feat,
            model.units,
            model.layers,
            Some(out),
            n,
            a,
            model.twohot,
        );
        let mut slow_vs = slow_vs;
        slow_vs.freeze();
        let params = named_params(&vs);
        let actor_params: Vec<_> = params
            .iter()
            .filter(|(k, _)| k.starts_with("actor"))
            .map(|(k, t)| (k.clone(), t.shallow_clone()))
            .collect();
        let critic_params: Vec<_> = params
            .iter()
            .filter(|(k, _)| k.starts_with("critic"))
            .map(|(k, t)| (k.clone(), t.shallow_clone()))
            .collect();
        let opt_actor = Adam::new(
            actor_params,
            optim.actor_lr,
            optim.actor_eps,
            optim.actor_clip,
        );
        let opt_critic = Adam::new(
            critic_params,
            optim.critic_lr,
            optim.critic_eps,
            optim.critic_clip,
        );
        let mut ac = ActorCritic {
            vs,
            slow_vs,
            cfg: cfg.clone(),
            twohot_critic: model.twohot,
            actor,
            critic,
            slow,
            opt_actor,
            opt_critic,
            norm: PercentileNormalizer::default(),
            hold: ActionHold::new(&cfg.action_hold),
            twohot: TwoHot::new(model.bins, -20.0, 20.0, device),
            updates: 0,
            act_dim,
            bins,
            unimix: model.unimix,
            restart_after_end: false,
        };
        ac.mix_slow(1.0);
        ac
    }

    /// slow <- (1 - mix) slow + mix critic (the names match: both sit under "critic").
    fn mix_slow(&mut self, mix: f64) {
        let _g = tch::no_grad_guard();
        let fast = self.vs.variables();
        for (name, mut s) in self.slow_vs.variables() {
            if let Some(f) = fast.get(&name) {
                let v = &s * (1.0 - mix) + f * mix;
                s.copy_(&v);
            }
        }
    }

    /// The policy at features [N, F].
    pub fn policy(&self, feat: &Tensor) -> Policy {
        self.policy_of_features(&Features::dense(feat.shallow_clone()))
    }

    /// `policy` of features from `WorldModel::features`.
    pub fn policy_of_features(&self, feat: &Features) -> Policy {
        let out = self.actor.forward_features(feat);
        if !self.bins.is_empty() {
            return Policy::Binned(Binned::new(&out, &self.bins, self.unimix));
        }
        let parts = out.split(self.act_dim, -1);
        Policy::Normal(BoundedNormal::new(
            &parts[0],
            &parts[1],
            self.cfg.min_std,
            self.cfg.max_std,
        ))
    }

    /// Actions [N, A] as the policy could emit them: moved to the nearest value of each
    /// dimension when the policy is binned, unchanged otherwise (random prefill actions).
    pub fn snap(&self, a: &Tensor) -> Tensor {
        if self.bins.is_empty() {
            a.shallow_clone()
        } else {
            Binned::snap(&self.bins, a)
        }
    }

    fn value_with(&self, head: &Mlp, feat: &Features) -> Tensor {
        self.value_of_out(&head.forward_features(feat))
    }

    /// The value a critic's outputs stand for.
    fn value_of_out(&self, out: &Tensor) -> Tensor {
        if self.twohot_critic {
            self.twohot.mean(out)
        } else {
            out.squeeze_dim(-1)
        }
    }

    pub fn value(&self, feat: &Tensor) -> Tensor {
        self.value_with(&self.critic, &Features::dense(feat.shallow_clone()))
    }

    /// Loss of critic outputs `out` toward `target` values.
    fn critic_loss_of(&self, out: &Tensor, target: &Tensor) -> Tensor {
        if self.twohot_critic {
            self.twohot.loss(out, target)
        } else {
            (out.squeeze_dim(-1) - target).square() * 0.5
        }
    }

    /// REINFORCE's weight and the dynamics gradient's: (1, 0) for REINFORCE, (0, 1)
    /// through the dynamics, (mix, 1 - mix) for both (DreamerV2).
    fn gradient_weights(&self) -> (f64, f64) {
        let mix = self.cfg.actor_grad_mix;
        match self.cfg.actor_grad {
            ActorGrad::Reinforce => (1.0, 0.0),
            ActorGrad::Dynamics => (0.0, 1.0),
            ActorGrad::Both => (mix, 1.0 - mix),
        }
    }

    /// One update of actor and critic from imagined rollouts starting at `start`.
    pub fn train(
        &mut self,
        wm: &WorldModel,
        start: &State,
        reward: &RewardFn,
    ) -> BTreeMap<String, f64> {
        self.train_with_replay(wm, start, reward, None)
    }

    /// `train`, with the critic also regressed on lambda-returns along the replayed
    /// sequences the starts came from (`actor_critic.replay_value` > 0 and `replay` given):
    /// real rewards, bootstrapped from each step's imagined return, so that the critic
    /// learns what really followed a state even where the young model dreams it wrong.
    pub fn train_with_replay(
        &mut self,
        wm: &WorldModel,
        start: &State,
        reward: &RewardFn,
        replay: Option<&ReplayTargets>,
    ) -> BTreeMap<String, f64> {
        let h = self.cfg.horizon;
        let (score_w, dyn_w) = self.gradient_weights();
        let through_dynamics = dyn_w > 0.0;
        let reinforce = score_w > 0.0;
        // The dynamics' share of the gradient, applied to the sample's gradient (its value
        // is unchanged); none where the share is whole.
        let dyn_scale = (through_dynamics && dyn_w != 1.0)
            .then(|| Tensor::from_slice(&[dyn_w as f32]).to_device(start.h.device()));
        let cast = CastOnce::open();
        // With REINFORCE no gradient flows through the imagined states, rewards or values:
        // those then record no graph (the policy's own outputs still do), which saves its
        // memory and the time to build it.
        let no_graph = || (!through_dynamics).then(tch::no_grad_guard);
        let mut s = start.detach();
        let mut feats = vec![s.feat()];
        // The actions as the model and the reward take them (clipped), and under REINFORCE
        // alone as drawn, for their log-densities.
        let mut actions = Vec::new();
        let mut drawn = Vec::new();
        let mut entropies = Vec::new();
        let mut logps = Vec::new();
        // [H, A]: per step, 1 for each dimension the policy chooses there and 0 for each
        // it holds (`action_hold`; all 1 without it): held dimensions take neither
        // REINFORCE's score nor the entropy bonus, their choice was made before.
        let chosen: Vec<f32> = (0..h as u64)
            .flat_map(|t| self.hold.chosen_mask(self.act_dim as usize, t))
            .collect();
        let chosen = Tensor::from_slice(&chosen)
            .reshape([h, self.act_dim])
            .to_device(start.h.device());
        for t in 0..h {
            let feat_t = wm.features(&feats.last().unwrap().detach());
            let mut a = if through_dynamics {
                let pi = self.policy_of_features(&feat_t);
                let a = match &dyn_scale {
                    None => pi.rsample(),
                    Some(w) => scale_gradient(&pi.rsample(), w),
                };
                entropies.push(pi.entropy_dims());
                if reinforce {
                    // The density of the sample as drawn: its gradient reaches the
                    // policy's mean and spread only, not the sample (that is the
                    // dynamics' share).
                    let lp = pi.log_prob_dims(&a.detach()) * score_w * chosen.get(t);
                    logps.push(lp.sum_dim_intlist(-1, false, Kind::Float));
                }
                a
            } else {
                // REINFORCE alone: the rollout only draws; the policy's densities and
                // entropies are taken after it in one pass over all its steps, whose
                // backward is then one graph instead of one per step.
                let _g = tch::no_grad_guard();
                self.policy_of_features(&feat_t).sample()
            };
            if let Some(prev) = actions.last().filter(|_| self.hold.is_active()) {
                a = self.hold.apply(&a, prev, None, t as u64);
            }
            if !through_dynamics {
                drawn.push(a.shallow_clone());
            }
            // The world clips actions to [-1, 1] and the replay holds them clipped, so the
            // model has never seen an action beyond its range: imagination clips too, or
            // the policy could exploit what the model makes up for a steer of 1.5. The
            // log-density stays the sample's (the clip is part of the world, not of the
            // policy); through the dynamics, clipped dimensions pass no gradient, as in the
            // world.
            let a = a.clamp(-1.0, 1.0);
            let ns = {
                let _g = no_graph();
                wm.img_step(&s, &a).0
            };
            feats.push(ns.feat());
            actions.push(a);
            s = ns;
        }
        // [H+1, N, F]; under REINFORCE no gradient reaches them, and the heads gather over
        // their one-hot part.
        let feat = wm.features(&Tensor::stack(&feats, 0));
        let act = Tensor::stack(&actions, 0); // [H, N, A]
        let next = feat.narrow0(1, h);
        // [H, N, A] and [H, N].
        let (ent, logp) = if through_dynamics {
            let logp = reinforce.then(|| Tensor::stack(&logps, 0));
            (Tensor::stack(&entropies, 0), logp)
        } else {
            let pi = self.policy_of_features(&feat.narrow0(0, h));
            let logp = reinforce.then(|| {
                let lp = pi.log_prob_dims(&Tensor::stack(&drawn, 0)) * score_w;
                (lp * chosen.unsqueeze(1)).sum_dim_intlist(-1, false, Kind::Float)
            });
            (pi.entropy_dims(), logp)
        };
        // DreamerV3's returns take their values from the critic itself (DreamerV2's from
        // the slow one): then one forward of the critic over every imagined state serves
        // both the returns (its value, with the states' gradient through the dynamics)
        // and, over the first H, the critic's own loss (its gradient to the critic's
        // weights). The actor's step comes first and changes no weight of the critic, so
        // the outputs are the same as a second forward would give.
        let critic_out = (self.cfg.target_every == 0).then(|| self.critic.forward_features(&feat));
        let (rew, cont, values) = {
            let _g = no_graph();
            let mut rew = reward(wm, &feat.narrow0(0, h), &act, &next); // [H, N]
            let cont = wm.cont_of_features(&next);
            // Values for the returns: the slow critic when it is a target network
            // (DreamerV2), the critic itself otherwise.
            let values = match &critic_out {
                Some(out) => self.value_of_out(out),
                None => self.value_with(&self.slow, &feat),
            };
            if self.restart_after_end {
                // A typical state's worth: the critic's mean over the starts, which are
                // the replay's own posterior states.
                let restart = values.get(0).mean(Kind::Float);
                rew = with_restart(&rew, &cont, self.cfg.gamma, &restart);
            }
            (rew, cont, values)
        };
        // [H, N]
        let ret = lambda_returns(&rew, &values, &cont, self.cfg.gamma, self.cfg.lambda);
        // Weights: how likely each imagined step is still inside the episode.
        let ones = cont.get(0).ones_like().unsqueeze(0);
        let disc = Tensor::cat(&[ones, cont.narrow(0, 0, h - 1) * self.cfg.gamma], 0);
        let weight = disc.cumprod(0, Kind::Float).detach();
        if self.cfg.return_norm {
            self.norm.update(&ret);
        }
        let scale = if self.cfg.return_norm {
            self.norm.scale()
        } else {
            1.0
        };
        let base = values.narrow(0, 0, h).detach();
        let adv = (&ret - &base) / scale;
        // [H, 1, A]: the entropies that count toward the bonus.
        let ent_chosen = &ent * chosen.unsqueeze(1);
        // REINFORCE's score, weighted in the log-probabilities, and the advantage itself,
        // whose gradient reaches the policy through the samples only, scaled there.
        let actor_obj = match (&logp, through_dynamics) {
            (Some(lp), true) => lp * adv.detach() + &adv,
            (Some(lp), false) => lp * adv.detach(),
            (None, _) => adv.shallow_clone(),
        };
        // [H, N, A] -> the bonus [H, N].
        let bonus = ent_chosen.sum_dim_intlist(-1, false, Kind::Float) * self.cfg.entropy;
        let actor_loss = -(&weight * (actor_obj + bonus)).mean(Kind::Float);
        // The steps change the weights.
        drop(cast);
        // Through the dynamics the actor's loss runs through the critic's forward, which
        // must stay for the critic's own backward.
        let keep = through_dynamics && critic_out.is_some();
        let actor_norm = self.opt_actor.step(&actor_loss, keep);
        let feat_sg = feat.narrow0(0, h).detach();
        // One forward of the critic serves both targets: the returns and the slow critic.
        let out = match &critic_out {
            Some(out) => out.narrow(0, 0, h),
            None => self.critic.forward_features(&feat_sg),
        };
        let mut critic_loss = self.critic_loss_of(&out, &ret.detach());
        let slow_target = (self.cfg.slow_reg > 0.0)
            .then(|| tch::no_grad(|| self.value_with(&self.slow, &feat_sg)));
        if let Some(slow) = &slow_target {
            critic_loss += self.critic_loss_of(&out, slow) * self.cfg.slow_reg;
        }
        let mut critic_loss = (&weight * critic_loss).mean(Kind::Float);
        let mut replay_return = None;
        if let Some(rp) = replay.filter(|_| self.cfg.replay_value > 0.0) {
            let (loss, rret) = self.replay_value_loss(rp, &out, &ret, slow_target.as_ref());
            critic_loss += loss * self.cfg.replay_value;
            replay_return = Some(rret);
        }
        let critic_norm = self.opt_critic.step(&critic_loss, false);
        self.updates += 1;
        if self.cfg.target_every > 0 {
            if self.updates.is_multiple_of(self.cfg.target_every) {
                self.mix_slow(1.0);
            }
        } else {
            self.mix_slow(self.cfg.slow_mix);
        }
        let scalar = |t: &Tensor| f64::try_from(t.detach().mean(Kind::Float)).unwrap_or(f64::NAN);
        let mut m = BTreeMap::new();
        m.insert("ac/actor_loss".into(), scalar(&actor_loss));
        m.insert("ac/critic_loss".into(), scalar(&critic_loss));
        m.insert("ac/return".into(), scalar(&ret));
        if let Some(r) = &replay_return {
            m.insert("ac/replay_return".into(), scalar(r));
        }
        m.insert("ac/imagined_reward".into(), scalar(&rew));
        m.insert(
            "ac/entropy".into(),
            scalar(&ent.sum_dim_intlist(-1, false, Kind::Float)),
        );
        m.insert("ac/return_scale".into(), scale);
        m.insert("ac/actor_grad_norm".into(), actor_norm);
        m.insert("ac/critic_grad_norm".into(), critic_norm);
        m
    }
}

/// `x` itself, whose gradient is multiplied by `w` (broadcast over its last dimension) on
/// the way back: sg(x) + (x - sg(x)) w, exact in value since x - sg(x) is 0.
fn scale_gradient(x: &Tensor, w: &Tensor) -> Tensor {
    let sg = x.detach();
    &sg + (x - &sg) * w
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world_model::Shapes;

    #[test]
    fn scaled_gradient_keeps_the_value_and_scales_the_gradient() {
        let _torch = crate::torch_serial();
        let x = Tensor::from_slice(&[0.35f32, -0.7, 0.1, 0.5])
            .reshape([2, 2])
            .set_requires_grad(true);
        let w = Tensor::from_slice(&[0.0f32, 0.75]);
        let y = scale_gradient(&x, &w);
        assert!(y.equal(&x.detach()));
        (&y * Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).reshape([2, 2]))
            .sum(Kind::Float)
            .backward();
        let g = Vec::<f32>::try_from(x.grad().flatten(0, -1)).unwrap();
        assert_eq!(g, vec![0.0, 1.5, 0.0, 3.0]);
    }

    #[test]
    fn imagination_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        prefers_the_rewarded_action(ActorGrad::Dynamics, 150, vec![]);
    }

    #[test]
    fn reinforce_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        // Its rollout records no graph: the actor's gradient comes from the log-densities.
        prefers_the_rewarded_action(ActorGrad::Reinforce, 300, vec![]);
    }

    #[test]
    fn binned_reinforce_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        // The greedy action must become the top value of the first dimension.
        let bins = vec![vec![-1.0, -0.5, 0.0, 0.5, 1.0], vec![-1.0, 0.0, 1.0]];
        prefers_the_rewarded_action(ActorGrad::Reinforce, 300, bins);
    }

    #[test]
    fn binned_straight_through_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        let bins = vec![vec![-1.0, 0.0, 1.0], vec![-1.0, 1.0]];
        prefers_the_rewarded_action(ActorGrad::Dynamics, 150, bins);
    }

    #[test]
    fn the_mix_of_both_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        prefers_the_rewarded_action(ActorGrad::Both, 150, vec![]);
    }

    #[test]
    fn the_critic_learns_the_imagined_return_with_either_actor_gradient() {
        let _torch = crate::torch_serial();
        // A reward of 1 at every imagined step: the critic's value at the starts must
        // climb from about 0 to the imagined return it bootstraps, whichever gradient the
        // actor takes (through the dynamics its loss runs through the critic's forward,
        // which the critic's own loss then reuses).
        for grad in [ActorGrad::Reinforce, ActorGrad::Dynamics] {
            let (wm, mut ac) = critic_test_setup(ActorCriticConfig {
                horizon: 5,
                actor_grad: grad,
                ..Default::default()
            });
            let start = wm.initial(32).detach();
            let ones = |_: &WorldModel, before: &Features, _: &Tensor, _: &Features| {
                before.select(-1, 0).ones_like()
            };
            let value = |ac: &ActorCritic| {
                f64::try_from(ac.value(&start.feat()).mean(Kind::Float)).unwrap()
            };
            let v0 = value(&ac);
            let mut m = BTreeMap::new();
            for _ in 0..300 {
                m = ac.train(&wm, &start, &ones);
            }
            let (v1, ret) = (value(&ac), m["ac/return"]);
            assert!(v0.abs() < 0.5, "{grad:?}: an untrained critic, {v0}");
            assert!(
                ret > 1.0 && (v1 - ret).abs() < 0.15 * ret,
                "{grad:?}: value {v0:.2} -> {v1:.2}, imagined return {ret:.2}"
            );
        }
    }

    /// The tiny world model and an actor-critic of `cfg` on it whose critic learns fast,
    /// from a fixed seed: the critic's tests.
    fn critic_test_setup(cfg: ActorCriticConfig) -> (WorldModel, ActorCritic) {
        tch::manual_seed(5);
        let (model, shapes) = tiny_model();
        let optim = OptimConfig {
            critic_lr: 3e-3,
            ..Default::default()
        };
        let wm = WorldModel::new(&model, &optim, shapes, Device::Cpu);
        let ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
        (wm, ac)
    }

    /// The tiny world model from seed 3, with actor and critic rates fast enough for a few
    /// hundred updates to settle: the actor's preference tests.
    fn fast_actor_setup() -> (ModelConfig, OptimConfig, WorldModel) {
        tch::manual_seed(3);
        let (model, shapes) = tiny_model();
        let optim = OptimConfig {
            actor_lr: 3e-3,
            critic_lr: 3e-3,
            ..Default::default()
        };
        let wm = WorldModel::new(&model, &optim, shapes, Device::Cpu);
        (model, optim, wm)
    }

    /// The tiny world model from torch's generator at `seed`, with the default rates.
    fn tiny_setup(seed: i64) -> (ModelConfig, OptimConfig, WorldModel) {
        tch::manual_seed(seed);
        let (model, shapes) = tiny_model();
        let optim = OptimConfig::default();
        let wm = WorldModel::new(&model, &optim, shapes, Device::Cpu);
        (model, optim, wm)
    }

    /// A world model small enough for tests: a 16 x 16 one-channel view, two actions.
    fn tiny_model() -> (ModelConfig, Shapes) {
        let model = ModelConfig {
            deter: 16,
            stoch: 4,
            classes: 4,
            units: 32,
            layers: 1,
            cnn_depth: 4,
            ..Default::default()
        };
        let shapes = Shapes {
            image_channels: 1,
            image_size: 16,
            vector: 1,
            action: 2,
        };
        (model, shapes)
    }

    #[test]
    fn the_continue_head_charges_the_end_penalty_at_its_chance_of_an_end() {
        let _torch = crate::torch_serial();
        let (_, _, wm) = tiny_setup(0);
        let feat = wm.initial(5).feat().randn_like();
        let v = |t: &Tensor| Vec::<f64>::try_from(t.to_kind(Kind::Double)).unwrap();
        let (head, cont) = (v(&wm.reward_of(&feat)), v(&wm.cont_of(&feat)));
        let charged = v(&task_head_reward(
            &wm,
            &Features::dense(feat.shallow_clone()),
            50.0,
        ));
        for i in 0..5 {
            // r - 50 (1 - c): a state sure to end costs the whole penalty, one sure to
            // go on nothing.
            let want = head[i] - 50.0 * (1.0 - cont[i]);
            assert!(
                (charged[i] - want).abs() < 1e-4,
                "{i}: {} vs {want}",
                charged[i]
            );
            assert!(charged[i] < head[i]);
        }
        assert_eq!(
            v(&task_head_reward(
                &wm,
                &Features::dense(feat.shallow_clone()),
                0.0
            )),
            head
        );
    }

    #[test]
    fn gradient_weights_of_each_actor_gradient() {
        let _torch = crate::torch_serial();
        let (model, _) = tiny_model();
        let optim = OptimConfig::default();
        let weights = |actor_grad| {
            let cfg = ActorCriticConfig {
                actor_grad,
                actor_grad_mix: 0.25,
                ..Default::default()
            };
            ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu).gradient_weights()
        };
        assert_eq!(weights(ActorGrad::Reinforce), (1.0, 0.0));
        assert_eq!(weights(ActorGrad::Dynamics), (0.0, 1.0));
        assert_eq!(weights(ActorGrad::Both), (0.25, 0.75));
    }

    #[test]
    fn the_replay_value_loss_teaches_the_critic_what_the_replay_paid() {
        let _torch = crate::torch_serial();
        // Imagination pays nothing; the replayed sequences pay 1 per step. Only with the
        // replay value loss does the critic learn that the starts are worth something:
        // with gamma 0.9 the replay's returns tend to 1 / (1 - 0.9) = 10 far from the
        // sequence's end, and the imagined ones stay 0.
        let value_after = |replay_value: f64| {
            let (wm, mut ac) = critic_test_setup(ActorCriticConfig {
                horizon: 5,
                gamma: 0.9,
                replay_value,
                ..Default::default()
            });
            let (b, t) = (4, 8);
            let start = wm.initial(b * t).detach();
            let o = (Kind::Float, Device::Cpu);
            let targets = ReplayTargets {
                reward: Tensor::ones([b, t], o),
                terminal: Tensor::zeros([b, t], o),
                last: Tensor::zeros([b, t], o),
                earlier: None,
            };
            let nothing = |_: &WorldModel, _: &Features, a: &Tensor, _: &Features| {
                a.select(-1, 0).zeros_like()
            };
            let mut m = BTreeMap::new();
            for _ in 0..100 {
                m = ac.train_with_replay(&wm, &start, &nothing, Some(&targets));
            }
            assert_eq!(m.contains_key("ac/replay_return"), replay_value > 0.0);
            f64::try_from(ac.value(&start.feat()).mean(Kind::Float)).unwrap()
        };
        let with = value_after(1.0);
        let without = value_after(0.0);
        assert!(
            with > 0.5 && without.abs() < 0.05,
            "with the replay value loss: {with}; imagination alone: {without}"
        );
    }

    #[test]
    fn with_imag_last_the_replay_value_loss_still_learns_the_steps_before_the_starts() {
        let _torch = crate::torch_serial();
        // Sequences of 8, imagination from the last 2. The replay pays 1 per step before
        // the starts and nothing from them on, imagination nothing: only the steps before
        // the starts tell the critic that anything is paid, and it learns that there only
        // when they are handed in.
        let (b, t, n) = (4, 8, 2);
        let value_there = |with_earlier: bool| {
            let (wm, mut ac) = critic_test_setup(ActorCriticConfig {
                horizon: 5,
                gamma: 0.9,
                replay_value: 1.0,
                ..Default::default()
            });
            let start = wm.initial(b * n).detach();
            let o = (Kind::Float, Device::Cpu);
            let f = start.feat().size()[1];
            tch::manual_seed(9);
            let feat = Tensor::randn([b, t - n, f], o);
            let earlier = with_earlier.then(|| EarlierSteps {
                feat: feat.shallow_clone(),
                reward: Tensor::ones([b, t - n], o),
                terminal: Tensor::zeros([b, t - n], o),
                last: Tensor::zeros([b, t - n], o),
            });
            let targets = ReplayTargets {
                reward: Tensor::zeros([b, n], o),
                terminal: Tensor::zeros([b, n], o),
                last: Tensor::zeros([b, n], o),
                earlier,
            };
            let nothing = |_: &WorldModel, _: &Features, a: &Tensor, _: &Features| {
                a.select(-1, 0).zeros_like()
            };
            for _ in 0..100 {
                ac.train_with_replay(&wm, &start, &nothing, Some(&targets));
            }
            f64::try_from(ac.value(&feat).mean(Kind::Float)).unwrap()
        };
        let with = value_there(true);
        let without = value_there(false);
        // The replay's returns at the steps before the starts: 1 + 0.9 + ... + 0.9^4 = 4.1
        // at the first (five paid steps follow it), 0 at the last (the start after it
        // pays nothing and its imagined return is 0); 2.2 on average.
        assert!(
            with > 1.0 && without.abs() < 0.2,
            "with the steps before the starts: {with}; without them: {without}"
        );
    }

    /// A reward that pays for one action dimension: the actor's mean there must move up.
    fn prefers_the_rewarded_action(actor_grad: ActorGrad, updates: u64, bins: Vec<Vec<f64>>) {
        let (model, optim, wm) = fast_actor_setup();
        let binned = !bins.is_empty();
        let cfg = ActorCriticConfig {
            horizon: 5,
            actor_grad,
            action_bins: bins,
            ..Default::default()
        };
        let mut ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
        let start = wm.initial(64).detach();
        if binned {
            // Every action it takes is one of its values.
            let a = ac.policy(&start.feat()).rsample();
            assert!(a.equal(&ac.snap(&a)));
        }
        let pays = |_: &WorldModel, _: &Features, a: &Tensor, _: &Features| a.select(-1, 0);
        // The first dimension's expected action: the normal's mean; for bins (whose greedy
        // action may start at the top already) the mean of 16 samples per state.
        let first_dim = |ac: &ActorCritic| {
            let pi = ac.policy(&start.feat());
            let a = if binned {
                Tensor::stack(&(0..16).map(|_| pi.rsample()).collect::<Vec<_>>(), 0)
            } else {
                pi.mode()
            };
            f64::try_from(a.select(-1, 0).mean(Kind::Float)).unwrap()
        };
        let mean0 = first_dim(&ac);
        let mut m = BTreeMap::new();
        for _ in 0..updates {
            m = ac.train(&wm, &start, &pays);
        }
        let mean1 = first_dim(&ac);
        // Whatever the initial mean (tests share torch's global generator, so the start
        // varies), training closes most of the distance to the bound at 1.
        assert!(
            mean1 > 0.8 && mean1 - mean0 > 0.5 * (1.0 - mean0),
            "actor mean {mean0:.3} -> {mean1:.3}"
        );
        assert!(m["ac/return"] > 0.0);
        // The slow critic follows the critic.
        assert!(ac.updates == updates);
    }

    /// Imagination under REINFORCE takes the policy's densities and entropies in one pass
    /// over all its steps: the policy over [H, N] features must give, step by step, those
    /// of the policy over each step's [N], binned and normal alike.
    #[test]
    fn the_policy_over_all_steps_is_the_policy_of_each_step() {
        let _torch = crate::torch_serial();
        let (model, optim, wm) = tiny_setup(8);
        for bins in [vec![], vec![vec![-0.5, 0.0, 0.5], vec![-1.0, 1.0]]] {
            let cfg = ActorCriticConfig {
                action_bins: bins,
                ..Default::default()
            };
            let ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
            let (h, n) = (3, 8);
            let s = wm.initial(h * n).detach();
            let feat =
                s.feat().reshape([h, n, -1]) + Tensor::randn([h, n, 1], (Kind::Float, Device::Cpu));
            let all = ac.policy(&feat);
            let acts: Vec<Tensor> = (0..h).map(|t| ac.policy(&feat.get(t)).sample()).collect();
            let a = Tensor::stack(&acts, 0);
            let (lp, ent) = (all.log_prob_dims(&a), all.entropy_dims());
            assert_eq!(lp.size(), [h, n, 2]);
            for t in 0..h {
                let one = ac.policy(&feat.get(t));
                let close =
                    |x: &Tensor, y: &Tensor| f64::try_from((x - y).abs().max()).unwrap() < 1e-5;
                assert!(close(&lp.get(t), &one.log_prob_dims(&acts[t as usize])));
                assert!(close(&ent.get(t), &one.entropy_dims()));
            }
        }
    }

    #[test]
    fn steering_penalty_by_hand() {
        let _torch = crate::torch_serial();
        // Steer first, acceleration second: only |steer| beyond delta pays, whatever the
        // acceleration.
        let a = Tensor::from_slice(&[0.0f32, 1.0, 0.5, -1.0, -0.6, 0.0, 0.9, 0.9]).reshape([4, 2]);
        let p = Vec::<f32>::try_from(steering_penalty(&a, 0.5, 0.25)).unwrap();
        assert_eq!(p, vec![0.0, 0.0, -0.25, -0.25]);
    }

    #[test]
    fn imagination_holds_a_held_dimension_between_its_choices() {
        let _torch = crate::torch_serial();
        use std::cell::RefCell;

        let (model, optim, wm) = tiny_setup(6);
        for actor_grad in [ActorGrad::Reinforce, ActorGrad::Dynamics] {
            let cfg = ActorCriticConfig {
                horizon: 7,
                actor_grad,
                action_hold: vec![1, 3],
                ..Default::default()
            };
            let mut ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
            let seen = RefCell::new(None);
            let reward = |_: &WorldModel, _: &Features, a: &Tensor, _: &Features| {
                *seen.borrow_mut() = Some(a.detach().copy());
                a.select(-1, 1)
            };
            let m = ac.train(&wm, &wm.initial(32).detach(), &reward);
            assert!(m.values().all(|v| v.is_finite()), "{m:?}");
            let act = seen.borrow_mut().take().unwrap(); // [H, N, A]
            for t in 1..7 {
                let changed = |d: i64| {
                    let moved = act
                        .get(t)
                        .select(-1, d)
                        .ne_tensor(&act.get(t - 1).select(-1, d));
                    f64::try_from(moved.to_kind(Kind::Float).mean(Kind::Float)).unwrap()
                };
                // Steps 3 and 6 choose the speed afresh, the rest hold it exactly; the steer
                // is drawn at every step. (A fresh draw may repeat its value where two
                // samples clip at the same bound, so choices are told by most rows moving.)
                let speed = changed(1);
                if t % 3 == 0 {
                    assert!(speed > 0.5, "{actor_grad:?} step {t}: {speed}");
                } else {
                    assert_eq!(speed, 0.0, "{actor_grad:?} step {t}");
                }
                assert!(changed(0) > 0.5, "{actor_grad:?} step {t}");
            }
        }
    }

    #[test]
    fn imagination_feeds_the_model_and_the_reward_actions_in_range() {
        let _torch = crate::torch_serial();
        use std::cell::Cell;

        let (model, optim, wm) = tiny_setup(5);
        for actor_grad in [ActorGrad::Reinforce, ActorGrad::Dynamics, ActorGrad::Both] {
            // A spread of 3 to 5 puts most samples beyond the bounds.
            let cfg = ActorCriticConfig {
                horizon: 4,
                actor_grad,
                min_std: 3.0,
                max_std: 5.0,
                ..Default::default()
            };
            let mut ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
            let (largest, at_bound) = (Cell::new(0.0f64), Cell::new(0.0f64));
            let seen = |_: &WorldModel, _: &Features, a: &Tensor, _: &Features| {
                largest.set(f64::try_from(a.abs().max()).unwrap());
                let share = a.abs().eq(1.0).to_kind(Kind::Float).mean(Kind::Float);
                at_bound.set(f64::try_from(share).unwrap());
                a.select(-1, 0)
            };
            let m = ac.train(&wm, &wm.initial(64).detach(), &seen);
            assert!(m.values().all(|v| v.is_finite()), "{m:?}");
            assert!(largest.get() <= 1.0, "{actor_grad:?}: {}", largest.get());
            // The samples did go past the bounds: most sit exactly on them.
            assert!(at_bound.get() > 0.5, "{actor_grad:?}: {}", at_bound.get());
        }
    }
}

#[cfg(test)]
mod dreamerv2_tests {
    use super::*;
    use crate::config::{Algo, Config};
    use crate::world_model::{Batch, Shapes};

    #[test]
    fn dreamerv2_is_a_configuration_that_trains() {
        let _torch = crate::torch_serial();
        tch::manual_seed(4);
        let mut cfg = Config::build(
            "tiny",
            Algo::Dreamerv2,
            &["actor_critic.target_every=5".into()],
        )
        .unwrap();
        cfg.model.units = 32;
        let shapes = Shapes {
            image_channels: 2,
            image_size: 16,
            vector: 4,
            action: 2,
        };
        let mut wm = WorldModel::new(&cfg.model, &cfg.optim, shapes, Device::Cpu);
        let mut ac = ActorCritic::new(&cfg.model, &cfg.actor_critic, &cfg.optim, 2, Device::Cpu);
        let o = (Kind::Float, Device::Cpu);
        let batch = Batch {
            image: Tensor::rand([2, 6, 2, 16, 16], o).round(),
            vector: Tensor::randn([2, 6, 4], o),
            action: Tensor::zeros([2, 6, 2], o),
            reward: Tensor::randn([2, 6], o),
            cont: Tensor::ones([2, 6], o),
            first: Tensor::zeros([2, 6], o),
        };
        // Reward and value heads regress a scalar: no two-hot bins.
        let feat = wm.initial(3).feat();
        assert_eq!(wm.reward_of(&feat).size(), vec![3]);
        for k in 1..=10 {
            let (m, starts) = wm.train_step(&batch);
            assert!(m.values().all(|v| v.is_finite()), "{m:?}");
            let am = ac.train(&wm, &starts, &head_reward);
            assert!(am.values().all(|v| v.is_finite()), "{am:?}");
            assert_eq!(am["ac/return_scale"], 1.0, "no return normalisation");
            // The target critic is a hard copy every 5 updates, and apart in between.
            let slow = ac.slow_vs.variables();
            let same = ac
                .vs
                .variables()
                .iter()
                .filter(|(n, _)| n.starts_with("critic"))
                .all(|(n, t)| t.equal(&slow[n]));
            assert_eq!(same, k % 5 == 0, "update {k}");
        }
    }
}
