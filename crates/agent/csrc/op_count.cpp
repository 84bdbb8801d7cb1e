// Counts the libtorch operations that a stretch of code dispatches, and the floating-point
// work of its matrix products and convolutions, through libtorch's RecordFunction
// callbacks (what PyTorch's profiler is built on). Used by `indrive bench learner`: only
// while a count is open do the callbacks run.

#include <ATen/core/ivalue.h>
#include <ATen/record_function.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <map>
#include <mutex>
#include <string>
#include <vector>

namespace {

std::atomic<int64_t> forward_ops{0};
std::atomic<int64_t> backward_nodes{0};
std::atomic<int64_t> backward_ops{0};
std::atomic<int64_t> forward_flops{0};
std::atomic<int64_t> backward_flops{0};
std::mutex names_lock;
// By name: how many calls, and their wall-clock in nanoseconds.
std::map<std::string, std::pair<int64_t, int64_t>> names;
at::CallbackHandle handle = 0;

// Operations that other operations call are not counted again: a count is of the calls
// that the program (or autograd, running a node's backward) made itself.
// A node's operations count from depth 0 again: backward runs inside the operation that
// started it (aten::_backward).
thread_local int depth = 0;
thread_local int in_backward = 0;
thread_local std::vector<int> depth_before_node;
// Start times and names of the open top-level operations on this thread.
thread_local std::vector<std::pair<std::chrono::steady_clock::time_point, std::string>> open_ops;

std::vector<int64_t> sizes(const c10::IValue& v) {
  if (!v.isTensor()) return {};
  const auto& t = v.toTensor();
  if (!t.defined()) return {};
  auto s = t.sizes();
  return std::vector<int64_t>(s.begin(), s.end());
}

std::vector<int64_t> ints(const c10::IValue& v) {
  if (v.isIntList()) return v.toIntVector();
  return {};
}

int64_t product(const std::vector<int64_t>& s, size_t from = 0) {
  int64_t p = 1;
  for (size_t k = from; k < s.size(); ++k) p *= s[k];
  return p;
}

// The multiply-adds of one convolution (forward), times 2: for a transposed one each input
// element meets the kernel's output channels; otherwise each output element meets the
// kernel's input channels.
int64_t conv_flops(const std::vector<int64_t>& in, const std::vector<int64_t>& w,
                   const std::vector<int64_t>& stride, const std::vector<int64_t>& pad,
                   const std::vector<int64_t>& dil, bool transposed, int64_t groups) {
  if (in.size() < 3 || w.size() != in.size() || groups < 1) return 0;
  int64_t kernel = product(w, 2);
  if (transposed) return 2 * product(in) * (w[1]) * kernel;
  int64_t out = in[0] * w[0];
  for (size_t d = 2; d < in.size(); ++d) {
    size_t j = d - 2;
    int64_t s = j < stride.size() ? stride[j] : 1;
    int64_t p = j < pad.size() ? pad[j] : 0;
    int64_t l = j < dil.size() ? dil[j] : 1;
    out *= (in[d] + 2 * p - l * (w[d] - 1) - 1) / s + 1;
  }
  return 2 * out * w[1] * kernel;
}

bool has_flops(const char* name) {
  for (const char* n : {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm",
                        "aten::convolution", "aten::convolution_backward"}) {
    if (std::strcmp(name, n) == 0) return true;
  }
  return false;
}

int64_t flops_of(const at::RecordFunction& fn) {
  const char* name = fn.name();
  if (!fn.needsInputs() || !has_flops(name)) return 0;
  auto in = fn.inputs();
  if (std::strcmp(name, "aten::mm") == 0 && in.size() >= 2) {
    auto a = sizes(in[0]), b = sizes(in[1]);
    if (a.size() == 2 && b.size() == 2) return 2 * a[0] * a[1] * b[1];
  } else if (std::strcmp(name, "aten::addmm") == 0 && in.size() >= 3) {
    auto a = sizes(in[1]), b = sizes(in[2]);
    if (a.size() == 2 && b.size() == 2) return 2 * a[0] * a[1] * b[1];
  } else if (std::strcmp(name, "aten::bmm") == 0 && in.size() >= 2) {
    auto a = sizes(in[0]), b = sizes(in[1]);
    if (a.size() == 3 && b.size() == 3) return 2 * a[0] * a[1] * a[2] * b[2];
  } else if (std::strcmp(name, "aten::baddbmm") == 0 && in.size() >= 3) {
    auto a = sizes(in[1]), b = sizes(in[2]);
    if (a.size() == 3 && b.size() == 3) return 2 * a[0] * a[1] * a[2] * b[2];
  } else if (std::strcmp(name, "aten::convolution") == 0 && in.size() >= 9) {
    // (input, weight, bias, stride, padding, dilation, transposed, output_padding, groups)
    return conv_flops(sizes(in[0]), sizes(in[1]), ints(in[3]), ints(in[4]), ints(in[5]),
                      in[6].isBool() && in[6].toBool(), in[8].isInt() ? in[8].toInt() : 1);
  } else if (std::strcmp(name, "aten::convolution_backward") == 0 && in.size() >= 11) {
    // (grad_output, input, weight, bias_sizes, stride, padding, dilation, transposed,
    //  output_padding, groups, output_mask): each gradient asked for costs one forward.
    int64_t one = conv_flops(sizes(in[1]), sizes(in[2]), ints(in[4]), ints(in[5]),
                             ints(in[6]), in[7].isBool() && in[7].toBool(),
                             in[9].isInt() ? in[9].toInt() : 1);
    int64_t asked = 0;
    if (in[10].isBoolList()) {
      auto mask = in[10].toBoolList();
      if (mask.size() >= 2) asked = int64_t(mask.get(0)) + int64_t(mask.get(1));
    }
    return one * asked;
  }
  return 0;
}

std::unique_ptr<at::ObserverContext> on_start(const at::RecordFunction& fn) {
  if (fn.scope() == at::RecordScope::BACKWARD_FUNCTION) {
    backward_nodes++;
    in_backward++;
    depth_before_node.push_back(depth);
    depth = 0;
    return nullptr;
  }
  int64_t f = 0;
  try {
    f = flops_of(fn);
  } catch (...) {
    // An operation whose inputs were not recorded: its work is not counted.
  }
  if (in_backward) {
    backward_flops += f;
  } else {
    forward_flops += f;
  }
  if (depth == 0) {
    (in_backward ? backward_ops : forward_ops)++;
    open_ops.emplace_back(std::chrono::steady_clock::now(),
                          std::string(in_backward ? "backward " : "") + fn.name());
  }
  depth++;
  return nullptr;
}

void on_end(const at::RecordFunction& fn, at::ObserverContext*) {
  if (fn.scope() == at::RecordScope::BACKWARD_FUNCTION) {
    in_backward--;
    if (!depth_before_node.empty()) {
      depth = depth_before_node.back();
      depth_before_node.pop_back();
    }
  } else {
    depth--;
    if (depth == 0 && !open_ops.empty()) {
      auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                    std::chrono::steady_clock::now() - open_ops.back().first)
                    .count();
      std::lock_guard<std::mutex> g(names_lock);
      auto& e = names[open_ops.back().second];
      e.first++;
      e.second += ns;
      open_ops.pop_back();
    }
  }
}

}  // namespace

