//! The actor-critic, trained in imagination (DreamerV3 section 2 of the design note):
//! rollouts of H steps from every posterior state, lambda-returns, return normalisation,
//! a slow critic, gradients through the dynamics (or REINFORCE), an entropy bonus.
//!
//! The reward of imagined steps comes from a function handed in, `RewardFn`, the reward
//! head by default; the intrinsic reward and the steering penalty plug in there.

use std::collections::BTreeMap;

use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::config::{ActorCriticConfig, ActorGrad, ModelConfig, OptimConfig};
use crate::hold::ActionHold;
use crate::lookahead::{cross_entropy, improved_policy};
use crate::nn::dist::{Binned, BoundedNormal, TwoHot};
use crate::nn::entropy_floor::EntropyFloor;
use crate::nn::layers::{CastOnce, Mlp};
use crate::nn::optim::Adam;
use crate::nn::returns::{lambda_returns, replay_lambda_returns, PercentileNormalizer};
use crate::world_model::{named_params, State, WorldModel};

/// Reward of imagined steps: (world model, features before [H, N, F], actions taken
/// [H, N, A], features after [H, N, F]) -> [H, N].
pub type RewardFn<'a> = dyn Fn(&WorldModel, &Tensor, &Tensor, &Tensor) -> Tensor + 'a;

/// The learned reward head: the default reward of imagination.
pub fn head_reward(wm: &WorldModel, _before: &Tensor, _action: &Tensor, after: &Tensor) -> Tensor {
    wm.reward_of(after)
}

/// The reward head, with the infraction penalty charged by the continue head where
/// `end_penalty` > 0 (`model.penalty_by_continue`, under which the head learnt the reward
/// without it): r(s') - penalty x (1 - cont(s')), the penalty at the chance that the
/// episode ends at s', so that the reward and the end of an imagined crash agree.
pub fn task_head_reward(wm: &WorldModel, after: &Tensor, end_penalty: f64) -> Tensor {
    let r = wm.reward_of(after);
    if end_penalty > 0.0 {
        r + (wm.cont_of(after) - 1.0) * end_penalty
    } else {
        r
    }
}

/// The paper's steering penalty (eq. 5) on actions [..., A] (steer first): `-penalty` where
/// |steer| > `delta`, else 0. A function of the action, so imagination applies it exactly.
pub fn steering_penalty(action: &Tensor, delta: f64, penalty: f64) -> Tensor {
    action.select(-1, 0).abs().gt(delta).to_kind(Kind::Float) * (-penalty)
}

/// What the replayed batch itself says about returns, for DreamerV3's replay value loss:
/// [B, T] each, in the order of the batch's posterior states (the starts of imagination),
/// at t about the step that ends at t. `reward`: the real reward with whatever shaping
/// imagination adds (the steering penalty of the action that led there); `terminal`,
/// `last`: 1 where the episode ended there (`last` also where it was cut off);
/// `action` [B, T, A]: the action that led to each step (zeros at an episode's first),
/// the previous action of the first imagined step.
pub struct ReplayTargets {
    pub reward: Tensor,
    pub terminal: Tensor,
    pub last: Tensor,
    pub action: Tensor,
    /// The replayed steps before the starts, where imagination starts from the last
    /// states of each sequence only (`imag_last`) and the replay value loss is on.
    pub earlier: Option<EarlierSteps>,
}

/// The replayed steps before imagination's starts (the first T - n of each sequence, where
/// it starts from the last n): their posterior features [B, T - n, F] and what the replay
/// says about them, [B, T - n] each as in `ReplayTargets`. With them the replay value loss
/// runs along whole sequences, bootstrapped from the critic's own value where there is no
/// imagined return (plain TD(lambda) on the replayed steps), so that it still sees what
/// followed every replayed state while imagination starts from a quarter of them.
pub struct EarlierSteps {
    pub feat: Tensor,
    pub reward: Tensor,
    pub terminal: Tensor,
    pub last: Tensor,
}

