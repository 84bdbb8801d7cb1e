//! Layers: dense blocks with LayerNorm and SiLU (or ELU), the GRU cell with a normalised
//! gate projection, and the convolutional encoder and decoder.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

/// (weight's address, copy records gradients, which copy) -> (the weight, its copy).
type CastCache = HashMap<(usize, bool, i64), (Tensor, Tensor)>;

/// The copy `scoped_copy` keys a weight's bfloat16 cast by.
const BF16_COPY: i64 = -1;

/// How this thread's layers compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compute {
    Float32,
    /// Products and convolutions in bfloat16, everything between them in float32 (PyTorch's
    /// autocast policy, sheeprl's bf16-mixed).
    Bf16Products,
    /// DreamerV3's own: the activations between layers stay bfloat16 too (its Linear takes
    /// bfloat16 inputs; its Norm computes in float32 and casts back); heads' outputs and
    /// the recurrent state are float32.
    Bf16,
}

thread_local! {
    static COMPUTE: Cell<Compute> = const { Cell::new(Compute::Float32) };
    /// bfloat16 copies of the weights cast so far in the open `CastOnce` scope, by the
    /// weight's address and whether the copy records gradients; None outside a scope.
    static CASTS: RefCell<Option<CastCache>> = const { RefCell::new(None) };
    static SCOPES: Cell<usize> = const { Cell::new(0) };
    /// A leaf that requires gradients: an op on it records a graph exactly when this
    /// thread's grad mode is on (tch has no query for the mode itself).
    static GRAD_PROBE: Tensor =
        Tensor::zeros([1], (Kind::Float, Device::Cpu)).set_requires_grad(true);
}

/// While it lives, each weight is cast to bfloat16 once and the copy reused by every later
/// product on this thread: the RSSM applies the same layers at all 32 (or 64) steps of a
/// sequence and 15 of imagination, and casting them at every step (and casting each
/// step's gradient back) took more time than the bfloat16 products themselves. The copy's
/// gradients add up in bfloat16 over the uses and reach the weight in one cast, as
/// PyTorch's autocast does with its weight cache. Open it only around computations in
/// which no weight changes (a forward pass and its backward, not an optimiser step).
pub struct CastOnce {
    _not_send: std::marker::PhantomData<*const ()>,
}

impl CastOnce {
    pub fn open() -> CastOnce {
        SCOPES.with(|d| {
            if d.get() == 0 {
                CASTS.with(|c| *c.borrow_mut() = Some(HashMap::new()));
            }
            d.set(d.get() + 1);
        });
        CastOnce {
            _not_send: std::marker::PhantomData,
        }
    }
}

impl Drop for CastOnce {
    fn drop(&mut self) {
        SCOPES.with(|d| {
            d.set(d.get() - 1);
            if d.get() == 0 {
                CASTS.with(|c| *c.borrow_mut() = None);
            }
        });
    }
}

/// How many copies the open `CastOnce` scope holds (0 outside a scope).
#[cfg(test)]
pub(super) fn scoped_copies() -> usize {
    CASTS.with(|c| c.borrow().as_ref().map_or(0, |m| m.len()))
}

fn grad_mode() -> bool {
    GRAD_PROBE.with(|p| (p * 1.0).requires_grad())
}

/// `w` (a parameter) in bfloat16: from the open scope's cache when there is one.
fn bf16_weight(w: &Tensor) -> Tensor {
    scoped_copy(w, BF16_COPY, || w.to_kind(Kind::BFloat16))
}

/// `make()`, a copy derived from the parameter `w` (`which` names the kind of copy, as
/// `BF16_COPY`; other values are the callers' own, >= 0): made once per open `CastOnce`
/// scope and grad mode and reused, made afresh at every call outside a scope.
pub(super) fn scoped_copy(w: &Tensor, which: i64, make: impl FnOnce() -> Tensor) -> Tensor {
    let open = CASTS.with(|c| c.borrow().is_some());
    if !open {
        return make();
    }
    let key = (w.data_ptr() as usize, grad_mode(), which);
    if let Some(copy) = CASTS.with(|c| {
        c.borrow()
            .as_ref()
            .and_then(|cache| cache.get(&key).map(|(_, copy)| copy.shallow_clone()))
    }) {
        return copy;
    }
    // `make` may take copies of its own from the cache (a table of a bfloat16 weight), so
    // no borrow of it is held while it runs.
    let copy = make();
    CASTS.with(|c| {
        if let Some(cache) = c.borrow_mut().as_mut() {
            // The source is kept beside its copy so that its address cannot be reused by
            // another tensor while the scope is open.
            cache.insert(key, (w.shallow_clone(), copy.shallow_clone()));
        }
    });
    copy
}

