//! Where an update's time goes: the wall-clock of each named part, and on request the
//! libtorch operations each part dispatches and the floating-point work of its products
//! and convolutions (counted by `csrc/op_count.cpp` through libtorch's RecordFunction).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::time::Instant;

extern "C" {
    fn indrive_ops_open() -> i32;
    fn indrive_ops_close();
    fn indrive_ops_read(out: *mut i64);
    fn indrive_ops_names(buf: *mut u8, len: usize) -> usize;
}

/// What a stretch of code dispatched to libtorch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct OpCount {
    /// Operations the code called itself (not those they call in turn).
    pub forward_ops: i64,
    /// Autograd nodes that backward passes ran.
    pub backward_nodes: i64,
    /// Operations those nodes called.
    pub backward_ops: i64,
    /// Floating-point operations of matrix products and convolutions (a multiply-add is 2).
    pub forward_flops: i64,
    pub backward_flops: i64,
}

impl OpCount {
    pub fn ops(&self) -> i64 {
        self.forward_ops + self.backward_nodes + self.backward_ops
    }
    pub fn flops(&self) -> i64 {
        self.forward_flops + self.backward_flops
    }
    fn read() -> OpCount {
        let mut v = [0i64; 5];
        // SAFETY: the counter writes exactly five values.
        unsafe { indrive_ops_read(v.as_mut_ptr()) };
        OpCount {
            forward_ops: v[0],
            backward_nodes: v[1],
            backward_ops: v[2],
            forward_flops: v[3],
            backward_flops: v[4],
        }
    }
    fn minus(&self, o: &OpCount) -> OpCount {
        OpCount {
            forward_ops: self.forward_ops - o.forward_ops,
            backward_nodes: self.backward_nodes - o.backward_nodes,
            backward_ops: self.backward_ops - o.backward_ops,
            forward_flops: self.forward_flops - o.forward_flops,
            backward_flops: self.backward_flops - o.backward_flops,
        }
    }
}

thread_local! {
    /// The parts counted so far while `count` runs on this thread; None otherwise.
    static PARTS: RefCell<Option<Vec<(String, OpCount)>>> = const { RefCell::new(None) };
}

/// Runs `f` with every libtorch operation counted, and returns what it dispatched in all,
/// what each `part` inside it dispatched, and the operations by name, the most time first.
/// Counting slows every operation: time apart from it. Operations on other threads count
/// too; run with one intra-op thread so that none are counted twice.
pub fn count<T>(f: impl FnOnce() -> T) -> anyhow::Result<(T, Counted)> {
    // SAFETY: plain C functions over the counter's own state.
    if unsafe { indrive_ops_open() } != 0 {
        anyhow::bail!("libtorch refused the operation counter's callbacks");
    }
    PARTS.with(|p| *p.borrow_mut() = Some(Vec::new()));
    let out = f();
    unsafe { indrive_ops_close() };
    let total = OpCount::read();
    let parts = PARTS.with(|p| p.borrow_mut().take()).unwrap_or_default();
    let mut buf = vec![0u8; 1 << 16];
    let need = unsafe { indrive_ops_names(buf.as_mut_ptr(), buf.len()) };
    if need > buf.len() {
        buf = vec![0u8; need];
        unsafe { indrive_ops_names(buf.as_mut_ptr(), buf.len()) };
    }
    let text = String::from_utf8_lossy(&buf[..need.saturating_sub(1).min(buf.len())]);
    let by_name = text
        .lines()
        .filter_map(|l| {
            let mut f = l.splitn(3, '\t');
            let (n, ns, name) = (f.next()?, f.next()?, f.next()?);
            Some(ByName {
                name: name.to_string(),
                calls: n.parse().ok()?,
                ms: ns.parse::<f64>().ok()? / 1e6,
            })
        })
        .collect();
    Ok((
        out,
        Counted {
            total,
            parts,
            by_name,
        },
    ))
}

