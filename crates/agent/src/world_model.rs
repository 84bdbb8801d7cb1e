//! The world model: encoder, RSSM (GRU with LayerNorm, learned initial state, prior and
//! posterior over grouped one-hot categoricals), decoders, reward and continue heads, and
//! its loss (DreamerV3 section 1 of the design note).

use std::collections::BTreeMap;

use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::config::{ModelConfig, OptimConfig};
use crate::nn::dist::{bernoulli_loss, kl_losses, symexp, symlog, OneHot, TwoHot};
use crate::nn::features::Features;
use crate::nn::layers::{bt_apply, CastOnce, ConvDecoder, ConvEncoder, Dense, Mlp, NormGru};
use crate::nn::optim::Adam;

/// The recurrent state: deterministic h [N, deter] and stochastic z [N, stoch * classes].
#[derive(Debug)]
pub struct State {
    pub h: Tensor,
    pub z: Tensor,
}

impl State {
    pub fn feat(&self) -> Tensor {
        Tensor::cat(&[&self.h, &self.z], -1)
    }
    /// The states of the last `n` steps of each of `b` sequences of `t` steps, the states
    /// laid out sequence by sequence as the posterior's are ([b * t, ...] -> [b * n, ...]).
    pub fn last_steps(&self, b: i64, t: i64, n: i64) -> State {
        self.steps(b, t, t - n, n)
    }
    /// The states of steps `from..from + n` of each of `b` sequences of `t` steps, laid
    /// out as in `last_steps`.
    pub fn steps(&self, b: i64, t: i64, from: i64, n: i64) -> State {
        let cut = |x: &Tensor| {
            let rest: Vec<i64> = x.size()[1..].to_vec();
            x.reshape([b, t, -1])
                .narrow(1, from, n)
                .reshape([&[b * n][..], &rest[..]].concat())
        };
        State {
            h: cut(&self.h),
            z: cut(&self.z),
        }
    }
    pub fn detach(&self) -> State {
        State {
            h: self.h.detach(),
            z: self.z.detach(),
        }
    }
    pub fn copy(&self) -> State {
        State {
            h: self.h.shallow_clone(),
            z: self.z.shallow_clone(),
        }
    }
}

/// A batch of sequences on the model's device: image [B, T, C, S, S] in {0, 1}, vector
/// [B, T, V], action [B, T, A] (the action that led to each step), reward and cont
/// (1 - terminal) [B, T], first [B, T] (1 where a new episode starts).
#[derive(Debug)]
pub struct Batch {
    pub image: Tensor,
    pub vector: Tensor,
    pub action: Tensor,
    pub reward: Tensor,
    pub cont: Tensor,
    pub first: Tensor,
}

/// What the observation looks like to the model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shapes {
    pub image_channels: i64,
    pub image_size: i64,
    pub vector: i64,
    pub action: i64,
}

pub struct WorldModel {
    pub vs: nn::VarStore,
    pub cfg: ModelConfig,
    pub shapes: Shapes,
    enc: ConvEncoder,
    vec_enc: Mlp,
    img_in: Dense,
    gru: NormGru,
    prior: Mlp,
    post: Mlp,
    dec: ConvDecoder,
    vec_dec: Mlp,
    reward: Mlp,
    cont: Mlp,
    h0: Tensor,
    pub twohot: TwoHot,
    pub opt: Adam,
}

