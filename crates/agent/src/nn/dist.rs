//! Distributions as DreamerV3 uses them.

use tch::{Kind, Tensor};

/// sign(x) ln(1 + |x|): compresses large magnitudes, keeps small ones.
pub fn symlog(x: &Tensor) -> Tensor {
    x.sign() * (x.abs() + 1.0).log()
}

/// The inverse of symlog: sign(x) (exp(|x|) - 1).
pub fn symexp(x: &Tensor) -> Tensor {
    x.sign() * (x.abs().exp() - 1.0)
}

/// Two-hot encoding over bins evenly spaced in symlog space: a scalar target becomes
/// weights on the two bins around it, so a categorical head can regress it.
#[derive(Debug)]
pub struct TwoHot {
    /// Bin centres in symlog space, ascending.
    pub bins: Tensor,
    n: i64,
    lo: f64,
    hi: f64,
}

impl TwoHot {
    /// `n` bins on [lo, hi] (DreamerV3: 255 on [-20, 20]).
    pub fn new(n: i64, lo: f64, hi: f64, device: tch::Device) -> Self {
        TwoHot {
            bins: Tensor::linspace(lo, hi, n, (Kind::Float, device)),
            n,
            lo,
            hi,
        }
    }

    pub fn bins(&self) -> i64 {
        self.n
    }

    /// Weights over the bins for targets `x` (raw values, symlog applied here): shape
    /// x.shape + [n].
    pub fn encode(&self, x: &Tensor) -> Tensor {
        let y = symlog(x).clamp(self.lo, self.hi);
        let step = (self.hi - self.lo) / (self.n - 1) as f64;
        // Index of the bin at or below y, and the share of the one above.
        let pos = (&y - self.lo) / step;
        let below = pos.floor().clamp(0.0, (self.n - 2) as f64);
        let frac = (&pos - &below).clamp(0.0, 1.0).unsqueeze(-1);
        let below = below.to_kind(Kind::Int64);
        let lo_hot = below.onehot(self.n);
        let hi_hot = (&below + 1).onehot(self.n);
        lo_hot * (1.0 - &frac) + hi_hot * frac
    }

    /// The expected value of logits over the bins, mapped back by symexp.
    pub fn mean(&self, logits: &Tensor) -> Tensor {
        let probs = logits.softmax(-1, Kind::Float);
        symexp(&(probs * &self.bins).sum_dim_intlist(-1, false, Kind::Float))
    }

    /// Cross-entropy of logits against the two-hot encoding of targets `x`.
    pub fn loss(&self, logits: &Tensor, x: &Tensor) -> Tensor {
        let target = self.encode(x).detach();
        -(target * logits.log_softmax(-1, Kind::Float)).sum_dim_intlist(-1, false, Kind::Float)
    }
}

/// Groups of one-hot categoricals (the RSSM's stochastic state), with a uniform mix.
/// Shapes: logits [..., groups, classes].
#[derive(Debug)]
pub struct OneHot {
    pub probs: Tensor,
    pub log_probs: Tensor,
}

impl OneHot {
    /// probs = (1 - unimix) softmax(logits) + unimix / classes.
    pub fn new(logits: &Tensor, unimix: f64) -> Self {
        let classes = *logits.size().last().expect("logits have a class dimension") as f64;
        let mut probs = logits.softmax(-1, Kind::Float);
        if unimix > 0.0 {
            probs = probs * (1.0 - unimix) + unimix / classes;
        }
        let log_probs = probs.log();
        OneHot { probs, log_probs }
    }

    /// A one-hot sample whose gradient is that of the probabilities (straight-through).
    /// Its value is exactly 0 and 1: p - sg(p) is exactly 0, where (one-hot + p) - sg(p)
    /// would leave the hot entry a rounding away from 1, and the layers that gather over
    /// the state (`nn::features`) take its entries as exactly 0 and 1.
    pub fn sample(&self) -> Tensor {
        self.sample_hard() + (&self.probs - self.probs.detach())
    }

