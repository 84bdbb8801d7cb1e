#!/usr/bin/env python3
"""FLOPs of one sheeprl DreamerV3 gradient step (torch.utils.flop_counter, forward and
backward), the time of its world model and actor-critic parts, and this machine's
matrix-product rate at the shapes such an update uses.
Usage: OMP_NUM_THREADS=2 MKL_NUM_THREADS=2 PY scripts/sheeprl_flops.py small|xs|s
(PY: a Python with sheeprl 0.8.4). It runs ../shared/bench/sheeprl_step_time.py, which
holds the sizes and sheeprl's settings, with its updates wrapped; prints that script's JSON
line, then one of its own. The README's Speed section quotes it."""
import importlib, json, pathlib, runpy, sys, time
import torch
from torch.utils.flop_counter import FlopCounterMode

size = sys.argv[1]
timer = pathlib.Path(__file__).resolve().parents[1] / "../shared/bench/sheeprl_step_time.py"
mod = importlib.import_module("sheeprl.algos.dreamer_v3.dreamer_v3")
out = {"size": size}
calls = []
orig = mod.train
def counted(*a, **k):
    # The third update (after two of warm-up) is counted; the timer script times them all.
    calls.append(None)
    if len(calls) != 3:
        return orig(*a, **k)
    with FlopCounterMode(display=False) as fc:
        r = orig(*a, **k)
    out["gflop_per_update"] = fc.get_total_flops() / 1e9
    out["gflop_by_op"] = {str(op): round(f / 1e9, 2) for op, f in fc.get_flop_counts()["Global"].items()}
    return r
mod.train = counted
for part in ("world_model_learning", "behaviour_learning"):
    def timed(*a, _f=getattr(mod, part), _p=part, **k):
        t0 = time.perf_counter(); r = _f(*a, **k)
        out.setdefault(_p + "_s", []).append(round(time.perf_counter() - t0, 3)); return r
    setattr(mod, part, timed)
sys.argv = [str(timer), size, "dreamer_v3"]
runpy.run_path(str(timer), run_name="__main__")

def rate(f, flop, reps=20):
    f(); t0 = time.perf_counter()
    for _ in range(reps):
        f()
    return flop * reps / (time.perf_counter() - t0) / 1e9
torch.set_num_threads(2)
shapes = {"mm 1024x1536 @ 1536x512": (1024, 1536, 512), "mm 16384x512 @ 512x512": (16384, 512, 512),
          "mm 16x1536 @ 1536x512 (one RSSM step)": (16, 1536, 512)}
rates = {}
with torch.no_grad():
    for name, (m, k, n) in shapes.items():
        a, b = torch.randn(m, k), torch.randn(k, n)
        rates[name] = round(rate(lambda: a @ b, 2 * m * k * n), 1)
    x = torch.randn(1024, 32, 32, 32); w = torch.randn(64, 32, 4, 4)
    conv_flop = 2 * 1024 * 64 * 16 * 16 * 32 * 16
    rates["conv 1024x32x32x32 -> 64 k4 s2"] = round(rate(lambda: torch.nn.functional.conv2d(x, w, stride=2, padding=1), conv_flop, 5), 1)
out["gflops_per_s"] = rates
print(json.dumps(out))
