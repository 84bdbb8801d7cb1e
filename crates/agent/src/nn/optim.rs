//! Adam with global-norm gradient clipping, over a set of named parameters, with its state
//! (moments and step count) saved and restored exactly.
//!
//! Gradients come from `run_backward` on just this optimiser's parameters, so a loss that
//! flows through other modules (the actor's through the world model) leaves their
//! gradients untouched. The clip is by the global norm over all parameters together, as
//! DreamerV3 does it, not tensor by tensor.

use tch::{Kind, Tensor};

/// A tensor as tch holds it: a pointer to libtorch's `at::Tensor`.
type TensorPtr = *const std::ffi::c_void;

extern "C" {
    /// `csrc/adam.cpp`: the clip by the global norm and one fused Adam step over the
    /// lists; returns the norm before clipping, or -1 with the error written.
    fn indrive_adam_step(
        params: *const TensorPtr,
        grads: *const TensorPtr,
        m: *const TensorPtr,
        v: *const TensorPtr,
        n: usize,
        step: i64,
        lr: f64,
        beta1: f64,
        beta2: f64,
        eps: f64,
        clip: f64,
        error: *mut u8,
        error_len: usize,
    ) -> f64;
}

#[derive(Debug)]
pub struct Adam {
    pub names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    pub steps: i64,
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Largest global gradient norm; larger gradients are scaled down to it.
    pub clip: f64,
}

impl Adam {
    /// An optimiser of `params` (name, tensor), each of which must require gradients.
    pub fn new(params: Vec<(String, Tensor)>, lr: f64, eps: f64, clip: f64) -> Self {
        let (names, params): (Vec<String>, Vec<Tensor>) = params.into_iter().unzip();
        let m = params.iter().map(|p| p.zeros_like()).collect();
        let v = params.iter().map(|p| p.zeros_like()).collect();
        Adam {
            names,
            params,
            m,
            v,
            steps: 0,
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            clip,
        }
    }

    /// Gradients of `loss` for this optimiser's parameters (zeros where unused).
    pub fn gradients(&self, loss: &Tensor, keep_graph: bool) -> Vec<Tensor> {
        let grads = Tensor::run_backward(&[loss], &self.params, keep_graph, false);
        grads
            .into_iter()
            .zip(&self.params)
            .map(|(g, p)| if g.defined() { g } else { p.zeros_like() })
            .collect()
    }

    /// One update from `loss`; returns the global gradient norm before clipping.
    pub fn step(&mut self, loss: &Tensor, keep_graph: bool) -> f64 {
        let grads = self.gradients(loss, keep_graph);
        self.apply(grads)
    }

    /// One update from given gradients; returns their global norm before clipping.
    pub fn apply(&mut self, grads: Vec<Tensor>) -> f64 {
        let _guard = tch::no_grad_guard();
        self.steps += 1;
        let ptrs = |v: &[Tensor]| {
            v.iter()
                .map(|t| t.as_ptr() as TensorPtr)
                .collect::<Vec<_>>()
        };
        let (p, g, m, v) = (
            ptrs(&self.params),
            ptrs(&grads),
            ptrs(&self.m),
            ptrs(&self.v),
        );
        let mut error = [0u8; 512];
        // SAFETY: four arrays of `n` live tensors (held by `self` and `grads` for the
        // call), which the step changes in place; the error buffer's length is passed.
        let norm = unsafe {
            indrive_adam_step(
                p.as_ptr(),
                g.as_ptr(),
                m.as_ptr(),
                v.as_ptr(),
                p.len(),
                self.steps,
                self.lr,
                self.beta1,
                self.beta2,
                self.eps,
                self.clip,
                error.as_mut_ptr(),
                error.len(),
            )
        };
        if norm < 0.0 {
            let end = error.iter().position(|&b| b == 0).unwrap_or(error.len());
            // The parameters are tensors this optimiser made or was given alike; libtorch
            // refuses only what this code got wrong.
            panic!(
                "the Adam step failed: {}",
                String::from_utf8_lossy(&error[..end])
            );
        }
        norm
    }