    /// A one-hot sample, exactly 0 and 1, with no gradient.
    pub fn sample_hard(&self) -> Tensor {
        let size = self.probs.size();
        let classes = *size.last().unwrap();
        let flat = self.probs.detach().reshape([-1, classes]);
        // Inverse CDF: the class is the number of cumulative probabilities below a uniform
        // draw. libtorch's multinomial draws an exponential per class (a log each) and
        // took about 6% of a cpu-preset update; this is a cumsum and a comparison.
        let cdf = flat.cumsum(-1, Kind::Float);
        let u = Tensor::rand([flat.size()[0], 1], (Kind::Float, flat.device()));
        let idx = cdf
            .lt_tensor(&u)
            .sum_dim_intlist(-1, false, Kind::Int64)
            .clamp_max(classes - 1);
        idx.onehot(classes)
            .to_kind(self.probs.kind())
            .reshape(size.as_slice())
    }

    /// The most likely class of each group, one-hot (exactly, as `sample`), with
    /// straight-through gradient.
    pub fn mode(&self) -> Tensor {
        self.mode_hard() + (&self.probs - self.probs.detach())
    }

    /// The most likely class of each group, one-hot, exactly 0 and 1, with no gradient.
    pub fn mode_hard(&self) -> Tensor {
        let classes = *self.probs.size().last().unwrap();
        self.probs
            .argmax(-1, false)
            .onehot(classes)
            .to_kind(self.probs.kind())
    }

    /// Entropy summed over groups.
    pub fn entropy(&self) -> Tensor {
        -(&self.probs * &self.log_probs).sum_dim_intlist([-1, -2].as_slice(), false, Kind::Float)
    }
}

/// KL(p || q) of two grouped categoricals, summed over groups.
pub fn kl(p: &OneHot, q: &OneHot) -> Tensor {
    (&p.probs * (&p.log_probs - &q.log_probs)).sum_dim_intlist(
        [-1, -2].as_slice(),
        false,
        Kind::Float,
    )
}

/// The world model's KL terms (DreamerV3): dynamics KL(sg(post) || prior) and
/// representation KL(post || sg(prior)), each summed over groups and clipped below at
/// `free` nats per step, then averaged. Returns (dyn, rep) losses.
pub fn kl_losses(
    post_logits: &Tensor,
    prior_logits: &Tensor,
    unimix: f64,
    free: f64,
) -> (Tensor, Tensor) {
    let post = OneHot::new(post_logits, unimix);
    let prior = OneHot::new(prior_logits, unimix);
    let post_sg = OneHot::new(&post_logits.detach(), unimix);
    let prior_sg = OneHot::new(&prior_logits.detach(), unimix);
    let dyn_ = kl(&post_sg, &prior).clamp_min(free).mean(Kind::Float);
    let rep = kl(&post, &prior_sg).clamp_min(free).mean(Kind::Float);
    (dyn_, rep)
}

/// The actor's bounded normal: mean tanh(x), std (max - min) sigmoid(raw + 2) + min.
#[derive(Debug)]
pub struct BoundedNormal {
    pub mean: Tensor,
    pub std: Tensor,
}

impl BoundedNormal {
    pub fn new(mean_raw: &Tensor, std_raw: &Tensor, min_std: f64, max_std: f64) -> Self {
        BoundedNormal {
            mean: mean_raw.tanh(),
            std: (std_raw + 2.0).sigmoid() * (max_std - min_std) + min_std,
        }
    }

    /// A reparameterised sample (gradients flow to mean and std).
    pub fn rsample(&self) -> Tensor {
        &self.mean + &self.std * self.mean.randn_like()
    }

    /// Log density summed over action dimensions.
    pub fn log_prob(&self, x: &Tensor) -> Tensor {
        self.log_prob_dims(x)
            .sum_dim_intlist(-1, false, Kind::Float)
    }