/// What `count` found.
#[derive(Debug, Clone)]
pub struct Counted {
    pub total: OpCount,
    pub parts: Vec<(String, OpCount)>,
    pub by_name: Vec<ByName>,
}

/// The calls of one operation (named "backward NAME" where an autograd node called it),
/// and their wall-clock under counting; `aten::_backward` holds whole backward passes.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ByName {
    pub name: String,
    pub calls: i64,
    pub ms: f64,
}

/// Runs `f` as the part `name` of an update: its wall-clock goes into `metrics` as
/// `time/NAME_ms`, and inside `count` its operations are recorded apart.
pub fn part<T>(name: &str, metrics: &mut BTreeMap<String, f64>, f: impl FnOnce() -> T) -> T {
    let counting = PARTS.with(|p| p.borrow().is_some());
    let before = counting.then(OpCount::read);
    let clock = Instant::now();
    let out = f();
    metrics.insert(
        format!("time/{name}_ms"),
        clock.elapsed().as_secs_f64() * 1e3,
    );
    if let Some(before) = before {
        let ops = OpCount::read().minus(&before);
        PARTS.with(|p| {
            if let Some(v) = p.borrow_mut().as_mut() {
                v.push((name.to_string(), ops));
            }
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, Tensor};

    #[test]
    fn a_product_and_a_convolution_count_as_computed_by_hand() {
        let _torch = crate::torch_serial();
        let threads = tch::get_num_threads();
        tch::set_num_threads(1);
        let o = (Kind::Float, Device::Cpu);
        let a = Tensor::randn([8, 16], o).set_requires_grad(true);
        let b = Tensor::randn([16, 4], o);
        let x = Tensor::randn([2, 3, 8, 8], o);
        let w = Tensor::randn([5, 3, 4, 4], o).set_requires_grad(true);
        let mut m = BTreeMap::new();
        let (_, c) = count(|| {
            let y = part("product", &mut m, || a.mm(&b));
            // Kernel 4, stride 2, padding 1: a 4 x 4 output of 5 channels per image.
            let z = part("convolution", &mut m, || {
                x.conv2d::<Tensor>(&w, None, [2, 2], [1, 1], [1, 1], 1)
            });
            part("backward", &mut m, || {
                (y.sum(Kind::Float) + z.sum(Kind::Float)).backward()
            });
        })
        .unwrap();
        tch::set_num_threads(threads);
        let parts: BTreeMap<_, _> = c.parts.iter().cloned().collect();
        // 8 x 16 by 16 x 4: 512 multiply-adds.
        assert_eq!(parts["product"].forward_flops, 2 * 8 * 16 * 4);
        assert_eq!(parts["product"].forward_ops, 1);
        // 2 images x 5 channels x 16 places, each 3 x 4 x 4 multiply-adds.
        let conv = 2 * (2 * 5 * 16) * (3 * 4 * 4);
        assert_eq!(parts["convolution"].forward_flops, conv);
        // Backward: the product's gradient for a (8 x 4 by 4 x 16), the convolution's for
        // its weight only (x needs none): one forward's work each.
        let back = parts["backward"];
        assert_eq!(back.backward_flops, 2 * 8 * 4 * 16 + conv);
        assert!(back.backward_nodes >= 2, "{back:?}");
        // Each gradient's product is an operation that a node called.
        assert!(back.backward_ops >= 2, "{back:?}");
        assert!(c
            .by_name
            .iter()
            .any(|o| o.name == "backward aten::mm" && o.calls >= 1));
        assert!(c.total.ops() >= back.backward_nodes + 3);
        assert!(c
            .by_name
            .iter()
            .any(|o| o.name == "aten::mm" && o.calls == 1 && o.ms > 0.0));
        assert!(m.contains_key("time/product_ms"));
        // Outside a count, parts are timed and nothing is recorded.
        let mut m = BTreeMap::new();
        let _ = part("alone", &mut m, || a.mm(&b));
        assert!(m["time/alone_ms"] >= 0.0);
    }
}