    /// The state to checkpoint: moments under `prefix.m.NAME`, `prefix.v.NAME`, and the
    /// step count as `prefix.steps`.
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, n) in self.names.iter().enumerate() {
            out.push((format!("{prefix}.m.{n}"), self.m[i].shallow_clone()));
            out.push((format!("{prefix}.v.{n}"), self.v[i].shallow_clone()));
        }
        out.push((format!("{prefix}.steps"), Tensor::from_slice(&[self.steps])));
        out
    }

    /// Restores what `state` saved; every entry must be present with the right shape.
    pub fn load_state(
        &mut self,
        prefix: &str,
        named: &std::collections::HashMap<String, Tensor>,
    ) -> Result<(), String> {
        let _guard = tch::no_grad_guard();
        let get = |k: &str| {
            named
                .get(k)
                .ok_or_else(|| format!("optimizer state {k} is missing"))
        };
        for (i, n) in self.names.iter().enumerate() {
            for (which, slot) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let t = get(&format!("{prefix}.{which}.{n}"))?;
                if t.size() != slot.size() {
                    return Err(format!(
                        "optimizer state {prefix}.{which}.{n} has shape {:?}, expected {:?}",
                        t.size(),
                        slot.size()
                    ));
                }
                *slot = t.to_device(slot.device()).to_kind(slot.kind());
            }
        }
        self.steps =
            i64::try_from(get(&format!("{prefix}.steps"))?.get(0)).map_err(|e| e.to_string())?;
        Ok(())
    }
}