    /// Log density of each action dimension [N, A].
    pub fn log_prob_dims(&self, x: &Tensor) -> Tensor {
        let z = (x - &self.mean) / &self.std;
        -(&z * &z) * 0.5 - self.std.log() - 0.5 * (2.0 * std::f64::consts::PI).ln()
    }

    /// Entropy summed over action dimensions.
    pub fn entropy(&self) -> Tensor {
        self.entropy_dims().sum_dim_intlist(-1, false, Kind::Float)
    }

    /// Entropy of each action dimension [N, A].
    pub fn entropy_dims(&self) -> Tensor {
        self.std.log() + 0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln()
    }
}

/// The actor's binned policy: one categorical per action dimension over fixed values
/// (CarDreamer's driving actions are such a grid of steers and accelerations), each with
/// a uniform mix. An action is the vector of the chosen values, so the world model, the
/// replay and the world see the same kind of action as from the bounded normal.
#[derive(Debug)]
pub struct Binned {
    /// Per dimension: probabilities as [N, 1, K_d] (one group each).
    dims: Vec<OneHot>,
    /// Per dimension: the values [K_d], ascending.
    values: Vec<Tensor>,
}

impl Binned {
    /// `logits` [N, sum K_d], split in the order of `values`.
    pub fn new(logits: &Tensor, values: &[Tensor], unimix: f64) -> Self {
        let sizes: Vec<i64> = values.iter().map(|v| v.size()[0]).collect();
        let dims = logits
            .split_with_sizes(sizes.as_slice(), -1)
            .iter()
            .map(|l| OneHot::new(&l.unsqueeze(-2), unimix))
            .collect();
        Binned {
            dims,
            values: values.iter().map(|v| v.shallow_clone()).collect(),
        }
    }

    /// The values picked by exact one-hot `hots` [N, 1, K_d], plus (ev - sg(ev)) for the
    /// expected value ev: zero in the forward pass (a value minus itself), and ev's
    /// gradient in the backward one (straight-through). Adding the gradient path to the
    /// one-hot instead, as `OneHot::sample` does, would leave values off by a rounding
    /// (0.49999997 for 0.5), and the replay and `snap` would then disagree.
    fn to_values(&self, hots: Vec<Tensor>) -> Tensor {
        let cols: Vec<Tensor> = hots
            .iter()
            .zip(&self.dims)
            .zip(&self.values)
            .map(|((h, dist), v)| {
                let ev = pick(&dist.probs, v);
                pick(h, v) + (&ev - ev.detach())
            })
            .collect();
        Tensor::cat(&cols, -1)
    }

    /// A sample [N, A]; its gradient reaches the probabilities (straight-through).
    pub fn rsample(&self) -> Tensor {
        self.to_values(self.dims.iter().map(OneHot::sample_hard).collect())
    }

    /// A sample [N, A] with no gradient path: `rsample`'s values from the same draws,
    /// without its straight-through term.
    pub fn sample(&self) -> Tensor {
        let cols: Vec<Tensor> = self
            .dims
            .iter()
            .zip(&self.values)
            .map(|(dist, v)| pick(&dist.sample_hard(), v))
            .collect();
        Tensor::cat(&cols, -1)
    }

    /// The most likely value of each dimension [N, A].
    pub fn mode(&self) -> Tensor {
        self.to_values(self.dims.iter().map(OneHot::mode_hard).collect())
    }

    /// Log-probability of actions [N, A], each dimension read as its nearest value.
    pub fn log_prob(&self, a: &Tensor) -> Tensor {
        self.log_prob_dims(a)
            .sum_dim_intlist(-1, false, Kind::Float)
    }

    /// Log-probability of each dimension's nearest value [N, A].
    pub fn log_prob_dims(&self, a: &Tensor) -> Tensor {
        let cols: Vec<Tensor> = self
            .dims
            .iter()
            .zip(&self.values)
            .enumerate()
            .map(|(d, (dist, v))| {
                let lp = dist.log_probs.squeeze_dim(-2);
                lp.gather(-1, &nearest(v, a, d), false)
            })
            .collect();
        Tensor::cat(&cols, -1)
    }

