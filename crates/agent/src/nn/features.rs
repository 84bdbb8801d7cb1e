//! Features whose stochastic part is one-hot, and the first layers that gather over it.
//!
//! The RSSM's state z is `stoch` one-hot groups of `classes` (the `cpu` preset: 32 of 32,
//! 1,024 columns of a 1,280-column feature). A layer's product over those columns is then
//! the sum of one weight column per group: a gather of 32 columns instead of a product over
//! 1,024, which is most of the arithmetic of every head in imagination (actor, critic,
//! reward, continue, the ensemble). The gather is taken only where no gradient must reach
//! the input (imagination under REINFORCE, the heads' inputs that are stopped anyway); with
//! one, the layer computes its ordinary product, since the input's gradient needs the whole
//! weight. Either way the values are the same to float rounding.

use std::cell::Cell;
use std::ops::Deref;

use tch::{Device, Kind, Tensor};

use super::layers::{
    bf16_products, hidden, in_precision, scoped_copy, weight_in_precision, Dense, Mlp,
};

thread_local! {
    static GATHER: Cell<bool> = const { Cell::new(true) };
    static GATHERED: Cell<u64> = const { Cell::new(0) };
}

/// How many products this thread has gathered over a one-hot block so far.
pub fn gathered_products() -> u64 {
    GATHERED.with(|g| g.get())
}

/// Whether this thread's layers gather over one-hot blocks (on by default); off, every
/// layer computes its whole product, as a reference to compare the gather against.
pub fn set_gather(on: bool) {
    GATHER.with(|g| g.set(on));
}

/// The hot columns of a one-hot block: columns `at..at + width` of the features, in groups
/// of `classes`, with the index (within the block) of each group's hot column [..., G].
#[derive(Debug)]
pub struct HotBlock {
    at: i64,
    width: i64,
    cols: Tensor,
}

/// Features [..., I] as every layer takes them, with the hot columns of their one-hot
/// block where a layer may gather over it.
#[derive(Debug)]
pub struct Features {
    pub x: Tensor,
    hot: Option<HotBlock>,
}

impl Deref for Features {
    type Target = Tensor;
    fn deref(&self) -> &Tensor {
        &self.x
    }
}

impl Features {
    /// Features without a known one-hot block: every layer computes its whole product.
    pub fn dense(x: Tensor) -> Features {
        Features { x, hot: None }
    }

    /// Features whose columns `at..at + width` are one-hot in groups of `classes`. The
    /// hot columns are found (one argmax per group) only where a layer can use them: on the
    /// CPU, where the gather is the faster, and where no gradient must reach `x`.
    pub fn one_hot(x: Tensor, at: i64, width: i64, classes: i64) -> Features {
        if x.requires_grad() || x.device() != Device::Cpu || !GATHER.with(|g| g.get()) {
            return Features::dense(x);
        }
        let cols = tch::no_grad(|| {
            let z = x.narrow(-1, at, width);
            let mut shape = z.size();
            shape.pop();
            shape.extend([width / classes, classes]);
            let z = z.reshape(shape.as_slice());
            debug_assert!(
                is_one_hot(&z),
                "the features' columns {at}..{} are not one-hot in groups of {classes}",
                at + width
            );
            let offsets = Tensor::arange_start_step(0, width, classes, (Kind::Int64, x.device()));
            z.argmax(-1, false) + offsets
        });
        Features {
            x,
            hot: Some(HotBlock { at, width, cols }),
        }
    }

    /// Steps `start..start + len` of the first dimension.
    pub fn narrow0(&self, start: i64, len: i64) -> Features {
        Features {
            x: self.x.narrow(0, start, len),
            hot: self.hot.as_ref().map(|h| HotBlock {
                cols: h.cols.narrow(0, start, len),
                ..*h
            }),
        }
    }

    /// The features with `tail` [..., T] appended as further columns (an action).
    pub fn with_tail(&self, tail: &Tensor) -> Features {
        Features {
            x: Tensor::cat(&[&self.x, tail], -1),
            hot: self.hot.as_ref().map(|h| HotBlock {
                cols: h.cols.shallow_clone(),
                ..*h
            }),
        }
    }