/// -`penalty` x |steer change| of each action [H, N, A] from the one before it, `prev`
/// [N, A] before the first: [H, N].
pub fn steer_change_penalty(actions: &Tensor, prev: &Tensor, penalty: f64) -> Tensor {
    let h = actions.size()[0];
    let before = Tensor::cat(&[prev.unsqueeze(0), actions.narrow(0, 0, h - 1)], 0);
    (actions.select(-1, 0) - before.select(-1, 0)).abs() * (-penalty)
}

/// The speed (m/s) under which `standing_steer_penalty` counts a car as standing: the
/// world's own standing (1 km/h) with room for the decoder's error.
pub const STANDING_SPEED: f64 = 0.5;

/// -`penalty` x |steer| of each action [..., A] (steer first) taken where the car stood,
/// `speed` [...] in m/s under STANDING_SPEED; 0 where it moved: [...]. A standing car's
/// steer moves nothing, so nothing else shapes it, and the actor, continuous in its
/// inputs, drives off with the steer it held: this makes that steer straight.
pub fn standing_steer_penalty(action: &Tensor, speed: &Tensor, penalty: f64) -> Tensor {
    action.select(-1, 0).abs() * speed.lt(STANDING_SPEED).to_kind(Kind::Float) * (-penalty)
}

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
    /// The per-dimension entropy weights on top of `cfg.entropy`, when floors are set.
    pub entropy_floor: EntropyFloor,
    /// Which decisions choose each action dimension (`actor_critic.action_hold`).
    pub hold: ActionHold,
    twohot: TwoHot,
    pub updates: u64,
    act_dim: i64,
    /// The values of each action dimension when the policy is binned; empty: the bounded
    /// normal.
    bins: Vec<Tensor>,
    unimix: f64,
}

/// The actor's distribution over actions [N, A].
pub enum Policy {
    Normal(BoundedNormal),
    Binned(Binned),
}

