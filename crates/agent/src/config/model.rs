//! `[model]`: the world model's sizes, loss weights and precision.

use serde::{Deserialize, Serialize};

use crate::nn::layers::Act;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    pub deter: i64,
    /// Groups of the stochastic state, and classes per group.
    pub stoch: i64,
    pub classes: i64,
    /// Width and depth of the MLPs.
    pub units: i64,
    pub layers: usize,
    pub cnn_depth: i64,
    pub norm: bool,
    pub act: Act,
    pub unimix: f64,
    pub free_nats: f64,
    pub dyn_scale: f64,
    pub rep_scale: f64,
    /// Weights of the reward and continue heads' losses in the world model's loss
    /// (DreamerV3's `loss_scales.rew` and `.con`, both 1). The image's loss is summed over
    /// its pixels, so beside it these two are small, and the episode's rare ends (a
    /// collision, leaving the road) shape the shared state little; a weight above 1 gives
    /// them more of its gradient. Each head's own weights are trained by Adam, which does
    /// not see a constant weight, so what changes is the shared state.
    pub reward_scale: f64,
    pub cont_scale: f64,
    /// Weight of the vector decoder's loss (DreamerV3: 1, one loss per observation key).
    /// The vector holds the driving state (the gap to the car ahead, the closing speed)
    /// in 9 numbers whose loss is about 0.2 beside an image loss of about 120 (session
    /// 28): the shared state then follows the image, and the probe's model imagined the
    /// least gap to the car ahead within 2 m alike at every speed target where the
    /// physics put 4 m between braking and the top speed.
    pub vector_scale: f64,
    /// The infraction penalty (`env.infraction_penalty`) learnt by the continue head
    /// instead of the reward head: the reward head's targets leave it out (the replay
    /// flags the steps it was charged at), and imagination charges it back as
    /// penalty x (1 - continue probability) at every step. DreamerV3 (false) leaves the
    /// -50 to the reward head, whose two-hot mean (taken in symlog space) reads a chance
    /// p of -50 as far less than -50 p, so the two heads disagree about an end; here both
    /// heads say the same about it. A stall's end, which the world charges
    /// nothing, is charged the penalty too (the head cannot tell it from an infraction;
    /// it is the task's other failure).
    pub penalty_by_continue: bool,
    /// Symlog the vector inputs and targets; two-hot reward and value heads (DreamerV3).
    pub symlog: bool,
    pub twohot: bool,
    pub bins: i64,
    /// How the networks compute, their weights float32 in every case: "float32";
    /// "bfloat16", products and convolutions in bfloat16 and all between them in float32
    /// (PyTorch's autocast, sheeprl's bf16-mixed); "bfloat16_activations", the activations
    /// between layers in bfloat16 too (DreamerV3's own). Both bfloat16 modes are faster on
    /// CPUs with AMX and on GPUs; "auto", "bfloat16" where the device has bfloat16
    /// arithmetic of its own and "float32" elsewhere (see `Precision::resolve`).
    pub precision: Precision,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            deter: 512,
            stoch: 32,
            classes: 32,
            units: 512,
            layers: 2,
            cnn_depth: 32,
            norm: true,
            act: Act::Silu,
            unimix: 0.01,
            free_nats: 1.0,
            dyn_scale: 0.5,
            rep_scale: 0.1,
            reward_scale: 1.0,
            cont_scale: 1.0,
            vector_scale: 1.0,
            penalty_by_continue: false,
            symlog: true,
            twohot: true,
            bins: 255,
            precision: Precision::Float32,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    Float32,
    Bfloat16,
    #[serde(rename = "bfloat16_activations")]
    Bfloat16Activations,
    Auto,
}

impl Precision {
    /// The precision to run on `device`: itself, or for `Auto` bfloat16 products where the
    /// device computes in bfloat16 natively, float32 where it would be emulated. On a CPU
    /// without AVX-512 BF16 (AMX chips have it; most laptops' and many servers' x86 chips
    /// do not), libtorch widens every bfloat16 product in software: measured 2026-12-17 on
    /// an AVX2-only AMD EPYC, `indrive bench learner --size small --updates 3` took 1,523 ms
    /// per update in float32 and 43,766 ms with `--bf16`.
    pub fn resolve(self, device: tch::Device) -> Precision {
        match self {
            Precision::Auto if native_bf16(device) => Precision::Bfloat16,
            Precision::Auto => Precision::Float32,
            p => p,
        }
    }

    pub fn compute(self, device: tch::Device) -> crate::nn::layers::Compute {
        use crate::nn::layers::Compute;
        match self.resolve(device) {
            Precision::Float32 | Precision::Auto => Compute::Float32,
            Precision::Bfloat16 => Compute::Bf16Products,
            Precision::Bfloat16Activations => Compute::Bf16,
        }
    }
}

/// Whether `device` has bfloat16 arithmetic of its own: a GPU (DreamerV3's own default
/// there; its tensor cores take bfloat16 from Ampere on; not yet measured in this project,
/// which has had no GPU), or an x86 CPU with AVX-512 BF16. Other CPUs (ARM included) are
/// counted as without, so that `auto` does not pick the emulated path by guess.
pub fn native_bf16(device: tch::Device) -> bool {
    match device {
        tch::Device::Cpu => cpu_has_bf16(),
        _ => true,
    }
}

#[cfg(target_arch = "x86_64")]
fn cpu_has_bf16() -> bool {
    std::arch::is_x86_feature_detected!("avx512bf16")
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has_bf16() -> bool {
    false
}

impl ModelConfig {
    pub(super) fn check(&self) -> Result<(), String> {
        if self.deter < 1 || self.stoch < 1 || self.classes < 2 || self.units < 1 {
            return Err("model sizes must be positive (classes at least 2)".into());
        }
        for (key, v) in [
            ("model.reward_scale", self.reward_scale),
            ("model.cont_scale", self.cont_scale),
            ("model.vector_scale", self.vector_scale),
        ] {
            super::within(key, v, 0.0..=f64::INFINITY, "a weight (0 or more)")?;
        }
        Ok(())
    }
}