impl WorldModel {
    pub fn new(cfg: &ModelConfig, optim: &OptimConfig, shapes: Shapes, device: Device) -> Self {
        // Every network of this agent (actor-critic and ensemble included) is built and
        // run on this thread after its world model: its precision holds for them all.
        crate::nn::layers::set_compute(cfg.precision.compute(device));
        let vs = nn::VarStore::new(device);
        let p = vs.root();
        let (n, a) = (cfg.norm, cfg.act);
        let zdim = cfg.stoch * cfg.classes;
        let feat = cfg.deter + zdim;
        let enc = ConvEncoder::new(
            &p / "enc",
            shapes.image_channels,
            shapes.image_size,
            cfg.cnn_depth,
            n,
            a,
        );
        let vec_enc = Mlp::new(
            &p / "vec_enc",
            shapes.vector,
            cfg.units,
            cfg.layers.max(1),
            None,
            n,
            a,
            false,
        );
        let embed = enc.out_dim + cfg.units;
        let img_in = Dense::new(&p / "img_in", zdim + shapes.action, cfg.units, n, a);
        let gru = NormGru::new(&p / "gru", cfg.units, cfg.deter, true);
        let prior = Mlp::new(
            &p / "prior",
            cfg.deter,
            cfg.units,
            1,
            Some(zdim),
            n,
            a,
            false,
        );
        let post = Mlp::new(
            &p / "post",
            cfg.deter + embed,
            cfg.units,
            1,
            Some(zdim),
            n,
            a,
            false,
        );
        let dec = ConvDecoder::new(
            &p / "dec",
            feat,
            shapes.image_channels,
            shapes.image_size,
            cfg.cnn_depth,
            n,
            a,
        );
        let vec_dec = Mlp::new(
            &p / "vec_dec",
            feat,
            cfg.units,
            cfg.layers,
            Some(shapes.vector),
            n,
            a,
            false,
        );
        let out = if cfg.twohot { cfg.bins } else { 1 };
        let reward = Mlp::new(
            &p / "reward",
            feat,
            cfg.units,
            cfg.layers,
            Some(out),
            n,
            a,
            cfg.twohot,
        );
        let cont = Mlp::new(
            &p / "cont",
            feat,
            cfg.units,
            cfg.layers,
            Some(1),
            n,
            a,
            false,
        );
        let h0 = p.zeros("h0", &[cfg.deter]);
        let twohot = TwoHot::new(cfg.bins, -20.0, 20.0, device);
        let params = named_params(&vs);
        let opt = Adam::new(params, optim.model_lr, optim.model_eps, optim.model_clip);
        WorldModel {
            vs,
            cfg: cfg.clone(),
            shapes,
            enc,
            vec_enc,
            img_in,
            gru,
            prior,
            post,
            dec,
            vec_dec,
            reward,
            cont,
            h0,
            twohot,
            opt,
        }
    }

    fn groups(&self, logits: &Tensor) -> Tensor {
        let mut s = logits.size();
        s.pop();
        s.extend([self.cfg.stoch, self.cfg.classes]);
        logits.reshape(s.as_slice())
    }

    fn flat_z(&self, z: &Tensor) -> Tensor {
        let mut s = z.size();
        s.truncate(s.len() - 2);
        s.push(self.cfg.stoch * self.cfg.classes);
        z.reshape(s.as_slice())
    }

    /// The learned initial state of `n` sequences.
    pub fn initial(&self, n: i64) -> State {
        let h = self
            .h0
            .tanh()
            .unsqueeze(0)
            .expand([n, self.cfg.deter], false);
        let logits = self.groups(&self.prior.forward(&h));
        let z = self.flat_z(&OneHot::new(&logits, self.cfg.unimix).mode());
        State { h, z }
    }

    /// One step of the dynamics from `s` with `action` [N, A]: the prior state and logits.
    pub fn img_step(&self, s: &State, action: &Tensor) -> (State, Tensor) {
        let h = self.recur(s, action);
        let logits = self.prior_logits(&h);
        let z = self.flat_z(&OneHot::new(&logits, self.cfg.unimix).sample());
        (State { h, z }, logits)
    }

    /// The recurrent half of a step: the next deterministic state from `s` and `action`.
    fn recur(&self, s: &State, action: &Tensor) -> Tensor {
        self.recur_bounded(s, &bounded(action))
    }

    /// `recur` with the action already through `bounded`.
    fn recur_bounded(&self, s: &State, action: &Tensor) -> Tensor {
        let z = self.cfg.stoch * self.cfg.classes;
        let input = Features::one_hot(Tensor::cat(&[&s.z, action], -1), 0, z, self.cfg.classes);
        let x = self.img_in.forward_features(&input);
        self.gru.forward(&x, &s.h)
    }

    /// Features [..., F] (a state's `feat`, stacked or cut) as the heads take them: with
    /// their one-hot part known, so that where no gradient must reach them a head gathers
    /// over it (`nn::features`).
    pub fn features(&self, feat: &Tensor) -> Features {
        let z = self.cfg.stoch * self.cfg.classes;
        Features::one_hot(feat.shallow_clone(), self.cfg.deter, z, self.cfg.classes)
    }

    /// The prior's logits [..., G, C] from deterministic states [..., D].
    fn prior_logits(&self, h: &Tensor) -> Tensor {
        self.groups(&self.prior.forward(h))
    }