    /// Stopped features: the hot columns can now be used.
    pub fn detach(&self) -> Features {
        Features {
            x: self.x.detach(),
            hot: self.hot.as_ref().map(|h| HotBlock {
                cols: h.cols.shallow_clone(),
                ..*h
            }),
        }
    }

    /// The block a layer can gather over: known, and no gradient must reach the input.
    fn gatherable(&self) -> Option<&HotBlock> {
        self.hot.as_ref().filter(|_| !self.x.requires_grad())
    }
}

fn is_one_hot(z: &Tensor) -> bool {
    let binary = bool::try_from(z.eq(0.0).logical_or(&z.eq(1.0)).all()).unwrap_or(false);
    let one_each =
        bool::try_from(z.sum_dim_intlist(-1, false, Kind::Float).eq(1.0).all()).unwrap_or(false);
    binary && one_each
}

/// W x for a weight `w` [O, I] (in this thread's precision) and `bias`, where the columns
/// of `hot` are one-hot: the products over the columns before and after the block, and the
/// block's as the sum of the weight's hot columns, from `table` (the block's columns of
/// the weight, transposed: [width, O]). [N, O].
fn gathered_product(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    table: &Tensor,
    hot: &HotBlock,
) -> Tensor {
    GATHERED.with(|g| g.set(g.get() + 1));
    let input = *x.size().last().expect("features have columns");
    let x = x.reshape([-1, input]);
    let n = x.size()[0];
    let cols = hot.cols.reshape([-1]);
    let groups = cols.size()[0] / n.max(1);
    let offsets = Tensor::arange_start_step(0, n * groups, groups, (Kind::Int64, x.device()));
    let (bag, _, _, _) = Tensor::embedding_bag(
        table,
        &cols,
        &offsets,
        false,
        0,
        false,
        None::<Tensor>,
        false,
    );
    let tail = input - hot.at - hot.width;
    // Out of place: autograd keeps what the gather's backward needs.
    let y = [(0, hot.at), (hot.at + hot.width, tail)]
        .into_iter()
        .filter(|&(_, len)| len > 0)
        .fold(bag, |y, (from, len)| {
            let part = in_precision(&x.narrow(1, from, len));
            y + part.linear::<Tensor>(&w.narrow(1, from, len), None)
        });
    match bias {
        Some(b) => y + b,
        None => y,
    }
}

/// The block's columns of `w` [O, I], transposed [width, O], in this thread's precision:
/// made once per open `CastOnce` scope (imagination applies the actor at each of its
/// steps with the same weights).
fn table_of(w: &Tensor, hot: &HotBlock) -> Tensor {
    let which = hot.at * (1 << 32) + hot.width * 2 + i64::from(bf16_products());
    scoped_copy(w, which, || {
        weight_in_precision(w)
            .narrow(1, hot.at, hot.width)
            .transpose(0, 1)
            .contiguous()
    })
}

impl Dense {
    /// `forward` of features, gathering over their one-hot block where it can.
    pub fn forward_features(&self, f: &Features) -> Tensor {
        let Some(hot) = f.gatherable() else {
            return self.forward(&f.x);
        };
        let w = weight_in_precision(&self.lin.ws);
        let bias = self.lin.bs.as_ref().map(weight_in_precision);
        let y = gathered_product(&f.x, &w, bias.as_ref(), &table_of(&self.lin.ws, hot), hot);
        let mut shape = f.x.size();
        shape.pop();
        shape.push(-1);
        self.finish(hidden(y).reshape(shape.as_slice()))
    }
}

impl Mlp {
    /// `forward` of features, the first layer gathering over their one-hot block where it
    /// can (an MLP with a hidden layer).
    pub fn forward_features(&self, f: &Features) -> Tensor {
        if f.gatherable().is_none() || self.blocks.is_empty() {
            return self.forward(&f.x);
        }
        let mut y = self.blocks[0].forward_features(f);
        for b in &self.blocks[1..] {
            y = b.forward(&y);
        }
        self.head(y)
    }