/// How this thread's layers compute; the weights stay float32 whatever the mode. On CPUs
/// with AMX a bfloat16 product runs about 5x faster, casts included, a channels-last
/// convolution about 1.8x. Per thread so that tests running side by side do not change
/// each other's.
pub fn set_compute(mode: Compute) {
    COMPUTE.with(|c| c.set(mode));
}

fn compute() -> Compute {
    COMPUTE.with(|c| c.get())
}

pub(super) fn bf16_products() -> bool {
    compute() != Compute::Float32
}

/// The kind a product's result leaves in: bfloat16 only when activations stay so.
pub(super) fn hidden(y: Tensor) -> Tensor {
    if compute() == Compute::Bf16Products {
        y.to_kind(Kind::Float)
    } else {
        y
    }
}

/// A head's output: float32 in every mode (losses and distributions are computed in it).
pub(super) fn output(y: Tensor) -> Tensor {
    y.to_kind(Kind::Float)
}

/// A product's input in the precision this thread's products use.
pub(super) fn in_precision(x: &Tensor) -> Tensor {
    if bf16_products() {
        x.to_kind(Kind::BFloat16)
    } else {
        x.shallow_clone()
    }
}

/// A weight (or bias) in the precision this thread's products use.
pub(super) fn weight_in_precision(w: &Tensor) -> Tensor {
    if bf16_products() {
        bf16_weight(w)
    } else {
        w.shallow_clone()
    }
}

/// `lin` applied to `x`, in the precision this thread's products use; a hidden value.
pub(super) fn product(lin: &nn::Linear, x: &Tensor) -> Tensor {
    hidden(in_precision(x).linear(
        &weight_in_precision(&lin.ws),
        lin.bs.as_ref().map(weight_in_precision),
    ))
}

/// Activation and normalisation of hidden layers (DreamerV3: LayerNorm + SiLU; DreamerV2:
/// no norm, ELU).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Act {
    Silu,
    Elu,
}

impl Act {
    pub fn apply(self, x: &Tensor) -> Tensor {
        match self {
            Act::Silu => x.silu(),
            Act::Elu => x.elu(),
        }
    }
}

/// Linear, optional LayerNorm, activation.
#[derive(Debug)]
pub struct Dense {
    pub(super) lin: nn::Linear,
    norm: Option<nn::LayerNorm>,
    act: Act,
}

impl Dense {
    pub fn new(p: nn::Path, i: i64, o: i64, norm: bool, act: Act) -> Self {
        let lin = nn::linear(
            &p / "lin",
            i,
            o,
            nn::LinearConfig {
                bias: !norm,
                ..Default::default()
            },
        );
        let norm = norm.then(|| nn::layer_norm(&p / "norm", vec![o], Default::default()));
        Dense { lin, norm, act }
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.finish(product(&self.lin, x))
    }

    pub(super) fn finish(&self, y: Tensor) -> Tensor {
        let y = match &self.norm {
            Some(n) => n.forward(&y),
            None => y,
        };
        self.act.apply(&y)
    }

    /// The weight in this thread's precision, split at input column `at`: (W[:, ..at],
    /// W[:, at..]).
    fn split_weight(&self, at: i64) -> (Tensor, Tensor) {
        let w = weight_in_precision(&self.lin.ws);
        let i = w.size()[1];
        (w.narrow(1, 0, at), w.narrow(1, at, i - at))
    }

    /// The part of the product that inputs from column `at` on contribute, W[:, at..] x:
    /// computed for a whole sequence at once, it makes one large product of what would be
    /// one small one per step.
    pub fn project_tail(&self, tail: &Tensor, at: i64) -> Tensor {
        let (_, w) = self.split_weight(at);
        hidden(in_precision(tail).linear::<Tensor>(&w, None))
    }

    /// `forward` of cat([head, tail]) from the head and `project_tail(tail, head width)`.
    pub fn forward_split(&self, head: &Tensor, tail_projected: &Tensor) -> Tensor {
        let at = head.size().last().copied().unwrap_or(0);
        let (w, _) = self.split_weight(at);
        let bias = self.lin.bs.as_ref().map(weight_in_precision);
        let y = hidden(in_precision(head).linear(&w, bias.as_ref()));
        self.finish(y + tail_projected)
    }
}

/// `layers` dense blocks of `units`, then (optionally) a linear output.
#[derive(Debug)]
pub struct Mlp {
    pub(super) blocks: Vec<Dense>,
    out: Option<nn::Linear>,
}