/// sqrt of the sum of squares of every element of every tensor.
pub fn global_norm(tensors: &[Tensor]) -> f64 {
    let mut s = 0.0;
    for t in tensors {
        s += f64::try_from(t.square().sum(Kind::Double)).expect("scalar");
    }
    s.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn param(v: &[f32]) -> Tensor {
        Tensor::from_slice(v).set_requires_grad(true)
    }

    #[test]
    fn a_gradient_laid_out_transposed_steps_as_a_contiguous_one() {
        let _torch = crate::torch_serial();
        // One parameter [2, 3] with the gradient [[1, -2, 3], [-4, 5, -6]], once contiguous,
        // once as the transpose of a [3, 2] tensor (as autograd hands over the weight of
        // a batched product).
        let g = Tensor::from_slice(&[1.0f32, -2.0, 3.0, -4.0, 5.0, -6.0]).reshape([2, 3]);
        let transposed = g.t_copy().contiguous().tr();
        assert!(!transposed.is_contiguous() && transposed.equal(&g));
        let step = |grad: Tensor| {
            let p = Tensor::zeros([2, 3], (Kind::Float, tch::Device::Cpu)).set_requires_grad(true);
            let mut opt = Adam::new(vec![("p".into(), p.shallow_clone())], 0.1, 1e-8, 100.0);
            opt.apply(vec![grad]);
            Vec::<f32>::try_from(p.detach().flatten(0, -1)).unwrap()
        };
        // Adam's first step is -lr times each element's sign.
        let want = [-0.1f32, 0.1, -0.1, 0.1, -0.1, 0.1];
        for got in [step(transposed), step(g)] {
            for (v, w) in got.iter().zip(want) {
                assert!((v - w).abs() < 1e-6, "{got:?}");
            }
        }
    }

    #[test]
    fn global_norm_clipping_scales_all_together() {
        let _torch = crate::torch_serial();
        // Gradients [3] and [4]: global norm 5, clipped to 1 -> [0.6] and [0.8]; with lr 1
        // and Adam's first step the update is the sign... so check the clipped gradients
        // through plain SGD-like moments instead: beta1 = 0, beta2 = 0 makes m/sqrt(v) = 1.
        let a = param(&[0.0]);
        let b = param(&[0.0]);
        let mut opt = Adam::new(
            vec![
                ("a".into(), a.shallow_clone()),
                ("b".into(), b.shallow_clone()),
            ],
            1.0,
            0.0,
            1.0,
        );
        let loss = &a * 3.0 + &b * 4.0;
        let grads = opt.gradients(&loss.sum(Kind::Float), false);
        assert!((global_norm(&grads) - 5.0).abs() < 1e-6);
        let norm = opt.apply(grads);
        assert!((norm - 5.0).abs() < 1e-6);
        // Adam's first update is lr * g_hat / |g_hat| = 1 per element whatever the scale;
        // the clip shows in the moments: m = 0.1 * clipped g.
        let m: Vec<f32> = opt
            .state("o")
            .iter()
            .filter(|(k, _)| k.contains(".m."))
            .map(|(_, t)| f32::try_from(t.get(0)).unwrap())
            .collect();
        assert!(
            (m[0] - 0.06).abs() < 1e-6 && (m[1] - 0.08).abs() < 1e-6,
            "{m:?}"
        );
    }

    #[test]
    fn adam_step_by_hand() {
        let _torch = crate::torch_serial();
        // One step from g = 2 with lr 0.1, eps 0: update = lr * (0.1 g / 0.1) / sqrt(0.001 g^2 / 0.001) = lr.
        let p = param(&[1.0]);
        let mut opt = Adam::new(vec![("p".into(), p.shallow_clone())], 0.1, 0.0, 1000.0);
        opt.step(&(&p * 2.0).sum(Kind::Float), false);
        assert!((f32::try_from(p.get(0)).unwrap() - 0.9).abs() < 1e-6);
        // Second step, same gradient: m_hat = 2, v_hat = 4: again lr.
        opt.step(&(&p * 2.0).sum(Kind::Float), false);
        assert!((f32::try_from(p.get(0)).unwrap() - 0.8).abs() < 1e-6);
    }

    #[test]
    fn minimises_a_quadratic_and_resumes_exactly() {
        let _torch = crate::torch_serial();
        let run = |restore_at: Option<usize>| {
            let p = Tensor::from_slice(&[3.0f32, -2.0]).set_requires_grad(true);
            let mut opt = Adam::new(vec![("p".into(), p.shallow_clone())], 0.05, 1e-8, 100.0);
            let mut saved = None;
            for i in 0..200 {
                if Some(i) == restore_at {
                    // Save, rebuild from scratch, load: the run must continue identically.
                    let state: std::collections::HashMap<String, Tensor> = opt
                        .state("o")
                        .into_iter()
                        .map(|(k, t)| (k, t.copy()))
                        .collect();
                    let values = p.detach().copy();
                    saved = Some((state, values));
                    let (state, values) = saved.as_ref().unwrap();
                    let p2 = values.copy().set_requires_grad(true);
                    let mut o2 =
                        Adam::new(vec![("p".into(), p2.shallow_clone())], 0.05, 1e-8, 100.0);
                    o2.load_state("o", state).unwrap();
                    // Continue with the restored pair.
                    let mut p = p2;
                    let mut opt = o2;
                    for _ in i..200 {
                        let loss = (&p * &p).sum(Kind::Float);
                        opt.step(&loss, false);
                    }
                    p = p.detach();
                    return Vec::<f32>::try_from(p).unwrap();
                }
                let loss = (&p * &p).sum(Kind::Float);
                opt.step(&loss, false);
            }
            let _ = saved;
            Vec::<f32>::try_from(p.detach()).unwrap()
        };
        let straight = run(None);
        assert!(straight.iter().all(|x| x.abs() < 0.05), "{straight:?}");
        assert_eq!(straight, run(Some(77)), "resume changed the result");
        let _ = Device::Cpu;
    }

    #[test]
    fn unused_parameters_get_no_update_and_no_error() {
        let _torch = crate::torch_serial();
        let a = param(&[1.0]);
        let unused = param(&[5.0]);
        let mut opt = Adam::new(
            vec![
                ("a".into(), a.shallow_clone()),
                ("u".into(), unused.shallow_clone()),
            ],
            0.1,
            1e-8,
            100.0,
        );
        opt.step(&(&a * 1.0).sum(Kind::Float), false);
        assert_eq!(f32::try_from(unused.get(0)).unwrap(), 5.0);
    }
}
