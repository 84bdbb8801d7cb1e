//! Latent disagreement (Plan2Explore, InDRiVE's intrinsic reward): K forward models on
//! stop-gradient (h_t, z_t, a_t) predict z_{t+1}; the reward of an imagined step is the
//! variance of their predictions across members, averaged over dimensions (`update.rs`
//! puts it in units of its mean and scales it). It is computed without building gradients.

use tch::nn;
use tch::{Device, Kind, Tensor};

use crate::config::{DisagreementConfig, ModelConfig};
use crate::nn::features::Features;
use crate::nn::layers::Mlp;
use crate::nn::optim::Adam;
use crate::world_model::named_params;

pub struct Disagreement {
    pub vs: nn::VarStore,
    members: Vec<Mlp>,
    /// Where the inputs' one-hot z lies: (first column, width, classes per group).
    z_block: (i64, i64, i64),
    pub opt: Adam,
    pub cfg: DisagreementConfig,
}

impl Disagreement {
    /// `input`: size of (h, z, a); `output`: size of z. Member k is initialised from seed
    /// `seed + k`, so the members start apart.
    pub fn new(
        model: &ModelConfig,
        cfg: &DisagreementConfig,
        input: i64,
        output: i64,
        seed: i64,
        device: Device,
    ) -> Self {
        let vs = nn::VarStore::new(device);
        let members = (0..cfg.members)
            .map(|k| {
                tch::manual_seed(seed.wrapping_add(k as i64));
                Mlp::new(
                    vs.root() / format!("m{k}"),
                    input,
                    model.units,
                    model.layers.max(1),
                    Some(output),
                    model.norm,
                    model.act,
                    false,
                )
            })
            .collect();
        let opt = Adam::new(named_params(&vs), cfg.lr, cfg.eps, cfg.clip);
        Disagreement {
            vs,
            members,
            z_block: (model.deter, model.stoch * model.classes, model.classes),
            opt,
            cfg: *cfg,
        }
    }

    /// Training pairs from posterior states of a [B, T] batch (flattened in `starts`) and
    /// its stored actions [B, T, A]: inputs (h_t, z_t, a_t) and targets z_{t+1}, for
    /// t < T - 1. The action stored with step t + 1 is the one taken at t.
    pub fn transitions(
        starts: &crate::world_model::State,
        actions: &Tensor,
        b: i64,
        t: i64,
    ) -> (Tensor, Tensor) {
        let h = starts.h.reshape([b, t, -1]);
        let z = starts.z.reshape([b, t, -1]);
        let inputs = Tensor::cat(
            &[
                h.narrow(1, 0, t - 1),
                z.narrow(1, 0, t - 1),
                actions.narrow(1, 1, t - 1),
            ],
            -1,
        );
        let targets = z.narrow(1, 1, t - 1);
        (
            inputs.reshape([b * (t - 1), -1]),
            targets.reshape([b * (t - 1), -1]),
        )
    }

    /// Every member's prediction [K, ..., O], as one stacked computation.
    fn predict_all(&self, x: &Features) -> Tensor {
        Mlp::forward_stacked_features(&self.members, x)
    }

    /// Inputs (h, z, a) [..., I] of a world model's states, whose z the members' first
    /// layers gather over.
    pub fn model_inputs(&self, x: &Tensor) -> Features {
        let (at, width, classes) = self.z_block;
        Features::one_hot(x.detach(), at, width, classes)
    }

    /// One update on inputs [N, I] toward targets [N, O] (both detached here): the mean
    /// squared error of each member, summed over members. Returns the loss.
    pub fn train(&mut self, inputs: &Tensor, targets: &Tensor) -> f64 {
        self.train_on(&Features::dense(inputs.detach()), targets)
    }

    /// `train` on inputs from `model_inputs`.
    pub fn train_on(&mut self, inputs: &Features, targets: &Tensor) -> f64 {
        let (x, y) = (inputs.detach(), targets.detach());
        let pred = self.predict_all(&x);
        let loss = (pred - y.unsqueeze(0))
            .square()
            .mean_dim(&[1i64, 2][..], false, Kind::Float)
            .sum(Kind::Float);
        self.opt.step(&loss, false);
        f64::try_from(loss.detach()).unwrap_or(f64::NAN)
    }