impl Mlp {
    /// `zero_out`: the output layer starts at zero (DreamerV3's reward and critic heads).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        p: nn::Path,
        i: i64,
        units: i64,
        layers: usize,
        out: Option<i64>,
        norm: bool,
        act: Act,
        zero_out: bool,
    ) -> Self {
        let mut blocks = Vec::new();
        let mut d = i;
        for k in 0..layers {
            blocks.push(Dense::new(&p / format!("h{k}"), d, units, norm, act));
            d = units;
        }
        let out = out.map(|o| {
            let cfg = if zero_out {
                nn::LinearConfig {
                    ws_init: nn::Init::Const(0.0),
                    bs_init: Some(nn::Init::Const(0.0)),
                    bias: true,
                }
            } else {
                Default::default()
            };
            nn::linear(&p / "out", d, o, cfg)
        });
        Mlp { blocks, out }
    }
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut y = x.shallow_clone();
        for b in &self.blocks {
            y = b.forward(&y);
        }
        self.head(y)
    }

    /// The first layer's `project_tail` (see `Dense`); the MLP must have a hidden layer.
    pub fn project_tail(&self, tail: &Tensor, at: i64) -> Tensor {
        self.blocks[0].project_tail(tail, at)
    }

    /// `forward` of cat([head, tail]) from the head and `project_tail(tail, head width)`.
    pub fn forward_split(&self, head: &Tensor, tail_projected: &Tensor) -> Tensor {
        let mut y = self.blocks[0].forward_split(head, tail_projected);
        for b in &self.blocks[1..] {
            y = b.forward(&y);
        }
        self.head(y)
    }

    pub(super) fn head(&self, y: Tensor) -> Tensor {
        match &self.out {
            Some(o) => output(product(o, &y)),
            None => y,
        }
    }

    /// The outputs [K, ..., O] of `members` (K MLPs built alike, with an output layer) on
    /// one input [..., I]: the first layers as one product of their weights side by side,
    /// every later layer as one batched product, where each member alone would make K
    /// small products (and K norms) per layer. The same values as each member's
    /// `forward`, to float rounding; gradients reach each member's weights.
    pub fn forward_stacked(members: &[Mlp], x: &Tensor) -> Tensor {
        let size = x.size();
        let (lead, input) = (&size[..size.len() - 1], size[size.len() - 1]);
        let x = x.reshape([-1, input]);
        let (w, b) = Mlp::stacked_first(members);
        let y = hidden(in_precision(&x).linear(&in_precision(&w), b.as_ref().map(in_precision)));
        Mlp::stacked_after_first(members, y, lead)
    }

    /// The first layers' weights of `members` side by side [K * U, I], and their biases.
    pub(super) fn stacked_first(members: &[Mlp]) -> (Tensor, Option<Tensor>) {
        let first: Vec<&Dense> = members.iter().map(|m| &m.blocks[0]).collect();
        let w = Tensor::cat(&first.iter().map(|d| &d.lin.ws).collect::<Vec<_>>(), 0);
        let b = first[0].lin.bs.as_ref().map(|_| {
            Tensor::cat(
                &first
                    .iter()
                    .map(|d| d.lin.bs.as_ref().expect("members are built alike"))
                    .collect::<Vec<_>>(),
                0,
            )
        });
        (w, b)
    }

    /// `forward_stacked` from the first layers' products [N, K * U] (the `stacked_first`
    /// weights applied to the input), to outputs [K, lead..., O].
    pub(super) fn stacked_after_first(members: &[Mlp], y: Tensor, lead: &[i64]) -> Tensor {
        let k = members.len() as i64;
        let n = y.size()[0];
        let first: Vec<&Dense> = members.iter().map(|m| &m.blocks[0]).collect();
        // [N, K * U] -> [K, N, U]
        let mut y = Dense::finish_stacked(&first, y.reshape([n, k, -1]).transpose(0, 1));
        for l in 1..members[0].blocks.len() {
            let layer: Vec<&Dense> = members.iter().map(|m| &m.blocks[l]).collect();
            let lins: Vec<&nn::Linear> = layer.iter().map(|d| &d.lin).collect();
            y = Dense::finish_stacked(&layer, stacked_product(&lins, &y));
        }
        let outs: Vec<&nn::Linear> = members
            .iter()
            .map(|m| {
                m.out
                    .as_ref()
                    .expect("stacked members have an output layer")
            })
            .collect();
        let y = output(stacked_product(&outs, &y));
        let o = y.size()[2];
        y.reshape([&[k][..], lead, &[o][..]].concat())
    }
}

/// K linear layers built alike applied to their own inputs [K, N, I] -> [K, N, O], as one
/// batched product.
fn stacked_product(lins: &[&nn::Linear], x: &Tensor) -> Tensor {
    let w = Tensor::stack(&lins.iter().map(|l| &l.ws).collect::<Vec<_>>(), 0); // [K, O, I]
    let y = in_precision(x).bmm(&in_precision(&w).transpose(1, 2));
    let y = match lins[0].bs.as_ref() {
        Some(_) => {
            let b = Tensor::stack(
                &lins
                    .iter()
                    .map(|l| l.bs.as_ref().expect("layers are built alike"))
                    .collect::<Vec<_>>(),
                0,
            );
            y + in_precision(&b).unsqueeze(1)
        }
        None => y,
    };
    hidden(y)
}