    /// Entropy summed over action dimensions [N].
    pub fn entropy(&self) -> Tensor {
        sum_over_dims(self.dims.iter().map(OneHot::entropy))
    }

    /// Probabilities of dimension `d`'s values [N, K_d].
    pub fn probs_of(&self, d: usize) -> Tensor {
        self.dims[d].probs.squeeze_dim(-2)
    }

    /// Log-probabilities of dimension `d`'s values [N, K_d].
    pub fn log_probs_of(&self, d: usize) -> Tensor {
        self.dims[d].log_probs.squeeze_dim(-2)
    }

    /// Entropy of each action dimension [N, A].
    pub fn entropy_dims(&self) -> Tensor {
        let cols: Vec<Tensor> = self
            .dims
            .iter()
            .map(|d| d.entropy().unsqueeze(-1))
            .collect();
        Tensor::cat(&cols, -1)
    }

    /// Actions [N, A] moved to the nearest value of each dimension.
    pub fn snap(values: &[Tensor], a: &Tensor) -> Tensor {
        let cols: Vec<Tensor> = values
            .iter()
            .enumerate()
            .map(|(d, v)| v.take(&nearest(v, a, d)))
            .collect();
        Tensor::cat(&cols, -1)
    }
}

/// The value [N, 1] that weights `w` [N, 1, K] put on values `v` [K]: the chosen one where
/// `w` is one-hot.
fn pick(w: &Tensor, v: &Tensor) -> Tensor {
    (w.squeeze_dim(-2) * v).sum_dim_intlist(-1, true, Kind::Float)
}

/// The index [N, 1] of the value in `v` [K] nearest to dimension `d` of actions `a` [N, A].
fn nearest(v: &Tensor, a: &Tensor, d: usize) -> Tensor {
    let x = a.select(-1, d as i64).unsqueeze(-1);
    (x - v).abs().argmin(-1, true)
}

/// The sum of per-dimension terms [N].
fn sum_over_dims(terms: impl Iterator<Item = Tensor>) -> Tensor {
    terms
        .reduce(|acc, t| acc + t)
        .expect("at least one action dimension")
}

