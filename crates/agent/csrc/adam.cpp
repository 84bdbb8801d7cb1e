// One Adam step over a whole list of parameters in a few libtorch calls: the global
// gradient norm from one `_foreach_norm`, the clip as one `_foreach_mul_`, and the update
// as libtorch's fused Adam (`_fused_adam_`, the kernel behind PyTorch's
// `Adam(fused=True)`), where a loop over the tensors would dispatch about a dozen
// operations per tensor. tch does not bind these list operations; tch's tensors are
// `at::Tensor*`, so they are passed here as arrays of those.

#include <ATen/ATen.h>
#include <ATen/core/grad_mode.h>

#include <cstring>
#include <string>
#include <vector>

namespace {

std::vector<at::Tensor> list(at::Tensor* const* ts, size_t n) {
  std::vector<at::Tensor> v;
  v.reserve(n);
  for (size_t i = 0; i < n; ++i) v.push_back(*ts[i]);
  return v;
}

void write_error(const std::exception& e, char* error, size_t len) {
  if (len == 0) return;
  std::string what = e.what();
  size_t n = std::min(len - 1, what.size());
  std::memcpy(error, what.data(), n);
  error[n] = 0;
}

}  // namespace

extern "C" {

// The global L2 norm of `grads` (before clipping), or -1 with `error` filled where libtorch
// refused. Gradients above `clip` are scaled down to it in place; then the parameters,
// first and second moments take one Adam step number `step` (counted from 1).
double indrive_adam_step(at::Tensor* const* params, at::Tensor* const* grads,
                         at::Tensor* const* m, at::Tensor* const* v, size_t n, int64_t step,
                         double lr, double beta1, double beta2, double eps, double clip,
                         char* error, size_t error_len) {
  try {
    at::NoGradGuard no_grad;
    auto p = list(params, n), g = list(grads, n), ms = list(m, n), vs = list(v, n);
    // The fused kernel walks each tensor's memory in order: a gradient that autograd
    // handed over transposed (the weight of a batched product) is laid out first.
    for (auto& t : g) t = t.contiguous();
    auto norms = at::_foreach_norm(g, 2);
    double norm = at::stack(norms).to(at::kDouble).norm().item<double>();
    // Out of place: autograd may hand two parameters one gradient tensor (a sum passes
    // its gradient on to both terms), which an in-place scale would scale twice.
    if (norm > clip) g = at::_foreach_mul(g, clip / (norm + 1e-6));
    // The step count as the kernel reads it: one scalar tensor per parameter, not
    // incremented by it.
    auto count = at::full({}, static_cast<double>(step), p[0].options().dtype(at::kFloat));
    std::vector<at::Tensor> steps(n, count);
    at::_fused_adam_(p, g, ms, vs, {}, steps, lr, beta1, beta2, 0.0, eps, false, false,
                     std::nullopt, std::nullopt);
    return norm;
  } catch (const std::exception& e) {
    write_error(e, error, error_len);
    return -1.0;
  }
}
}