impl Dense {
    /// `finish` of K blocks built alike on their own hidden values [K, N, U]: one norm
    /// over all, each member's scale and shift, the activation.
    fn finish_stacked(blocks: &[&Dense], y: Tensor) -> Tensor {
        let y = match &blocks[0].norm {
            Some(_) => {
                let u = y.size()[2];
                let kind = y.kind();
                let stack = |get: fn(&nn::LayerNorm) -> Option<&Tensor>| {
                    let parts: Option<Vec<&Tensor>> = blocks
                        .iter()
                        .map(|d| d.norm.as_ref().and_then(get))
                        .collect();
                    parts.map(|p| Tensor::stack(&p, 0).unsqueeze(1)) // [K, 1, U]
                };
                // tch's default epsilon, which every LayerNorm here is built with.
                let z = y.layer_norm([u], None::<Tensor>, None::<Tensor>, 1e-5, false);
                let z = match stack(|n| n.ws.as_ref()) {
                    Some(w) => z * w,
                    None => z,
                };
                let z = match stack(|n| n.bs.as_ref()) {
                    Some(b) => z + b,
                    None => z,
                };
                z.to_kind(kind)
            }
            None => y,
        };
        blocks[0].act.apply(&y)
    }
}

/// GRU cell with LayerNorm on the 3 x deter gate projection and update-gate bias -1
/// (DreamerV3's RSSM core).
#[derive(Debug)]
pub struct NormGru {
    lin: nn::Linear,
    norm: Option<nn::LayerNorm>,
    deter: i64,
}

impl NormGru {
    pub fn new(p: nn::Path, input: i64, deter: i64, norm: bool) -> Self {
        let lin = nn::linear(
            &p / "lin",
            input + deter,
            3 * deter,
            nn::LinearConfig {
                bias: !norm,
                ..Default::default()
            },
        );
        let norm = norm.then(|| nn::layer_norm(&p / "norm", vec![3 * deter], Default::default()));
        NormGru { lin, norm, deter }
    }
    /// The next state from input `x` and state `h`; the state keeps `h`'s kind (float32),
    /// whatever the kind of the gates.
    pub fn forward(&self, x: &Tensor, h: &Tensor) -> Tensor {
        let input = if bf16_products() {
            Tensor::cat(&[x.to_kind(Kind::BFloat16), h.to_kind(Kind::BFloat16)], -1)
        } else {
            Tensor::cat(&[x, h], -1)
        };
        let parts = product(&self.lin, &input);
        let parts = match &self.norm {
            Some(n) => n.forward(&parts),
            None => parts,
        };
        let chunks = parts.split(self.deter, -1);
        let reset = chunks[0].sigmoid();
        let cand = (&reset * &chunks[1]).tanh();
        let update = (&chunks[2] - 1.0).sigmoid();
        let next: Tensor = &update * cand + (1.0 - &update) * h;
        next.to_kind(h.kind())
    }
}

/// A convolution of the encoder in this thread's precision. tch keeps a layer's settings
/// private, so they are written here: every one is kernel 4, stride 2, padding 1.
fn conv_product(conv: &nn::Conv2D, x: &Tensor) -> Tensor {
    if !bf16_products() {
        return conv.forward(x);
    }
    hidden(x.to_kind(Kind::BFloat16).conv2d(
        &bf16_weight(&conv.ws),
        conv.bs.as_ref().map(bf16_weight),
        [2, 2],
        [1, 1],
        [1, 1],
        1,
    ))
}

/// A transposed convolution of the decoder in this thread's precision (kernel 4, stride 2,
/// padding 1, as every one is built). The bias is added apart: for channels-last data
/// oneDNN computes a transposed convolution's bias gradient in its slow reference code
/// (seen in a profile of the cpu preset), while autograd's sum of a broadcast add is fast.
fn deconv_product(conv: &nn::ConvTranspose2D, x: &Tensor) -> Tensor {
    let y = hidden(in_precision(x).conv_transpose2d(
        &weight_in_precision(&conv.ws),
        None::<Tensor>,
        [2, 2],
        [1, 1],
        [0, 0],
        1,
        [1, 1],
    ));
    match &conv.bs {
        // In the bias's float32 the sum would leave bfloat16 activations float32.
        Some(b) => {
            let b = if y.kind() == Kind::BFloat16 {
                bf16_weight(b)
            } else {
                b.shallow_clone()
            };
            y + b.view([1, -1, 1, 1])
        }
        None => y,
    }
}

/// The same [N, C, H, W] values laid out channels-last in memory (NHWC): oneDNN's
/// convolutions run about 1.5x faster on it here, and the channel LayerNorm then reads
/// contiguous rows.
fn channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Channels-last LayerNorm for [N, C, H, W] maps.
fn norm_channels(n: &nn::LayerNorm, x: &Tensor) -> Tensor {
    n.forward(&x.permute([0, 2, 3, 1])).permute([0, 3, 1, 2])
}