extern "C" {

// Starts counting from zero (registering the callbacks the first time). Returns 0, or 1
// where libtorch refused the callbacks.
int indrive_ops_open() {
  try {
    forward_ops = 0;
    backward_nodes = 0;
    backward_ops = 0;
    forward_flops = 0;
    backward_flops = 0;
    {
      std::lock_guard<std::mutex> g(names_lock);
      names.clear();
    }
    if (handle == 0) {
      handle = at::addGlobalCallback(
          at::RecordFunctionCallback(on_start, on_end)
              .needsInputs(true)
              .scopes({at::RecordScope::FUNCTION, at::RecordScope::BACKWARD_FUNCTION}));
    }
    return 0;
  } catch (...) {
    return 1;
  }
}

// Stops counting; the counts stay readable until the next open.
void indrive_ops_close() {
  if (handle != 0) {
    at::removeCallback(handle);
    handle = 0;
  }
}

// out[0..5]: forward operations, backward nodes, operations run by backward nodes, and the
// floating-point operations of products and convolutions in the forward and the backward.
void indrive_ops_read(int64_t* out) {
  out[0] = forward_ops;
  out[1] = backward_nodes;
  out[2] = backward_ops;
  out[3] = forward_flops;
  out[4] = backward_flops;
}

// The counted operations by name, "count\tnanoseconds\tname\n" per line, the most time
// first, into
// `buf` (at most `len` bytes with the final 0). Returns the bytes the whole text needs.
size_t indrive_ops_names(char* buf, size_t len) {
  std::vector<std::pair<std::pair<int64_t, int64_t>, std::string>> v;
  {
    std::lock_guard<std::mutex> g(names_lock);
    for (const auto& kv : names) v.emplace_back(kv.second, kv.first);
  }
  std::sort(v.begin(), v.end(), [](const auto& a, const auto& b) {
    return a.first.second != b.first.second ? a.first.second > b.first.second
                                            : a.second < b.second;
  });
  std::string text;
  for (const auto& p : v) {
    text += std::to_string(p.first.first) + "\t" + std::to_string(p.first.second) + "\t" +
            p.second + "\n";
  }
  if (len > 0) {
    size_t n = std::min(len - 1, text.size());
    std::memcpy(buf, text.data(), n);
    buf[n] = 0;
  }
  return text.size() + 1;
}
}