impl Policy {
    /// A sample whose gradient reaches the policy (reparameterised, or straight-through).
    pub fn rsample(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.rsample(),
            Policy::Binned(d) => d.rsample(),
        }
    }

    /// The greedy action: the normal's mean, or each dimension's most likely value.
    pub fn mode(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.mean.shallow_clone(),
            Policy::Binned(d) => d.mode(),
        }
    }

    pub fn log_prob(&self, a: &Tensor) -> Tensor {
        match self {
            Policy::Normal(d) => d.log_prob(a),
            Policy::Binned(d) => d.log_prob(a),
        }
    }

    /// Log-probability of each action dimension [N, A].
    pub fn log_prob_dims(&self, a: &Tensor) -> Tensor {
        match self {
            Policy::Normal(d) => d.log_prob_dims(a),
            Policy::Binned(d) => d.log_prob_dims(a),
        }
    }

    pub fn entropy(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.entropy(),
            Policy::Binned(d) => d.entropy(),
        }
    }

    /// Entropy of each action dimension [N, A].
    pub fn entropy_dims(&self) -> Tensor {
        match self {
            Policy::Normal(d) => d.entropy_dims(),
            Policy::Binned(d) => d.entropy_dims(),
        }
    }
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
            entropy_floor: EntropyFloor::new(&cfg.entropy_floor, cfg.entropy_floor_rate),
            hold: ActionHold::new(&cfg.action_hold),
            twohot: TwoHot::new(model.bins, -20.0, 20.0, device),
            updates: 0,
            act_dim,
            bins,
            unimix: model.unimix,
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
        let out = self.actor.forward(feat);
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

    fn value_with(&self, head: &Mlp, feat: &Tensor) -> Tensor {
        self.value_of_out(&head.forward(feat))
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
        self.value_with(&self.critic, feat)
    }

    /// Loss of critic outputs `out` toward `target` values.
    fn critic_loss_of(&self, out: &Tensor, target: &Tensor) -> Tensor {
        if self.twohot_critic {
            self.twohot.loss(out, target)
        } else {
            (out.squeeze_dim(-1) - target).square() * 0.5
        }
    }

    /// Per action dimension, REINFORCE's weight and the dynamics gradient's: (1, 0) for
    /// REINFORCE, (0, 1) through the dynamics, (mix, 1 - mix) for both (DreamerV2).
    fn gradient_weights(&self) -> (Vec<f64>, Vec<f64>) {
        let dims = self.act_dim as usize;
        let per_dim = if self.cfg.actor_grad_dims.is_empty() {
            vec![self.cfg.actor_grad; dims]
        } else {
            self.cfg.actor_grad_dims.clone()
        };
        let mix = self.cfg.actor_grad_mix;
        let (mut score, dynamics): (Vec<f64>, Vec<f64>) = per_dim
            .iter()
            .map(|g| match g {
                ActorGrad::Reinforce => (1.0, 0.0),
                ActorGrad::Dynamics => (0.0, 1.0),
                ActorGrad::Both => (mix, 1.0 - mix),
            })
            .unzip();
        if self.looks_ahead() {
            // The lookahead's cross-entropy takes the place of the score there.
            score[self.cfg.lookahead_dim] = 0.0;
        }
        (score, dynamics)
    }

    /// Whether a dimension's choice is learnt by looking ahead (`lookahead.rs`).
    fn looks_ahead(&self) -> bool {
        self.cfg.lookahead_eta > 0.0 && !self.bins.is_empty()
    }

    /// The lookahead's loss for the starts `start` under the return scale `scale`, with
    /// each value's share of the starts where its held return is the best (`lookahead.rs`).
    fn lookahead_loss(
        &self,
        wm: &WorldModel,
        start: &State,
        reward: &RewardFn,
        scale: f64,
    ) -> Option<(Tensor, Vec<f64>)> {
        let d = self.cfg.lookahead_dim;
        let values = &self.bins[d];
        let k = values.size()[0];
        let n = start.h.size()[0];
        let steps = self.hold.every(d);
        let q = tch::no_grad(|| {
            // Every start K times over, block by block: block b holds value b.
            let mut s = State {
                h: start.h.detach().repeat([k, 1]),
                z: start.z.detach().repeat([k, 1]),
            };
            let held = values.repeat_interleave_self_int(n, 0, None).unsqueeze(-1);
            let mut only_d = vec![0.0f32; self.act_dim as usize];
            only_d[d] = 1.0;
            let only_d = Tensor::from_slice(&only_d).to_device(held.device());
            let (mut rewards, mut conts) = (Vec::new(), Vec::new());
            let mut prev: Option<Tensor> = None;
            for t in 0..steps {
                let feat = s.feat();
                let mut a = self.policy(&feat).rsample();
                if let Some(p) = prev.as_ref().filter(|_| self.hold.is_active()) {
                    a = self.hold.apply(&a, p, None, t);
                }
                let a = &a * (only_d.ones_like() - &only_d) + &held * &only_d;
                let ns = wm.img_step(&s, &a).0;
                let next = ns.feat();
                let r = reward(wm, &feat.unsqueeze(0), &a.unsqueeze(0), &next.unsqueeze(0));
                rewards.push(r.squeeze_dim(0));
                conts.push(wm.cont_of(&next));
                prev = Some(a);
                s = ns;
            }
            let after = s.feat();
            let v = if self.cfg.target_every == 0 {
                self.value(&after)
            } else {
                self.value_with(&self.slow, &after)
            };
            // The held return is the lambda-return at lambda 1: the rewards, then only the
            // value after the last step (the values before it are weighted 1 - lambda = 0).
            let values = v.unsqueeze(0).repeat([steps as i64 + 1, 1]);
            let q = lambda_returns(
                &Tensor::stack(&rewards, 0),
                &values,
                &Tensor::stack(&conts, 0),
                self.cfg.gamma,
                1.0,
            );
            q.get(0).reshape([k, n])
        });
        let Policy::Binned(pi) = self.policy(&start.feat().detach()) else {
            return None;
        };
        let logp = pi.log_probs_of(d).transpose(0, 1); // [K, N]
        let prior = pi.probs_of(d).transpose(0, 1).detach();
        let target = improved_policy(&prior, &q, scale, self.cfg.lookahead_eta);
        let best =
            q.argmax(0, false)
                .onehot(k)
                .to_kind(Kind::Float)
                .mean_dim(0, false, Kind::Float);
        let best = Vec::<f64>::try_from(best.to_kind(Kind::Double)).unwrap_or_default();
        Some((cross_entropy(&target, &logp), best))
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
        let through_dynamics = dyn_w.iter().any(|&w| w > 0.0);
        let reinforce = score_w.iter().any(|&w| w > 0.0);
        // Each dimension's share of the gradient through the dynamics, applied to the
        // sample's gradient (its value is unchanged); none where every share is whole.
        let dyn_scale = (through_dynamics && dyn_w.iter().any(|&w| w != 1.0)).then(|| {
            Tensor::from_slice(&dyn_w)
                .to_kind(Kind::Float)
                .to_device(start.h.device())
        });
        let score_w_t = Tensor::from_slice(&score_w)
            .to_kind(Kind::Float)
            .to_device(start.h.device());
        let cast = CastOnce::open();
        // With REINFORCE no gradient flows through the imagined states, rewards or values:
        // those then record no graph (the policy's own outputs still do), which saves its
        // memory and the time to build it.
        let no_graph = || (!through_dynamics).then(tch::no_grad_guard);
        let mut s = start.detach();
        let mut feats = vec![s.feat()];
        let mut actions = Vec::new();
        let mut entropies = Vec::new();
        let mut logps = Vec::new();
        // Per step, 1 for each dimension the policy chooses there and 0 for each it holds
        // (`action_hold`; all 1 without it): held dimensions take neither REINFORCE's
        // score nor the entropy bonus, their choice was made before.
        let mut chosen = Vec::new();
        for t in 0..h {
            let pi = self.policy(&feats.last().unwrap().detach());
            let mut a = match &dyn_scale {
                _ if !through_dynamics => pi.rsample().detach(),
                None => pi.rsample(),
                Some(w) => scale_gradient(&pi.rsample(), w),
            };
            if let Some(prev) = actions.last().filter(|_| self.hold.is_active()) {
                a = self.hold.apply(&a, prev, None, t as u64);
            }
            let mask = Tensor::from_slice(&self.hold.chosen_mask(self.act_dim as usize, t as u64))
                .to_device(a.device());
            entropies.push(pi.entropy_dims());
            if reinforce {
                // The density of the sample as drawn: its gradient reaches the policy's
                // mean and spread only, not the sample (that is the dynamics' share).
                let lp = pi.log_prob_dims(&a.detach()) * &score_w_t * &mask;
                logps.push(lp.sum_dim_intlist(-1, false, Kind::Float));
            }
            chosen.push(mask);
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
        let feat = Tensor::stack(&feats, 0); // [H+1, N, F]
        let act = Tensor::stack(&actions, 0); // [H, N, A]
        let next = feat.narrow(0, 1, h);
        // DreamerV3's returns take their values from the critic itself (DreamerV2's from
        // the slow one): then one forward of the critic over every imagined state serves
        // both the returns (its value, with the states' gradient through the dynamics)
        // and, over the first H, the critic's own loss (its gradient to the critic's
        // weights). The actor's step comes first and changes no weight of the critic, so
        // the outputs are the same as a second forward would give.
        let critic_out = (self.cfg.target_every == 0).then(|| self.critic.forward(&feat));
        let (rew, cont, values) = {
            let _g = no_graph();
            let mut rew = reward(wm, &feat.narrow(0, 0, h), &act, &next); // [H, N]
            if self.cfg.steer_change_penalty > 0.0 {
                if let Some(rp) = replay {
                    let prev = rp.action.reshape([-1, self.act_dim]);
                    rew +=
                        steer_change_penalty(&act.detach(), &prev, self.cfg.steer_change_penalty);
                }
            }
            let cont = wm.cont_of(&next);
            // Values for the returns: the slow critic when it is a target network
            // (DreamerV2), the critic itself otherwise.
            let values = match &critic_out {
                Some(out) => self.value_of_out(out),
                None => self.value_with(&self.slow, &feat),
            };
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
        let ent = Tensor::stack(&entropies, 0);
        // [H, 1, A]: the entropies that count toward the bonus.
        let ent_chosen = &ent * Tensor::stack(&chosen, 0).unsqueeze(1);
        // REINFORCE's score, weighted per dimension in the log-probabilities, and the
        // advantage itself, whose gradient reaches the policy through the samples only,
        // scaled per dimension there.
        let actor_obj = match (reinforce, through_dynamics) {
            (true, true) => Tensor::stack(&logps, 0) * adv.detach() + &adv,
            (true, false) => Tensor::stack(&logps, 0) * adv.detach(),
            _ => adv.shallow_clone(),
        };
        // [H, N, A] -> the bonus [H, N]: each dimension's entropy at its weight.
        let floor_w = self.entropy_floor.weights();
        let bonus = if self.entropy_floor.is_active() {
            let w: Vec<f64> = floor_w.iter().map(|x| x + self.cfg.entropy).collect();
            let w = Tensor::from_slice(&w)
                .to_kind(Kind::Float)
                .to_device(ent.device());
            (&ent_chosen * w).sum_dim_intlist(-1, false, Kind::Float)
        } else {
            ent_chosen.sum_dim_intlist(-1, false, Kind::Float) * self.cfg.entropy
        };
        let mut actor_loss = -(&weight * (actor_obj + bonus)).mean(Kind::Float);
        let lookahead = if self.looks_ahead() {
            self.lookahead_loss(wm, start, reward, scale)
        } else {
            None
        };
        if let Some((loss, _)) = &lookahead {
            actor_loss += loss;
        }
        // The steps change the weights.
        drop(cast);
        // Through the dynamics the actor's loss runs through the critic's forward, which
        // must stay for the critic's own backward.
        let keep = through_dynamics && critic_out.is_some();
        let actor_norm = self.opt_actor.step(&actor_loss, keep);
        let feat_sg = feat.narrow(0, 0, h).detach();
        // One forward of the critic serves both targets: the returns and the slow critic.
        let out = match &critic_out {
            Some(out) => out.narrow(0, 0, h),
            None => self.critic.forward(&feat_sg),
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
            let (b, n) = (rp.reward.size()[0], rp.reward.size()[1]);
            // At the starts: the critic's outputs and the imagined returns.
            let mut outs = out.get(0).reshape([b, n, -1]);
            let mut boot = ret.get(0).detach().reshape([b, n]);
            let mut slows = slow_target.as_ref().map(|s| s.get(0).reshape([b, n]));
            let (mut reward, mut terminal, mut last) = (
                rp.reward.shallow_clone(),
                rp.terminal.shallow_clone(),
                rp.last.shallow_clone(),
            );
            if let Some(e) = &rp.earlier {
                // Before them: the critic's outputs and its own values.
                let e_out = self.critic.forward(&e.feat.detach());
                let before_after = |x: &Tensor, y: &Tensor| Tensor::cat(&[x, y], 1);
                boot = before_after(&self.value_of_out(&e_out).detach(), &boot);
                outs = before_after(&e_out, &outs);
                slows = slows.map(|s| {
                    let e_slow = tch::no_grad(|| self.value_with(&self.slow, &e.feat));
                    before_after(&e_slow, &s)
                });
                reward = before_after(&e.reward, &reward);
                terminal = before_after(&e.terminal, &terminal);
                last = before_after(&e.last, &last);
            }
            let t = reward.size()[1];
            let (rret, rw) = replay_lambda_returns(
                &reward,
                &boot,
                &terminal,
                &last,
                self.cfg.gamma,
                self.cfg.lambda,
            );
            // The critic's outputs at the replayed steps, the last of each sequence apart
            // (it has no successor to learn from).
            let out0 = outs.narrow(1, 0, t - 1);
            let mut l = self.critic_loss_of(&out0, &rret);
            if let Some(slow) = &slows {
                l += self.critic_loss_of(&out0, &slow.narrow(1, 0, t - 1)) * self.cfg.slow_reg;
            }
            critic_loss += (rw * l).mean(Kind::Float) * self.cfg.replay_value;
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
        if self.entropy_floor.is_active() {
            // The step uses this update's entropies; the weights reported are those the
            // update's loss used.
            let per_dim: Vec<f64> = (0..self.act_dim)
                .map(|d| scalar(&ent.select(-1, d)))
                .collect();
            self.entropy_floor.update(&per_dim);
            for (d, (h, w)) in per_dim.iter().zip(&floor_w).enumerate() {
                m.insert(format!("ac/entropy_dim{d}"), *h);
                m.insert(format!("ac/entropy_weight_dim{d}"), w + self.cfg.entropy);
            }
        }
        if let Some((loss, best)) = &lookahead {
            m.insert("ac/lookahead_loss".into(), scalar(loss));
            for (b, share) in best.iter().enumerate() {
                m.insert(format!("ac/lookahead_best{b}"), *share);
            }
        }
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
        prefers_the_rewarded_action(ActorGrad::Dynamics, 150, vec![], Paid::default());
    }

    #[test]
    fn reinforce_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        // Its rollout records no graph: the actor's gradient comes from the log-densities.
        prefers_the_rewarded_action(ActorGrad::Reinforce, 300, vec![], Paid::default());
    }

    #[test]
    fn binned_reinforce_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        // The greedy action must become the top value of the first dimension.
        let bins = vec![vec![-1.0, -0.5, 0.0, 0.5, 1.0], vec![-1.0, 0.0, 1.0]];
        prefers_the_rewarded_action(ActorGrad::Reinforce, 300, bins, Paid::default());
    }

    #[test]
    fn the_lookahead_learns_to_prefer_the_rewarded_action_without_the_score() {
        let _torch = crate::torch_serial();
        // The paid dimension's REINFORCE score is off under the lookahead: only the
        // held returns of its values teach it, held for 3 decisions.
        let bins = vec![vec![-1.0, 0.0, 1.0], vec![-1.0, 0.0, 0.5, 1.0]];
        let paid = Paid {
            dim: 1,
            lookahead_eta: 0.1,
            hold: vec![1, 3],
            ..Default::default()
        };
        prefers_the_rewarded_action(ActorGrad::Reinforce, 150, bins, paid);
    }

    #[test]
    fn binned_straight_through_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        let bins = vec![vec![-1.0, 0.0, 1.0], vec![-1.0, 1.0]];
        prefers_the_rewarded_action(ActorGrad::Dynamics, 150, bins, Paid::default());
    }

    #[test]
    fn the_mix_of_both_learns_to_prefer_the_rewarded_action() {
        let _torch = crate::torch_serial();
        prefers_the_rewarded_action(ActorGrad::Both, 150, vec![], Paid::default());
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
            let ones = |_: &WorldModel, before: &Tensor, _: &Tensor, _: &Tensor| {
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
    fn split_gradients_learn_each_dimension_their_own_way() {
        let _torch = crate::torch_serial();
        let bins = vec![vec![-1.0, 0.0, 1.0], vec![-1.0, 0.0, 1.0]];
        let dims = vec![ActorGrad::Reinforce, ActorGrad::Dynamics];
        // Acceleration through the dynamics: as fast as the dynamics alone.
        let paid = Paid {
            dims: dims.clone(),
            dim: 1,
            ..Default::default()
        };
        prefers_the_rewarded_action(ActorGrad::Reinforce, 150, bins.clone(), paid);
        // Steering by REINFORCE, which needs no gradient from the reward.
        let paid = Paid {
            dims,
            dim: 0,
            detach: true,
            ..Default::default()
        };
        prefers_the_rewarded_action(ActorGrad::Reinforce, 300, bins, paid);
    }

    #[test]
    fn the_continue_head_charges_the_end_penalty_at_its_chance_of_an_end() {
        let _torch = crate::torch_serial();
        let (_, _, wm) = tiny_setup(0);
        let feat = wm.initial(5).feat().randn_like();
        let v = |t: &Tensor| Vec::<f64>::try_from(t.to_kind(Kind::Double)).unwrap();
        let (head, cont) = (v(&wm.reward_of(&feat)), v(&wm.cont_of(&feat)));
        let charged = v(&task_head_reward(&wm, &feat, 50.0));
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
        assert_eq!(v(&task_head_reward(&wm, &feat, 0.0)), head);
    }

    #[test]
    fn gradient_weights_per_dimension() {
        let _torch = crate::torch_serial();
        let (model, _) = tiny_model();
        let optim = OptimConfig::default();
        let cfg = ActorCriticConfig {
            actor_grad: ActorGrad::Both,
            actor_grad_mix: 0.25,
            ..Default::default()
        };
        let ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
        assert_eq!(ac.gradient_weights(), (vec![0.25; 2], vec![0.75; 2]));
        let cfg = ActorCriticConfig {
            actor_grad_dims: vec![ActorGrad::Reinforce, ActorGrad::Both],
            ..cfg
        };
        let ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
        assert_eq!(ac.gradient_weights(), (vec![1.0, 0.25], vec![0.0, 0.75]));
        // The lookahead takes the place of its dimension's score, not of its dynamics.
        let cfg = ActorCriticConfig {
            action_bins: vec![vec![-1.0, 1.0], vec![-1.0, 1.0]],
            lookahead_eta: 0.1,
            ..cfg
        };
        let ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
        assert_eq!(ac.gradient_weights(), (vec![1.0, 0.0], vec![0.0, 0.75]));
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
                action: Tensor::zeros([b, t, 2], o),
                earlier: None,
            };
            let nothing =
                |_: &WorldModel, _: &Tensor, a: &Tensor, _: &Tensor| a.select(-1, 0).zeros_like();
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
                action: Tensor::zeros([b, n, 2], o),
                earlier,
            };
            let nothing =
                |_: &WorldModel, _: &Tensor, a: &Tensor, _: &Tensor| a.select(-1, 0).zeros_like();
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

    /// Which action dimension the test's reward pays for, whether the reward hides its
    /// gradient, and the per-dimension actor gradients (none: `actor_grad` for all).
    #[derive(Default)]
    struct Paid {
        dims: Vec<ActorGrad>,
        dim: i64,
        detach: bool,
        /// `actor_critic.lookahead_eta` on the paid dimension, and `action_hold`.
        lookahead_eta: f64,
        hold: Vec<u64>,
    }

    /// A reward that pays for one action dimension: the actor's mean there must move up.
    fn prefers_the_rewarded_action(
        actor_grad: ActorGrad,
        updates: u64,
        bins: Vec<Vec<f64>>,
        paid: Paid,
    ) {
        let (model, optim, wm) = fast_actor_setup();
        let binned = !bins.is_empty();
        let bins_len = bins.get(paid.dim as usize).map_or(0, Vec::len);
        let cfg = ActorCriticConfig {
            horizon: 5,
            actor_grad,
            actor_grad_dims: paid.dims.clone(),
            action_bins: bins,
            lookahead_eta: paid.lookahead_eta,
            lookahead_dim: paid.dim as usize,
            action_hold: paid.hold.clone(),
            ..Default::default()
        };
        let mut ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
        let start = wm.initial(64).detach();
        if binned {
            // Every action it takes is one of its values.
            let a = ac.policy(&start.feat()).rsample();
            assert!(a.equal(&ac.snap(&a)));
        }
        let pays = |_: &WorldModel, _: &Tensor, a: &Tensor, _: &Tensor| {
            let r = a.select(-1, paid.dim);
            if paid.detach {
                r.detach()
            } else {
                r
            }
        };
        // The first dimension's expected action: the normal's mean; for bins (whose greedy
        // action may start at the top already) the mean of 16 samples per state.
        let first_dim = |ac: &ActorCritic| {
            let pi = ac.policy(&start.feat());
            let a = if binned {
                Tensor::stack(&(0..16).map(|_| pi.rsample()).collect::<Vec<_>>(), 0)
            } else {
                pi.mode()
            };
            f64::try_from(a.select(-1, paid.dim).mean(Kind::Float)).unwrap()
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
        if paid.lookahead_eta > 0.0 {
            // By then the top value's held return is the best from nearly every start.
            let top = m[&format!("ac/lookahead_best{}", bins_len - 1)];
            assert!(top > 0.9, "{m:?}");
        }
        // The slow critic follows the critic.
        assert!(ac.updates == updates);
    }

    #[test]
    fn an_entropy_floor_keeps_the_paid_dimension_spread_while_its_best_value_stays_on_top() {
        let _torch = crate::torch_serial();
        // REINFORCE pays the second dimension's value: without a floor its entropy
        // collapses onto the top value; with a floor of 0.8 nats it stays near the floor
        // (its weight grown from the least), and the top value is still the most likely.
        let speed_entropy_after = |floor: Vec<f64>| {
            let (model, optim, wm) = fast_actor_setup();
            let cfg = ActorCriticConfig {
                horizon: 5,
                actor_grad: ActorGrad::Reinforce,
                action_bins: vec![vec![-0.35, 0.0, 0.35], vec![-1.0, 0.0, 0.5, 1.0]],
                entropy_floor: floor,
                entropy_floor_rate: 0.2,
                ..Default::default()
            };
            let mut ac = ActorCritic::new(&model, &cfg, &optim, 2, Device::Cpu);
            let start = wm.initial(64).detach();
            let pays = |_: &WorldModel, _: &Tensor, a: &Tensor, _: &Tensor| a.select(-1, 1);
            let mut m = BTreeMap::new();
            let mut late = Vec::new();
            for u in 0..600 {
                m = ac.train(&wm, &start, &pays);
                if u >= 400 {
                    late.push(m.get("ac/entropy_dim1").copied().unwrap_or(f64::NAN));
                }
            }
            let late_mean = late.iter().sum::<f64>() / late.len() as f64;
            let pi = ac.policy(&start.feat());
            let h = f64::try_from(pi.entropy_dims().select(-1, 1).mean(Kind::Float)).unwrap();
            let top = f64::try_from(pi.mode().select(-1, 1).mean(Kind::Float)).unwrap();
            (h, late_mean, top, m)
        };
        let (h, _, top, m) = speed_entropy_after(vec![]);
        assert!(
            h < 0.3 && top == 1.0,
            "no floor: entropy {h:.3}, greedy {top}"
        );
        assert!(!m.contains_key("ac/entropy_dim1"));
        // Over its last 200 updates the entropy averages the floor (0.79-0.81 over eight
        // seeds), though a single update's may swing about it.
        let (h, late, top, m) = speed_entropy_after(vec![0.0, 0.8]);
        assert!(
            (late - 0.8).abs() < 0.1 && h > 0.6 && top == 1.0,
            "floor 0.8: entropy {h:.3} (mean of the last 200 updates {late:.3}), greedy {top}"
        );
        let w = m["ac/entropy_weight_dim1"];
        assert!(w > 100.0 * crate::nn::entropy_floor::LEAST, "weight {w}");
        // The steer has no floor: its weight is the fixed one.
        assert_eq!(
            m["ac/entropy_weight_dim0"],
            ActorCriticConfig::default().entropy
        );
    }

    #[test]
    fn standing_steer_penalty_by_hand() {
        let _torch = crate::torch_serial();
        // Steers 0.35, -0.7, 0.35, 0 at speeds 0, 0.2, 3, 0: standing, standing, moving,
        // standing straight.
        let a =
            Tensor::from_slice(&[0.35f32, 1.0, -0.7, 0.0, 0.35, 1.0, 0.0, -1.0]).reshape([4, 2]);
        let v = Tensor::from_slice(&[0.0f32, 0.2, 3.0, 0.0]);
        let p = Vec::<f32>::try_from(standing_steer_penalty(&a, &v, 0.5)).unwrap();
        let want = [-0.175f32, -0.35, 0.0, 0.0];
        assert!(
            p.iter().zip(want).all(|(x, w)| (x - w).abs() < 1e-6),
            "{p:?}"
        );
    }

    #[test]
    fn steer_change_penalty_by_hand() {
        let _torch = crate::torch_serial();
        // H = 3, N = 1: steers 0.35, -0.35, -0.35 after 0.1; changes 0.25, 0.7, 0.
        let a = Tensor::from_slice(&[0.35f32, 0.5, -0.35, 0.5, -0.35, 0.0]).reshape([3, 1, 2]);
        let prev = Tensor::from_slice(&[0.1f32, 0.5]).reshape([1, 2]);
        let p = Vec::<f32>::try_from(steer_change_penalty(&a, &prev, 2.0).flatten(0, -1)).unwrap();
        let want = [-0.5f32, -1.4, 0.0];
        assert!(
            p.iter().zip(want).all(|(x, w)| (x - w).abs() < 1e-6),
            "{p:?}"
        );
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
            let reward = |_: &WorldModel, _: &Tensor, a: &Tensor, _: &Tensor| {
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
            let seen = |_: &WorldModel, _: &Tensor, a: &Tensor, _: &Tensor| {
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
            cont_weight: None,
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