/// Stride-2 kernel-4 convolutions from `size` down to 4 x 4, channels depth * (1, 2, 4, ...).
#[derive(Debug)]
pub struct ConvEncoder {
    convs: Vec<nn::Conv2D>,
    norms: Vec<Option<nn::LayerNorm>>,
    act: Act,
    pub out_dim: i64,
}

impl ConvEncoder {
    pub fn new(p: nn::Path, channels: i64, size: i64, depth: i64, norm: bool, act: Act) -> Self {
        let stages = (size as f64 / 4.0).log2().round() as i64;
        let mut convs = Vec::new();
        let mut norms = Vec::new();
        let mut c = channels;
        for k in 0..stages {
            let o = depth << k;
            let cfg = nn::ConvConfig {
                stride: 2,
                padding: 1,
                bias: !norm,
                ..Default::default()
            };
            convs.push(nn::conv2d(&p / format!("conv{k}"), c, o, 4, cfg));
            norms.push(
                norm.then(|| nn::layer_norm(&p / format!("norm{k}"), vec![o], Default::default())),
            );
            c = o;
        }
        ConvEncoder {
            convs,
            norms,
            act,
            out_dim: c * 16,
        }
    }
    /// [N, C, S, S] -> [N, out_dim]
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut y = channels_last(x);
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            y = conv_product(conv, &y);
            if let Some(n) = norm {
                y = norm_channels(n, &y);
            }
            y = self.act.apply(&y);
        }
        y.flatten(1, -1)
    }
}

/// The encoder mirrored: linear to 4 x 4 x C, transposed convolutions up to `size`.
#[derive(Debug)]
pub struct ConvDecoder {
    lin: nn::Linear,
    convs: Vec<nn::ConvTranspose2D>,
    norms: Vec<Option<nn::LayerNorm>>,
    act: Act,
    first: i64,
}

impl ConvDecoder {
    pub fn new(
        p: nn::Path,
        input: i64,
        channels: i64,
        size: i64,
        depth: i64,
        norm: bool,
        act: Act,
    ) -> Self {
        let stages = (size as f64 / 4.0).log2().round() as i64;
        let first = depth << (stages - 1);
        let lin = nn::linear(&p / "lin", input, first * 16, Default::default());
        let mut convs = Vec::new();
        let mut norms = Vec::new();
        let mut c = first;
        for k in 0..stages {
            let last = k == stages - 1;
            let o = if last {
                channels
            } else {
                depth << (stages - 2 - k)
            };
            let cfg = nn::ConvTransposeConfig {
                stride: 2,
                padding: 1,
                bias: last || !norm,
                ..Default::default()
            };
            convs.push(nn::conv_transpose2d(
                &p / format!("deconv{k}"),
                c,
                o,
                4,
                cfg,
            ));
            norms.push(
                (norm && !last)
                    .then(|| nn::layer_norm(&p / format!("norm{k}"), vec![o], Default::default())),
            );
            c = o;
        }
        ConvDecoder {
            lin,
            convs,
            norms,
            act,
            first,
        }
    }
    /// [N, input] -> [N, channels, size, size]
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let n = x.size()[0];
        let mut y = channels_last(&product(&self.lin, x).reshape([n, self.first, 4, 4]));
        let last = self.convs.len() - 1;
        for (k, (conv, norm)) in self.convs.iter().zip(&self.norms).enumerate() {
            y = deconv_product(conv, &y);
            if k < last {
                if let Some(nm) = norm {
                    y = norm_channels(nm, &y);
                }
                y = self.act.apply(&y);
            }
        }
        output(y)
    }
}