    /// The posterior step: reset where `first`, predict, correct with the embedding.
    /// Returns (posterior state, posterior logits); acting needs no prior.
    pub fn obs_step(
        &self,
        s: &State,
        action: &Tensor,
        embed: &Tensor,
        first: &Tensor,
    ) -> (State, Tensor) {
        let init = self.initial(first.size()[0]);
        let embed = self.project_embed(embed);
        let m = first.unsqueeze(-1);
        let keep = 1.0 - &m;
        let restart = State {
            h: &init.h * &m,
            z: &init.z * &m,
        };
        self.obs_step_with(s, &bounded(&(action * &keep)), &embed, &keep, &restart)
    }

    /// The embedding's share of the posterior's first product ([..., E] -> [..., units]).
    fn project_embed(&self, embed: &Tensor) -> Tensor {
        self.post.project_tail(embed, self.cfg.deter)
    }

    /// `obs_step` with what does not depend on the recurrent state computed beforehand,
    /// as a sequence computes it once for all its steps: the action masked where an
    /// episode begins and through `bounded`; `keep` [N, 1], 0 where an episode begins;
    /// `restart`, the initial state where one begins and 0 elsewhere; the embedding through
    /// its share of the posterior's first product (`project_embed`), one product over all
    /// steps instead of a small one per step. Returns the posterior state and logits; the
    /// prior's logits depend on the deterministic state alone and nothing of the next step
    /// needs them, so a sequence computes them for all its steps at once (and draws no
    /// prior sample, which the posterior step would discard).
    fn obs_step_with(
        &self,
        s: &State,
        action: &Tensor,
        embed_projected: &Tensor,
        keep: &Tensor,
        restart: &State,
    ) -> (State, Tensor) {
        let s = State {
            h: &s.h * keep + &restart.h,
            z: &s.z * keep + &restart.z,
        };
        let h = self.recur_bounded(&s, action);
        let post_logits = self.groups(&self.post.forward_split(&h, embed_projected));
        let z = self.flat_z(&OneHot::new(&post_logits, self.cfg.unimix).sample());
        (State { h, z }, post_logits)
    }

    /// Embeddings of observations [B, T, ...] -> [B, T, E].
    pub fn encode(&self, image: &Tensor, vector: &Tensor) -> Tensor {
        let e_img = bt_apply(&(image - 0.5), |x| self.enc.forward(x));
        let v = if self.cfg.symlog {
            symlog(vector)
        } else {
            vector.shallow_clone()
        };
        let e_vec = self.vec_enc.forward(&v);
        Tensor::cat(&[e_img, e_vec], -1)
    }

    /// Runs the posterior over sequences: states h [B, T, D], z [B, T, Z], posterior and
    /// prior logits [B, T, G, C], and the last state.
    pub fn observe(
        &self,
        embed: &Tensor,
        action: &Tensor,
        first: &Tensor,
        start: Option<State>,
    ) -> (Tensor, Tensor, Tensor, Tensor, State) {
        let (b, t) = (embed.size()[0], embed.size()[1]);
        let init = self.initial(b);
        let mut s = start.unwrap_or_else(|| init.copy());
        // What does not depend on the recurrent state, for all steps at once.
        let embed = self.project_embed(embed);
        let m = first.unsqueeze(-1);
        let keep = 1.0 - &m;
        let action = bounded(&(action * &keep));
        let restart = State {
            h: init.h.unsqueeze(1) * &m,
            z: init.z.unsqueeze(1) * &m,
        };
        let (mut hs, mut zs, mut posts) = (vec![], vec![], vec![]);
        for k in 0..t {
            let (ns, post) = self.obs_step_with(
                &s,
                &action.select(1, k),
                &embed.select(1, k),
                &keep.select(1, k),
                &State {
                    h: restart.h.select(1, k),
                    z: restart.z.select(1, k),
                },
            );
            hs.push(ns.h.shallow_clone());
            zs.push(ns.z.shallow_clone());
            posts.push(post);
            s = ns;
        }
        let h = Tensor::stack(&hs, 1);
        let prior = self.prior_logits(&h);
        (h, Tensor::stack(&zs, 1), Tensor::stack(&posts, 1), prior, s)
    }

    /// Predicted reward of features [..., F].
    pub fn reward_of(&self, feat: &Tensor) -> Tensor {
        self.reward_of_features(&Features::dense(feat.shallow_clone()))
    }