    /// Intrinsic reward of inputs [..., I]: variance (or std) across members averaged over
    /// output dimensions. No gradients are built.
    pub fn reward(&self, inputs: &Tensor) -> Tensor {
        self.reward_on(&Features::dense(inputs.detach()))
    }

    /// `reward` of inputs from `model_inputs`, or of imagined features with the action
    /// appended (`Features::with_tail`).
    pub fn reward_on(&self, inputs: &Features) -> Tensor {
        let _g = tch::no_grad_guard();
        let pred = self.predict_all(&inputs.detach());
        // The population variance written out: libtorch's var over the leading dimension of
        // [K, H, N, Z] takes 9x as long (1.47 s against 0.16 s at the small size).
        let mean = pred.mean_dim(&[0i64][..], true, Kind::Float);
        let var = (&pred - mean)
            .square()
            .mean_dim(&[0i64][..], false, Kind::Float);
        let spread = if self.cfg.use_std { var.sqrt() } else { var };
        spread.mean_dim(&[-1i64][..], false, Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disagreement_falls_where_trained_and_stays_high_elsewhere() {
        let _torch = crate::torch_serial();
        tch::manual_seed(0);
        let model = ModelConfig {
            units: 64,
            layers: 2,
            ..Default::default()
        };
        let cfg = DisagreementConfig {
            members: 5,
            lr: 3e-3,
            ..Default::default()
        };
        let mut ens = Disagreement::new(&model, &cfg, 6, 4, 100, Device::Cpu);
        let o = (Kind::Float, Device::Cpu);
        // Seen states use the first three dimensions, novel ones the last three (a shift
        // alone would not do: the members' LayerNorm removes it).
        let zeros = Tensor::zeros([256, 3], o);
        let seen = Tensor::cat(&[Tensor::randn([256, 3], o), zeros.shallow_clone()], 1);
        let unseen = Tensor::cat(&[zeros, Tensor::randn([256, 3], o)], 1);
        // A fixed function to learn.
        let w = Tensor::randn([6, 4], o);
        let target = seen.matmul(&w).tanh();
        let before = f64::try_from(ens.reward(&seen).mean(Kind::Float)).unwrap();
        for _ in 0..400 {
            ens.train(&seen, &target);
        }
        let after_seen = f64::try_from(ens.reward(&seen).mean(Kind::Float)).unwrap();
        let after_unseen = f64::try_from(ens.reward(&unseen).mean(Kind::Float)).unwrap();
        assert!(
            after_seen < 0.2 * before,
            "trained data: {before:.4} -> {after_seen:.5}"
        );
        assert!(
            after_unseen > 10.0 * after_seen,
            "unseen {after_unseen:.5} vs seen {after_seen:.5}"
        );
        // The reward carries no graph.
        assert!(!ens.reward(&seen).requires_grad());
    }

    #[test]
    fn variance_by_hand() {
        let _torch = crate::torch_serial();
        // Two members predicting 0 and 2 everywhere: variance (population) 1.
        let model = ModelConfig {
            units: 4,
            layers: 1,
            ..Default::default()
        };
        let cfg = DisagreementConfig {
            members: 2,
            ..Default::default()
        };
        let ens = Disagreement::new(&model, &cfg, 2, 3, 0, Device::Cpu);
        tch::no_grad(|| {
            for (name, mut v) in ens.vs.variables() {
                let _ = v.zero_();
                if name.starts_with("m1") && name.ends_with("out.bias") {
                    let _ = v.fill_(2.0);
                }
            }
        });
        let r = ens.reward(&Tensor::ones([5, 2], (Kind::Float, Device::Cpu)));
        let v = Vec::<f32>::try_from(r).unwrap();
        assert!(v.iter().all(|&x| (x - 1.0).abs() < 1e-6), "{v:?}");
    }
}