/// Flattens leading [B, T] into one batch dimension and back.
pub fn bt_apply(x: &Tensor, f: impl Fn(&Tensor) -> Tensor) -> Tensor {
    let s = x.size();
    let (b, t) = (s[0], s[1]);
    let mut flat = vec![b * t];
    flat.extend_from_slice(&s[2..]);
    let y = f(&x.reshape(flat.as_slice()));
    let ys = y.size();
    let mut back = vec![b, t];
    back.extend_from_slice(&ys[1..]);
    y.reshape(back.as_slice())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn bfloat16_products_agree_with_float32_and_train_float32_weights() {
        let _torch = crate::torch_serial();
        tch::manual_seed(11);
        let vs = nn::VarStore::new(Device::Cpu);
        let mlp = Mlp::new(vs.root(), 64, 128, 2, Some(16), true, Act::Silu, false);
        let x = Tensor::randn([32, 64], (Kind::Float, Device::Cpu));
        let exact = mlp.forward(&x);
        set_compute(Compute::Bf16Products);
        let y = mlp.forward(&x);
        set_compute(Compute::Float32);
        // Outputs stay float32; bfloat16 keeps 8 bits of mantissa, so agreement to a few
        // parts in a hundred of the outputs' scale, and not exact (the products did change).
        assert_eq!(y.kind(), Kind::Float);
        let err = f64::try_from((&y - &exact).abs().max()).unwrap();
        let scale = f64::try_from(exact.abs().mean(Kind::Float)).unwrap();
        assert!(
            err > 0.0 && err < 0.05 * scale.max(1.0),
            "error {err} at scale {scale}"
        );
        // Gradients reach the float32 weights through the casts.
        set_compute(Compute::Bf16Products);
        let loss = mlp.forward(&x).square().mean(Kind::Float);
        set_compute(Compute::Float32);
        loss.backward();
        for (name, v) in vs.variables() {
            assert_eq!(v.kind(), Kind::Float, "{name}");
            assert!(v.grad().defined(), "{name} has no gradient");
        }
    }

    #[test]
    fn stacked_members_compute_what_each_computes_alone() {
        let _torch = crate::torch_serial();
        for (layers, norm) in [(1, true), (2, true), (2, false)] {
            tch::manual_seed(23);
            let vs = nn::VarStore::new(Device::Cpu);
            let members: Vec<Mlp> = (0..3)
                .map(|k| {
                    Mlp::new(
                        vs.root() / format!("m{k}"),
                        10,
                        16,
                        layers,
                        Some(6),
                        norm,
                        Act::Silu,
                        false,
                    )
                })
                .collect();
            let x = Tensor::randn([4, 5, 10], (Kind::Float, Device::Cpu));
            let alone = Tensor::stack(
                &members.iter().map(|m| m.forward(&x)).collect::<Vec<_>>(),
                0,
            );
            let stacked = Mlp::forward_stacked(&members, &x);
            assert_eq!(stacked.size(), [3, 4, 5, 6]);
            let dv = f64::try_from((&alone - &stacked).abs().max()).unwrap();
            assert!(dv < 1e-5, "{layers} {norm}: values differ by {dv}");
            // Each member's weights get the gradient they get alone.
            let grads = |y: &Tensor| {
                let vars: Vec<Tensor> = {
                    let v = vs.variables();
                    let mut names: Vec<_> = v.keys().cloned().collect();
                    names.sort();
                    names.into_iter().map(|n| v[&n].shallow_clone()).collect()
                };
                let loss = (y * y.ones_like().cumsum(-1, Kind::Float))
                    .square()
                    .sum(Kind::Float);
                Tensor::run_backward(&[loss], &vars.iter().collect::<Vec<_>>(), false, false)
            };
            for (a, b) in grads(&alone).iter().zip(grads(&stacked)) {
                let scale = f64::try_from(a.abs().max()).unwrap().max(1e-6);
                let d = f64::try_from((a - b).abs().max()).unwrap();
                assert!(
                    d < 1e-4 * scale.max(1.0),
                    "{layers} {norm}: gradients differ by {d} of {scale}"
                );
            }
        }
    }

    #[test]
    fn a_split_first_product_is_the_product_of_the_concatenation() {
        let _torch = crate::torch_serial();
        // The posterior's product of [h, embedding] as the product of h plus the
        // embedding's share computed apart: same values and same weight gradients, with and
        // without LayerNorm (DreamerV2 has a bias instead), in every precision.
        for (norm, mode, tol) in [
            (true, Compute::Float32, 1e-5),
            (false, Compute::Float32, 1e-5),
            (true, Compute::Bf16Products, 0.03),
            (true, Compute::Bf16, 0.05),
        ] {
            tch::manual_seed(17);
            let vs = nn::VarStore::new(Device::Cpu);
            let mlp = Mlp::new(vs.root(), 24, 32, 2, Some(8), norm, Act::Silu, false);
            let head = Tensor::randn([5, 6], (Kind::Float, Device::Cpu));
            let tail = Tensor::randn([5, 18], (Kind::Float, Device::Cpu));
            let w = vs.variables()["h0.lin.weight"].shallow_clone();
            set_compute(mode);
            let whole = mlp.forward(&Tensor::cat(&[&head, &tail], -1));
            let split = mlp.forward_split(&head, &mlp.project_tail(&tail, 6));
            let grad = |y: &Tensor| {
                Tensor::run_backward(&[y.square().sum(Kind::Float)], &[&w], false, false).remove(0)
            };
            let (gw, gs) = (grad(&whole), grad(&split));
            set_compute(Compute::Float32);
            let scale = f64::try_from(whole.abs().max()).unwrap();
            let dv = f64::try_from((&whole - &split).abs().max()).unwrap();
            assert!(
                dv <= tol * scale,
                "{norm} {mode:?}: values differ by {dv} of {scale}"
            );
            let gscale = f64::try_from(gw.abs().max()).unwrap();
            let dg = f64::try_from((&gw - &gs).abs().max()).unwrap();
            assert!(
                gscale > 0.0 && dg <= tol * gscale,
                "{norm} {mode:?}: gradients differ by {dg} of {gscale}"
            );
        }
    }

    #[test]
    fn bfloat16_activations_stay_bfloat16_between_layers_only() {
        let _torch = crate::torch_serial();
        // DreamerV3's precision: hidden layers hand bfloat16 to each other; heads, decoder
        // and the recurrent state are float32; the weights stay float32 and get gradients;
        // the values are float32's to bfloat16's few parts in a hundred.
        tch::manual_seed(19);
        let vs = nn::VarStore::new(Device::Cpu);
        let dense = Dense::new(vs.root() / "d", 12, 16, true, Act::Silu);
        let mlp = Mlp::new(vs.root() / "m", 12, 16, 2, Some(4), true, Act::Silu, false);
        let gru = NormGru::new(vs.root() / "g", 16, 8, true);
        let dec = ConvDecoder::new(vs.root() / "dec", 12, 3, 16, 4, true, Act::Silu);
        let enc = ConvEncoder::new(vs.root() / "enc", 3, 16, 4, true, Act::Silu);
        let o = (Kind::Float, Device::Cpu);
        let x = Tensor::randn([3, 12], o);
        let h = Tensor::randn([3, 8], o);
        let img = Tensor::rand([3, 3, 16, 16], o);
        let run = || {
            let d = dense.forward(&x);
            let h2 = gru.forward(&d, &h);
            (d, mlp.forward(&x), h2, dec.forward(&x), enc.forward(&img))
        };
        let exact = run();
        set_compute(Compute::Bf16);
        let ours = run();
        let loss = ours.1.square().sum(Kind::Float)
            + ours.2.square().sum(Kind::Float)
            + ours.3.square().sum(Kind::Float)
            + ours.4.to_kind(Kind::Float).square().sum(Kind::Float);
        set_compute(Compute::Float32);
        assert_eq!(ours.0.kind(), Kind::BFloat16, "a hidden layer's output");
        assert_eq!(ours.4.kind(), Kind::BFloat16, "the image embedding");
        assert_eq!(ours.1.kind(), Kind::Float, "a head's output");
        assert_eq!(ours.2.kind(), Kind::Float, "the recurrent state");
        assert_eq!(ours.3.kind(), Kind::Float, "the decoded image");
        let close = |a: &Tensor, b: &Tensor, what: &str| {
            let a = a.to_kind(Kind::Float);
            let err = f64::try_from((&a - b).abs().max()).unwrap();
            let scale = f64::try_from(b.abs().max()).unwrap();
            assert!(
                err > 0.0 && err < 0.05 * scale.max(1.0),
                "{what}: {err} of {scale}"
            );
        };
        close(&ours.0, &exact.0, "dense");
        close(&ours.1, &exact.1, "mlp");
        close(&ours.2, &exact.2, "gru");
        close(&ours.3, &exact.3, "decoder");
        close(&ours.4, &exact.4, "encoder");
        loss.backward();
        for (name, v) in vs.variables() {
            assert_eq!(v.kind(), Kind::Float, "{name}");
            assert!(v.grad().defined(), "{name} has no gradient");
        }
    }

    #[test]
    fn weights_cast_once_give_the_same_values_and_gradients() {
        let _torch = crate::torch_serial();
        // A GRU applied over 6 steps, as the RSSM does: with the scope open each weight is
        // cast once; values and weight gradients must be those of casting at every step
        // (up to bfloat16's rounding of the summed gradient), including when the first use
        // of the scope ran without gradients (acting, REINFORCE rollouts) and would
        // otherwise leave a copy that cuts the graph.
        tch::manual_seed(13);
        let vs = nn::VarStore::new(Device::Cpu);
        let gru = NormGru::new(vs.root() / "g", 8, 16, true);
        let xs: Vec<Tensor> = (0..6)
            .map(|_| Tensor::randn([4, 8], (Kind::Float, Device::Cpu)))
            .collect();
        let h0 = Tensor::zeros([4, 16], (Kind::Float, Device::Cpu));
        let unroll = || {
            let mut h = h0.shallow_clone();
            for x in &xs {
                h = gru.forward(x, &h);
            }
            h
        };
        let weight = vs.variables()["g.lin.weight"].shallow_clone();
        let grad_of = |y: &Tensor| {
            Tensor::run_backward(&[y.square().sum(Kind::Float)], &[&weight], false, false).remove(0)
        };
        set_compute(Compute::Bf16Products);
        let each = unroll();
        let g_each = grad_of(&each);
        let (once, cached) = {
            let _scope = CastOnce::open();
            let _ = tch::no_grad(unroll);
            let y = unroll();
            let cached = scoped_copies();
            (y, cached)
        };
        let g_once = grad_of(&once);
        set_compute(Compute::Float32);
        // One weight, cast once with and once without gradients.
        assert_eq!(cached, 2);
        assert!(
            CASTS.with(|c| c.borrow().is_none()),
            "the scope left its cache"
        );
        let dv = f64::try_from((&once - &each).abs().max()).unwrap();
        assert!(dv < 1e-6, "values differ by {dv}");
        let scale = f64::try_from(g_each.abs().max()).unwrap();
        let dg = f64::try_from((&g_once - &g_each).abs().max()).unwrap();
        assert!(
            scale > 0.0 && dg < 0.03 * scale,
            "gradients differ by {dg} of {scale}"
        );
    }

    #[test]
    fn transposed_convolution_with_its_bias_apart_is_tchs_own() {
        let _torch = crate::torch_serial();
        // The decoder adds the bias after the transposed convolution: values and the
        // bias gradient must be those of tch's layer with the bias inside.
        tch::manual_seed(12);
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = nn::ConvTransposeConfig {
            stride: 2,
            padding: 1,
            ..Default::default()
        };
        let conv = nn::conv_transpose2d(vs.root() / "d", 6, 5, 4, cfg);
        tch::no_grad(|| {
            let _ = conv
                .bs
                .as_ref()
                .unwrap()
                .shallow_clone()
                .uniform_(-1.0, 1.0);
        });
        let x = channels_last(&Tensor::randn([3, 6, 8, 8], (Kind::Float, Device::Cpu)));
        let ours = deconv_product(&conv, &x);
        let theirs = conv.forward(&x);
        assert_eq!(ours.size(), vec![3, 5, 16, 16]);
        let diff = f64::try_from((&ours - &theirs).abs().max()).unwrap();
        assert!(diff < 1e-5, "values differ by {diff}");
        let bias = conv.bs.as_ref().unwrap();
        let g = |y: &Tensor| {
            Tensor::run_backward(&[(y * y).sum(Kind::Float)], &[bias], false, false).remove(0)
        };
        let (g1, g2) = (g(&ours), g(&theirs));
        let gdiff = f64::try_from((&g1 - &g2).abs().max()).unwrap();
        let gsize = f64::try_from(g2.abs().max()).unwrap();
        assert!(
            gsize > 1.0 && gdiff < 1e-4 * gsize,
            "bias gradients {g1:?} vs {g2:?}"
        );
    }

    #[test]
    fn encoder_decoder_shapes_for_every_power_of_two() {
        let _torch = crate::torch_serial();
        for size in [16i64, 32, 64, 128] {
            let vs = nn::VarStore::new(Device::Cpu);
            let enc = ConvEncoder::new(vs.root() / "e", 11, size, 8, true, Act::Silu);
            let dec = ConvDecoder::new(vs.root() / "d", 20, 11, size, 8, true, Act::Silu);
            let x = Tensor::zeros([2, 11, size, size], (Kind::Float, Device::Cpu));
            let e = enc.forward(&x);
            let stages = (size / 4).ilog2() as i64;
            assert_eq!(e.size(), vec![2, (8 << (stages - 1)) * 16], "size {size}");
            let y = dec.forward(&Tensor::zeros([2, 20], (Kind::Float, Device::Cpu)));
            assert_eq!(y.size(), vec![2, 11, size, size]);
        }
    }

    #[test]
    fn gru_update_gate_starts_mostly_closed() {
        let _torch = crate::torch_serial();
        // With zero weights the update gate is sigmoid(-1) = 0.269 and the candidate 0:
        // h' = 0.731 h.
        let vs = nn::VarStore::new(Device::Cpu);
        let gru = NormGru::new(vs.root(), 3, 4, false);
        tch::no_grad(|| {
            for (_, mut v) in vs.variables() {
                let _ = v.zero_();
            }
        });
        let h = Tensor::ones([1, 4], (Kind::Float, Device::Cpu));
        let x = Tensor::ones([1, 3], (Kind::Float, Device::Cpu));
        let h2 = gru.forward(&x, &h);
        let want = 1.0 - 1.0 / (1.0 + 1f64.exp());
        assert!((f64::try_from(h2.mean(Kind::Float)).unwrap() - want).abs() < 1e-6);
    }

    #[test]
    fn zero_initialised_heads_output_zero() {
        let _torch = crate::torch_serial();
        let vs = nn::VarStore::new(Device::Cpu);
        let head = Mlp::new(vs.root(), 5, 8, 2, Some(255), true, Act::Silu, true);
        let y = head.forward(&Tensor::randn([3, 5], (Kind::Float, Device::Cpu)));
        assert_eq!(f64::try_from(y.abs().sum(Kind::Float)).unwrap(), 0.0);
    }
}