    /// `reward_of` of features from `features`.
    pub fn reward_of_features(&self, feat: &Features) -> Tensor {
        let out = self.reward.forward_features(feat);
        if self.cfg.twohot {
            self.twohot.mean(&out)
        } else {
            out.squeeze_dim(-1)
        }
    }

    /// Predicted probability that the episode continues after features [..., F].
    pub fn cont_of(&self, feat: &Tensor) -> Tensor {
        self.cont_of_features(&Features::dense(feat.shallow_clone()))
    }

    /// `cont_of` of features from `features`.
    pub fn cont_of_features(&self, feat: &Features) -> Tensor {
        self.cont.forward_features(feat).squeeze_dim(-1).sigmoid()
    }

    /// Decoded vector observation [..., V] (speed, last steer, throttle, brake) of
    /// features [..., F], in the observation's own units.
    pub fn decode_vector(&self, feat: &Tensor) -> Tensor {
        let out = self.vec_dec.forward(feat);
        if self.cfg.symlog {
            symexp(&out)
        } else {
            out
        }
    }

    /// Decoded image [N, C, S, S] (in [0, 1] space) of features [N, F].
    pub fn decode_image(&self, feat: &Tensor) -> Tensor {
        self.dec.forward(feat) + 0.5
    }

    /// The reward head's loss on features [B, T, F] against rewards [B, T].
    fn reward_loss(&self, feat: &Features, reward: &Tensor) -> Tensor {
        let out = self.reward.forward_features(feat);
        if self.cfg.twohot {
            self.twohot.loss(&out, reward).mean(Kind::Float)
        } else {
            (out.squeeze_dim(-1) - reward).square().mean(Kind::Float) * 0.5
        }
    }

    /// The reward head's trainable variables, by name (what adaptation with a frozen world
    /// model optimises).
    pub fn reward_params(&self) -> Vec<(String, Tensor)> {
        named_params(&self.vs)
            .into_iter()
            .filter(|(n, _)| n.starts_with("reward."))
            .collect()
    }

    /// Adaptation with the world model frozen: posterior states without gradients, and one
    /// step of `opt` (over `reward_params`) on the reward head's loss alone.
    pub fn train_reward_head(
        &self,
        batch: &Batch,
        opt: &mut Adam,
    ) -> (BTreeMap<String, f64>, State) {
        let (h, z) = tch::no_grad(|| {
            let embed = self.encode(&batch.image, &batch.vector);
            let (h, z, _, _, _) = self.observe(&embed, &batch.action, &batch.first, None);
            (h, z)
        });
        let feat = self.features(&Tensor::cat(&[&h, &z], -1));
        let loss = self.reward_loss(&feat, &batch.reward);
        let grad_norm = opt.step(&loss, false);
        let (b, t) = (feat.size()[0], feat.size()[1]);
        let mut m = BTreeMap::new();
        m.insert(
            "wm/reward".into(),
            f64::try_from(loss.detach()).unwrap_or(f64::NAN),
        );
        m.insert("wm/reward_grad_norm".into(), grad_norm);
        let starts = State {
            h: h.reshape([b * t, -1]),
            z: z.reshape([b * t, -1]),
        };
        (m, starts)
    }