/// Bernoulli continue flag from a logit: loss is binary cross-entropy to the target.
pub fn bernoulli_loss(logits: &Tensor, target: &Tensor) -> Tensor {
    logits.binary_cross_entropy_with_logits::<Tensor>(target, None, None, tch::Reduction::None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }

    fn close(a: &Tensor, b: &[f32], tol: f64) {
        let a: Vec<f32> = Vec::<f32>::try_from(a.flatten(0, -1)).unwrap();
        assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() as f64 <= tol, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn symlog_hand_values_and_inverse() {
        let _torch = crate::torch_serial();
        let e = std::f32::consts::E;
        close(
            &symlog(&t(&[0.0, e - 1.0, -(e * e - 1.0)])),
            &[0.0, 1.0, -2.0],
            1e-6,
        );
        let x = t(&[-1000.0, -3.5, 0.0, 0.25, 77.0]);
        close(
            &symexp(&symlog(&x)),
            &[-1000.0, -3.5, 0.0, 0.25, 77.0],
            1e-3,
        );
    }

    /// Steer over [-1, 0, 1] with probabilities [1/4, 1/2, 1/4]; acceleration over
    /// [-0.5, 0.5] with [1/4, 3/4].
    fn binned(unimix: f64) -> (Binned, Tensor, Vec<Tensor>) {
        let (l2, l3) = (2f32.ln(), 3f32.ln());
        let logits = t(&[0.0, l2, 0.0, 0.0, l3])
            .unsqueeze(0)
            .set_requires_grad(true);
        let values = vec![t(&[-1.0, 0.0, 1.0]), t(&[-0.5, 0.5])];
        (Binned::new(&logits, &values, unimix), logits, values)
    }

    #[test]
    fn binned_policy_hand_values() {
        let _torch = crate::torch_serial();
        let (d, _, values) = binned(0.0);
        // Each dimension read as its nearest value: 0.1 -> 0, 0.4 -> 0.5.
        let lp = d.log_prob(&t(&[0.1, 0.4]).unsqueeze(0));
        close(&lp, &[0.5f32.ln() + 0.75f32.ln()], 1e-6);
        let lp = d.log_prob(&t(&[-0.9, -0.2]).unsqueeze(0));
        close(&lp, &[0.25f32.ln() + 0.25f32.ln()], 1e-6);
        let h = |p: &[f32]| -p.iter().map(|x| x * x.ln()).sum::<f32>();
        close(
            &d.entropy(),
            &[h(&[0.25, 0.5, 0.25]) + h(&[0.25, 0.75])],
            1e-6,
        );
        close(
            &d.entropy_dims(),
            &[h(&[0.25, 0.5, 0.25]), h(&[0.25, 0.75])],
            1e-6,
        );
        close(&d.mode(), &[0.0, 0.5], 0.0);
        close(
            &Binned::snap(&values, &t(&[0.4, -0.3, 0.6, 0.01]).reshape([2, 2])),
            &[0.0, -0.5, 1.0, 0.5],
            0.0,
        );
        // A 1% uniform mix: (1 - 0.01) p + 0.01 / K.
        let (d, _, _) = binned(0.01);
        let lp = d.log_prob(&t(&[1.0, -0.5]).unsqueeze(0));
        let want = (0.99f32 * 0.25 + 0.01 / 3.0).ln() + (0.99f32 * 0.25 + 0.005).ln();
        close(&lp, &[want], 1e-6);
    }

    #[test]
    fn binned_samples_follow_the_probabilities_and_pass_the_gradient_straight_through() {
        let _torch = crate::torch_serial();
        tch::manual_seed(11);
        let (l2, l3) = (2f32.ln(), 3f32.ln());
        let logits = t(&[0.0, l2, 0.0, 0.0, l3]).unsqueeze(0).repeat([20_000, 1]);
        let values = vec![t(&[-1.0, 0.0, 1.0]), t(&[-0.5, 0.5])];
        let a = Binned::new(&logits, &values, 0.0).rsample();
        let share = |d: i64, v: f64| {
            f64::try_from(a.select(-1, d).eq(v).to_kind(Kind::Float).mean(Kind::Float)).unwrap()
        };
        for (d, v, p) in [
            (0, -1.0, 0.25),
            (0, 0.0, 0.5),
            (0, 1.0, 0.25),
            (1, 0.5, 0.75),
        ] {
            assert!(
                (share(d, v) - p).abs() < 0.015,
                "dim {d} value {v}: {}",
                share(d, v)
            );
        }
        // The gradient of a sample is that of its expected value: d/dl_k of sum_k p_k v_k
        // = p_k (v_k - E[v]). Steer: E = 0, so p_k v_k = [-1/4, 0, 1/4]; acceleration:
        // E = 1/4, so [1/4 (-3/4), 3/4 (1/4)].
        let (d, logits, _) = binned(0.0);
        d.rsample().sum(Kind::Float).backward();
        close(&logits.grad(), &[-0.25, 0.0, 0.25, -0.1875, 0.1875], 1e-6);
    }

    #[test]
    fn binned_sample_is_rsample_without_its_gradient_path() {
        let _torch = crate::torch_serial();
        let (d, logits, values) = binned(0.01);
        let many = Binned::new(&logits.repeat([500, 1]), &values, 0.01);
        for d in [&d, &many] {
            tch::manual_seed(21);
            let r = d.rsample();
            tch::manual_seed(21);
            let s = d.sample();
            assert!(r.requires_grad() && !s.requires_grad());
            assert!(s.equal(&r.detach()), "{s:?} against {r:?}");
        }
    }

    #[test]
    fn twohot_weights_and_expected_value() {
        let _torch = crate::torch_serial();
        // 5 bins on [-2, 2]: -2, -1, 0, 1, 2 in symlog space.
        let th = TwoHot::new(5, -2.0, 2.0, Device::Cpu);
        // symlog(e^0.5 - 1) = 0.5: half on bin 0 (index 2), half on bin 1 (index 3).
        let x = t(&[(0.5f32).exp() - 1.0, 0.0, 1000.0]);
        let w = th.encode(&x);
        close(&w.get(0), &[0.0, 0.0, 0.5, 0.5, 0.0], 1e-6);
        close(&w.get(1), &[0.0, 0.0, 1.0, 0.0, 0.0], 1e-6);
        // Beyond the last bin: all weight on it.
        close(&w.get(2), &[0.0, 0.0, 0.0, 0.0, 1.0], 1e-6);
        // The expected value of logits equal to log(weights) gives x back.
        let logits = (w.get(0) + 1e-12).log();
        close(&th.mean(&logits), &[(0.5f32).exp() - 1.0], 1e-5);
        // The DreamerV3 bins: 255 on [-20, 20] reproduce any value in range.
        let th = TwoHot::new(255, -20.0, 20.0, Device::Cpu);
        let x = t(&[-12.3, 0.0, 0.7, 4321.0]);
        let logits = (th.encode(&x) + 1e-12).log();
        close(&th.mean(&logits), &[-12.3, 0.0, 0.7, 4321.0], 4321.0 * 1e-4);
    }

    #[test]
    fn twohot_loss_is_cross_entropy() {
        let _torch = crate::torch_serial();
        let th = TwoHot::new(5, -2.0, 2.0, Device::Cpu);
        let logits = t(&[0.0, 0.0, 0.0, 0.0, 0.0]).unsqueeze(0);
        // Uniform logits: -sum w log(1/5) = ln 5 for any target weights.
        close(&th.loss(&logits, &t(&[0.3])), &[5f32.ln()], 1e-6);
    }

    #[test]
    fn unimix_probabilities_by_hand() {
        let _torch = crate::torch_serial();
        // Logits [0, ln 3]: softmax 0.25 / 0.75; mixed 0.99 * p + 0.005.
        let logits = t(&[0.0, 3f32.ln()]).reshape([1, 1, 2]);
        let d = OneHot::new(&logits, 0.01);
        close(&d.probs, &[0.2525, 0.7475], 1e-6);
        // Entropy of the mixed distribution.
        let h = -(0.2525f32 * 0.2525f32.ln() + 0.7475 * 0.7475f32.ln());
        close(&d.entropy(), &[h], 1e-6);
    }

    #[test]
    fn straight_through_gradient_is_the_probabilities_gradient() {
        let _torch = crate::torch_serial();
        tch::manual_seed(0);
        let logits = Tensor::randn([3, 4, 5], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let w = Tensor::randn([3, 4, 5], (Kind::Float, Device::Cpu));
        let d = OneHot::new(&logits, 0.01);
        let sample = d.sample();
        // The sample is one-hot in value, exactly ...
        let binary = sample.eq(0.0).logical_or(&sample.eq(1.0)).all();
        assert!(bool::try_from(binary).unwrap());
        let sums = sample.sum_dim_intlist(-1, false, Kind::Float);
        assert_eq!(
            Vec::<f32>::try_from(sums.flatten(0, -1)).unwrap(),
            vec![1.0; 12]
        );
        let mode = d.mode();
        assert!(bool::try_from(mode.eq(0.0).logical_or(&mode.eq(1.0)).all()).unwrap());
        // ... and its gradient is exactly that of the probabilities.
        let g1 = Tensor::run_backward(&[(&sample * &w).sum(Kind::Float)], &[&logits], false, false)
            .remove(0);
        let d2 = OneHot::new(&logits, 0.01);
        let g2 = Tensor::run_backward(
            &[(&d2.probs * &w).sum(Kind::Float)],
            &[&logits],
            false,
            false,
        )
        .remove(0);
        assert!(f64::try_from((&g1 - &g2).abs().max()).unwrap() < 1e-6);
        assert!(f64::try_from(g1.abs().sum(Kind::Float)).unwrap() > 1e-3);
    }

    #[test]
    fn samples_follow_the_probabilities() {
        let _torch = crate::torch_serial();
        // Probabilities 0.1 / 0.6 / 0.3 and 0 / 0 / 1 (the last class, where a cumulative
        // sum rounded under 1 must not index past the end), 20,000 draws of each group.
        tch::manual_seed(1);
        let p = t(&[0.1, 0.6, 0.3, 0.0, 0.0, 1.0]).reshape([1, 2, 3]);
        let logits = p.clamp_min(1e-12).log().expand([20_000, 2, 3], false);
        let d = OneHot::new(&logits, 0.0);
        let freq = d.sample().detach().mean_dim(0, false, Kind::Float);
        close(&freq, &[0.1, 0.6, 0.3, 0.0, 0.0, 1.0], 0.012);
    }

    #[test]
    fn kl_free_nats_and_split() {
        let _torch = crate::torch_serial();
        let a = t(&[0.0, 1.0, 2.0, 0.5]).reshape([1, 2, 2]);
        // Identical distributions: KL 0, clipped to 1 nat each.
        let (d, r) = kl_losses(&a, &a, 0.01, 1.0);
        close(&d, &[1.0], 1e-6);
        close(&r, &[1.0], 1e-6);
        // KL by hand for two 2-class groups, no unimix, no free nats.
        let p = t(&[0.0, 0.0]).reshape([1, 1, 2]);
        let q = t(&[0.0, 3f32.ln()]).reshape([1, 1, 2]);
        let (d, r) = kl_losses(&p, &q, 0.0, 0.0);
        let want = 0.5 * (0.5f32 / 0.25).ln() + 0.5 * (0.5f32 / 0.75).ln();
        close(&d, &[want], 1e-6);
        close(&r, &[want], 1e-6);
        // The split: dynamics moves only the prior, representation only the posterior.
        let p = p.set_requires_grad(true);
        let q = q.set_requires_grad(true);
        let (d, _) = kl_losses(&p, &q, 0.0, 0.0);
        let g = Tensor::run_backward(&[d], &[&p, &q], false, true);
        // No path from the dynamics loss to the posterior: no gradient at all.
        assert!(!g[0].defined() || f64::try_from(g[0].abs().sum(Kind::Float)).unwrap() == 0.0);
        assert!(f64::try_from(g[1].abs().sum(Kind::Float)).unwrap() > 0.0);
    }

    #[test]
    fn bounded_normal_by_hand() {
        let _torch = crate::torch_serial();
        let d = BoundedNormal::new(&t(&[0.0, 10.0]), &t(&[0.0, -100.0]), 0.1, 1.0);
        let s0 = 0.9 * (1.0 / (1.0 + (-2.0f32).exp())) + 0.1;
        close(&d.mean, &[0.0, 10f32.tanh()], 1e-6);
        close(&d.std, &[s0, 0.1], 1e-6);
        let lp = -s0.ln() - 0.1f32.ln() - (2.0 * std::f32::consts::PI).ln();
        close(&d.log_prob(&d.mean), &[lp], 1e-5);
    }

    #[test]
    fn bernoulli_loss_by_hand() {
        let _torch = crate::torch_serial();
        // logit 0: p = 0.5, BCE = ln 2 for either target.
        close(
            &bernoulli_loss(&t(&[0.0, 0.0]), &t(&[1.0, 0.0])),
            &[2f32.ln(), 2f32.ln()],
            1e-6,
        );
    }
}