    /// `forward_stacked` of features, the members' first layers gathering over their
    /// one-hot block where they can.
    pub fn forward_stacked_features(members: &[Mlp], f: &Features) -> Tensor {
        let Some(hot) = f.gatherable() else {
            return Mlp::forward_stacked(members, &f.x);
        };
        let size = f.x.size();
        let lead = &size[..size.len() - 1];
        let (w, b) = Mlp::stacked_first(members);
        let w = in_precision(&w);
        let table = w.narrow(1, hot.at, hot.width).transpose(0, 1).contiguous();
        let y = gathered_product(&f.x, &w, b.as_ref().map(in_precision).as_ref(), &table, hot);
        Mlp::stacked_after_first(members, hidden(y), lead)
    }
}

#[cfg(test)]
mod tests {
    use tch::nn;

    use super::*;
    use crate::nn::layers::Act;

    fn one_hot_rows(n: i64, groups: i64, classes: i64) -> Tensor {
        let idx = Tensor::randint(classes, [n, groups], (Kind::Int64, Device::Cpu));
        idx.one_hot(classes)
            .to_kind(Kind::Float)
            .reshape([n, groups * classes])
    }

    /// Features [n, 5 + 3 * 4 + 2]: 5 dense columns, 3 one-hot groups of 4, a dense tail.
    fn features(n: i64) -> (Tensor, Features) {
        let o = (Kind::Float, Device::Cpu);
        let x = Tensor::cat(
            &[
                Tensor::randn([n, 5], o),
                one_hot_rows(n, 3, 4),
                Tensor::randn([n, 2], o),
            ],
            -1,
        );
        let f = Features::one_hot(x.shallow_clone(), 5, 12, 4);
        (x, f)
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
        f64::try_from((a - b).abs().max()).unwrap()
    }