    /// One update of the world model on `batch`. Returns metrics and the posterior states
    /// (detached, flattened to B * T) to start imagination from.
    pub fn train_step(&mut self, batch: &Batch) -> (BTreeMap<String, f64>, State) {
        let cast = CastOnce::open();
        let embed = self.encode(&batch.image, &batch.vector);
        let (h, z, post, prior, _) = self.observe(&embed, &batch.action, &batch.first, None);
        let feat = Tensor::cat(&[&h, &z], -1);
        let (b, t) = (feat.size()[0], feat.size()[1]);
        let flat = feat.reshape([b * t, -1]);
        let s = &self.shapes;
        let img_pred = self.decode_image(&flat);
        let img_target = batch
            .image
            .reshape([b * t, s.image_channels, s.image_size, s.image_size]);
        let img_loss = (img_pred - img_target)
            .square()
            .sum_dim_intlist([1, 2, 3].as_slice(), false, Kind::Float)
            .mean(Kind::Float);
        let vec_target = if self.cfg.symlog {
            symlog(&batch.vector)
        } else {
            batch.vector.shallow_clone()
        };
        let vec_loss = (self.vec_dec.forward(&feat) - vec_target)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float);
        let rew_loss = self.reward_loss(&Features::dense(feat.shallow_clone()), &batch.reward);
        let cont_loss = bernoulli_loss(&self.cont.forward(&feat).squeeze_dim(-1), &batch.cont);
        let cont_loss = cont_loss.mean(Kind::Float);
        let (dyn_loss, rep_loss) = kl_losses(&post, &prior, self.cfg.unimix, self.cfg.free_nats);
        let loss = &img_loss
            + &vec_loss * self.cfg.vector_scale
            + &rew_loss * self.cfg.reward_scale
            + &cont_loss * self.cfg.cont_scale
            + &dyn_loss * self.cfg.dyn_scale
            + &rep_loss * self.cfg.rep_scale;
        drop(cast); // the step changes the weights
        let grad_norm = self.opt.step(&loss, false);
        let mut m = BTreeMap::new();
        for (k, v) in [
            ("wm/loss", &loss),
            ("wm/image", &img_loss),
            ("wm/vector", &vec_loss),
            ("wm/reward", &rew_loss),
            ("wm/cont", &cont_loss),
            ("wm/kl_dyn", &dyn_loss),
            ("wm/kl_rep", &rep_loss),
        ] {
            m.insert(k.to_string(), f64::try_from(v.detach()).unwrap_or(f64::NAN));
        }
        m.insert("wm/grad_norm".into(), grad_norm);
        let starts = State {
            h: h.reshape([b * t, -1]).detach(),
            z: z.reshape([b * t, -1]).detach(),
        };
        (m, starts)
    }
}

/// Actions divided by max(1, |a|): bounded inputs to the dynamics whatever the policy
/// emits.
fn bounded(action: &Tensor) -> Tensor {
    action / action.abs().clamp_min(1.0).detach()
}

/// Trainable variables of a store, sorted by name (a fixed order for optimiser state).
pub fn named_params(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(_, t)| t.requires_grad())
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn last_steps_keeps_the_end_of_every_sequence() {
        let _torch = crate::torch_serial();
        // 2 sequences of 3 steps, row r holding r: the last 2 steps are rows 1, 2, 4, 5.
        let h = Tensor::arange(6, (Kind::Float, Device::Cpu)).reshape([6, 1]);
        let z = (Tensor::arange(12, (Kind::Float, Device::Cpu)) / 2.0).reshape([6, 2]);
        let all = State { h, z };
        let s = all.last_steps(2, 3, 2);
        assert_eq!(
            Vec::<f32>::try_from(s.h.flatten(0, -1)).unwrap(),
            [1., 2., 4., 5.]
        );
        // The first step of each: rows 0 and 3.
        let first = all.steps(2, 3, 0, 1);
        assert_eq!(
            Vec::<f32>::try_from(first.h.flatten(0, -1)).unwrap(),
            [0., 3.]
        );
        assert_eq!(s.z.size(), [4, 2]);
        assert_eq!(
            Vec::<f32>::try_from(s.z.select(1, 0)).unwrap(),
            [1., 2., 4., 5.]
        );
    }

    fn tiny() -> (ModelConfig, Shapes) {
        let cfg = ModelConfig {
            deter: 32,
            stoch: 4,
            classes: 4,
            units: 32,
            layers: 1,
            cnn_depth: 4,
            ..Default::default()
        };
        (
            cfg,
            Shapes {
                image_channels: 3,
                image_size: 16,
                vector: 2,
                action: 2,
            },
        )
    }

    fn batch(b: i64, t: i64, s: &Shapes) -> Batch {
        let o = (Kind::Float, Device::Cpu);
        Batch {
            image: Tensor::rand([b, t, s.image_channels, s.image_size, s.image_size], o).round(),
            vector: Tensor::randn([b, t, s.vector], o),
            action: Tensor::rand([b, t, s.action], o) * 2.0 - 1.0,
            reward: Tensor::randn([b, t], o),
            cont: Tensor::ones([b, t], o),
            first: Tensor::zeros([b, t], o),
        }
    }

    #[test]
    fn shapes_through_the_model() {
        let _torch = crate::torch_serial();
        tch::manual_seed(0);
        let (cfg, s) = tiny();
        let wm = WorldModel::new(&cfg, &OptimConfig::default(), s, Device::Cpu);
        let bt = batch(3, 5, &s);
        let e = wm.encode(&bt.image, &bt.vector);
        assert_eq!(e.size()[..2], [3, 5]);
        let (h, z, post, prior, last) = wm.observe(&e, &bt.action, &bt.first, None);
        assert_eq!(h.size(), vec![3, 5, 32]);
        assert_eq!(z.size(), vec![3, 5, 16]);
        assert_eq!(post.size(), vec![3, 5, 4, 4]);
        assert_eq!(prior.size(), post.size());
        assert_eq!(last.h.size(), vec![3, 32]);
        // z is one-hot per group.
        let sums = z
            .reshape([3, 5, 4, 4])
            .sum_dim_intlist(-1, false, Kind::Float);
        assert!(f64::try_from((sums - 1.0).abs().max()).unwrap() < 1e-5);
    }

    #[test]
    fn first_flags_reset_to_the_initial_state() {
        let _torch = crate::torch_serial();
        tch::manual_seed(1);
        let (cfg, s) = tiny();
        let wm = WorldModel::new(&cfg, &OptimConfig::default(), s, Device::Cpu);
        let o = (Kind::Float, Device::Cpu);
        let state = State {
            h: Tensor::ones([2, 32], o),
            z: Tensor::zeros([2, 16], o),
        };
        let e = Tensor::randn([2, wm.enc.out_dim + cfg.units], o);
        let a = Tensor::ones([2, 2], o);
        let first = Tensor::from_slice(&[1.0f32, 0.0]);
        let (_, post_reset) = wm.obs_step(&state, &a, &e, &first);
        // The reset row equals a step from the initial state with a zero action.
        let init = wm.initial(2);
        let (_, post_init) =
            wm.obs_step(&init, &Tensor::zeros([2, 2], o), &e, &Tensor::zeros([2], o));
        let d0 = f64::try_from((post_reset.get(0) - post_init.get(0)).abs().max()).unwrap();
        let d1 = f64::try_from((post_reset.get(1) - post_init.get(1)).abs().max()).unwrap();
        assert!(d0 < 1e-5, "reset row differs by {d0}");
        assert!(d1 > 1e-4, "the other row was not reset");
    }

    #[test]
    fn the_loss_weighs_the_vector_reward_and_continue_heads_by_their_scales() {
        let _torch = crate::torch_serial();
        tch::manual_seed(3);
        let (base, s) = tiny();
        let cfg = ModelConfig {
            reward_scale: 2.0,
            cont_scale: 3.0,
            vector_scale: 5.0,
            ..base
        };
        let mut wm = WorldModel::new(&cfg, &OptimConfig::default(), s, Device::Cpu);
        let mut bt = batch(2, 6, &s);
        // Some ends, so that the continue head's loss is not near 0.
        bt.cont = Tensor::rand([2, 6], (Kind::Float, Device::Cpu)).round();
        let (m, _) = wm.train_step(&bt);
        let parts = m["wm/image"]
            + 5.0 * m["wm/vector"]
            + 2.0 * m["wm/reward"]
            + 3.0 * m["wm/cont"]
            + cfg.dyn_scale * m["wm/kl_dyn"]
            + cfg.rep_scale * m["wm/kl_rep"];
        assert!(
            m["wm/reward"] > 0.1 && m["wm/cont"] > 0.1 && m["wm/vector"] > 0.1,
            "{m:?}"
        );
        assert!(
            (m["wm/loss"] - parts).abs() < 1e-3 * parts.abs(),
            "total {} against the weighted parts {parts}",
            m["wm/loss"]
        );
    }

    #[test]
    fn training_lowers_the_loss_on_a_fixed_batch() {
        let _torch = crate::torch_serial();
        tch::manual_seed(2);
        let (cfg, s) = tiny();
        let optim = OptimConfig {
            model_lr: 1e-3,
            ..Default::default()
        };
        let mut wm = WorldModel::new(&cfg, &optim, s, Device::Cpu);
        let bt = batch(4, 8, &s);
        let (first, _) = wm.train_step(&bt);
        let mut last = first.clone();
        for _ in 0..60 {
            last = wm.train_step(&bt).0;
        }
        assert!(
            last["wm/loss"] < 0.7 * first["wm/loss"],
            "{} -> {}",
            first["wm/loss"],
            last["wm/loss"]
        );
        assert!(last["wm/image"] < first["wm/image"]);
    }
}