    #[test]
    fn a_gathered_product_by_hand() {
        let _torch = crate::torch_serial();
        let vs = nn::VarStore::new(Device::Cpu);
        let dense = Dense::new(vs.root(), 5, 1, false, Act::Silu);
        tch::no_grad(|| {
            for (name, mut v) in vs.variables() {
                if name.ends_with("weight") {
                    v.copy_(&Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0, 5.0]).view([1, 5]));
                } else {
                    let _ = v.fill_(-0.5);
                }
            }
        });
        // Column 0 dense (0.5), then two groups of two, hot at columns 2 and 3:
        // 0.5 * 1 + 3 + 4 - 0.5 = 7.
        let x = Tensor::from_slice(&[0.5f32, 0.0, 1.0, 1.0, 0.0]).view([1, 5]);
        let f = Features::one_hot(x, 1, 4, 2);
        let hot = f.gatherable().expect("a gatherable block");
        assert_eq!(
            Vec::<i64>::try_from(hot.cols.flatten(0, -1)).unwrap(),
            vec![1, 2]
        );
        let y = f64::try_from(dense.forward_features(&f).sum(Kind::Float)).unwrap();
        let silu = |v: f64| v / (1.0 + (-v).exp());
        assert!((y - silu(7.0)).abs() < 1e-6, "{y}");
    }

    #[test]
    fn gathered_layers_give_the_products_and_the_weight_gradients_of_the_whole_ones() {
        let _torch = crate::torch_serial();
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let mlp = Mlp::new(vs.root(), 19, 16, 2, Some(7), true, Act::Silu, false);
        let (x, _) = features(40);
        // [2, 20, 19]: leading dimensions are kept.
        let (x, f) = (
            x.view([2, 20, 19]),
            Features::one_hot(x.view([2, 20, 19]), 5, 12, 4),
        );
        assert!(f.gatherable().is_some());
        let grads = |use_features: bool| {
            for v in vs.trainable_variables() {
                let mut g = v.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
            let y = if use_features {
                mlp.forward_features(&f)
            } else {
                mlp.forward(&x)
            };
            (y.square().sum(Kind::Float) + y.sum(Kind::Float)).backward();
            let g: Vec<Tensor> = vs
                .trainable_variables()
                .iter()
                .map(|v| v.grad().copy())
                .collect();
            (y.detach(), g)
        };
        let (y_dense, g_dense) = grads(false);
        let (y_hot, g_hot) = grads(true);
        assert_eq!(y_hot.size(), vec![2, 20, 7]);
        assert!(max_diff(&y_dense, &y_hot) < 1e-5);
        for (a, b) in g_dense.iter().zip(&g_hot) {
            assert!(max_diff(a, b) < 1e-4, "{}", max_diff(a, b));
        }
    }

    #[test]
    fn gathered_layers_in_bfloat16_reuse_their_table_within_a_scope() {
        use crate::nn::layers::{scoped_copies, set_compute, CastOnce, Compute};
        let _torch = crate::torch_serial();
        tch::manual_seed(4);
        let vs = nn::VarStore::new(Device::Cpu);
        let dense = Dense::new(vs.root(), 19, 6, true, Act::Silu);
        let (x, f) = features(8);
        let exact = tch::no_grad(|| dense.forward(&x));
        for mode in [Compute::Bf16Products, Compute::Bf16] {
            set_compute(mode);
            // Inside a scope the table is a cached copy made from another (the weight's
            // bfloat16 cast): the first product (a normed layer, without a bias) caches
            // both, and the second takes both from the cache.
            let (first, second, cached) = {
                let _scope = CastOnce::open();
                let first = tch::no_grad(|| dense.forward_features(&f));
                let cached = scoped_copies();
                let second = tch::no_grad(|| dense.forward_features(&f));
                assert_eq!(scoped_copies(), cached, "{mode:?}");
                let hot = f.gatherable().expect("a gatherable block");
                assert_eq!(
                    table_of(&dense.lin.ws, hot).data_ptr(),
                    table_of(&dense.lin.ws, hot).data_ptr(),
                    "{mode:?}: the table is made once"
                );
                (first, second, cached)
            };
            set_compute(Compute::Float32);
            assert_eq!(cached, 2, "{mode:?}");
            let first = first.to_kind(Kind::Float);
            assert_eq!(
                max_diff(&first, &second.to_kind(Kind::Float)),
                0.0,
                "{mode:?}"
            );
            let scale = f64::try_from(exact.abs().max()).unwrap();
            assert!(max_diff(&first, &exact) < 0.05 * scale, "{mode:?}");
        }
    }

    #[test]
    fn stacked_members_gather_alike() {
        let _torch = crate::torch_serial();
        tch::manual_seed(5);
        let vs = nn::VarStore::new(Device::Cpu);
        let members: Vec<Mlp> = (0..3)
            .map(|k| Mlp::new(vs.root() / k, 19, 8, 1, Some(6), true, Act::Silu, false))
            .collect();
        let (x, f) = features(30);
        assert!(f.gatherable().is_some());
        let dense = Mlp::forward_stacked(&members, &x);
        let hot = Mlp::forward_stacked_features(&members, &f);
        assert_eq!(hot.size(), vec![3, 30, 6]);
        assert!(max_diff(&dense, &hot) < 1e-5);
    }

    #[test]
    fn features_a_gradient_must_reach_take_the_whole_product() {
        let _torch = crate::torch_serial();
        let (x, _) = features(4);
        let x = x.set_requires_grad(true);
        let f = Features::one_hot(x.shallow_clone(), 5, 12, 4);
        assert!(f.gatherable().is_none());
        let vs = nn::VarStore::new(Device::Cpu);
        let dense = Dense::new(vs.root(), 19, 3, true, Act::Silu);
        dense.forward_features(&f).sum(Kind::Float).backward();
        // The one-hot columns get their gradient too (the straight-through path).
        let g = x.grad().narrow(1, 5, 12);
        assert!(f64::try_from(g.abs().sum(Kind::Float)).unwrap() > 0.0);
    }

    #[test]
    fn without_the_gather_features_are_dense() {
        let _torch = crate::torch_serial();
        set_gather(false);
        let (_, f) = features(4);
        set_gather(true);
        assert!(f.gatherable().is_none());
        assert!(features(4).1.gatherable().is_some());
    }

    #[test]
    #[cfg(debug_assertions)]
    #[should_panic(expected = "not one-hot")]
    fn features_that_are_not_one_hot_are_refused_in_debug_builds() {
        let x = Tensor::randn([4, 19], (Kind::Float, Device::Cpu));
        let _ = Features::one_hot(x, 5, 12, 4);
    }
}
