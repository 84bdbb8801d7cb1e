#!/usr/bin/env python3
"""FLOPs of one sheeprl DreamerV3 gradient step (torch.utils.flop_counter, forward and
backward), and this machine's matrix-product rate at the shapes such an update uses.
Usage: OMP_NUM_THREADS=2 MKL_NUM_THREADS=2 PY scripts/sheeprl_flops.py small|xs|s
(PY: a Python with sheeprl 0.8.4; the sizes of ../shared/bench/README.md). Prints one JSON
line; the README's Speed section quotes it."""
import importlib, json, os, sys, time, tempfile
import torch
from torch.utils.flop_counter import FlopCounterMode

SIZES = {"small": (256, 1, 16, 256, 32), "xs": (256, 1, 24, 256, 64), "s": (512, 2, 32, 512, 64)}
size = sys.argv[1]
dense, layers, cnn, rec, seq = SIZES[size]
args = ["exp=dreamer_v3", f"algo.dense_units={dense}", f"algo.mlp_layers={layers}",
        f"algo.world_model.encoder.cnn_channels_multiplier={cnn}",
        f"algo.world_model.recurrent_model.recurrent_state_size={rec}",
        f"algo.world_model.transition_model.hidden_size={rec}",
        f"algo.world_model.representation_model.hidden_size={rec}",
        "algo.per_rank_batch_size=16", f"algo.per_rank_sequence_length={seq}",
        "algo.learning_starts=1024", "algo.total_steps=1027",
        "env=dummy", "env.id=continuous_dummy", "env.num_envs=1", "env.sync_env=True",
        "env.capture_video=False", "env.screen_size=64", "fabric.accelerator=cpu", "fabric.devices=1",
        "fabric.precision=32-true", "algo.replay_ratio=1", "algo.run_test=False", "checkpoint.every=0",
        "checkpoint.save_last=False", "buffer.checkpoint=False", "buffer.memmap=False", "buffer.size=4096",
        "metric.log_level=0", "metric.disable_timer=True"]
sys.argv = [sys.argv[0]] + args
from sheeprl.cli import run

mod = importlib.import_module("sheeprl.algos.dreamer_v3.dreamer_v3")
orig = mod.train
out = {"size": size, "times_s": []}
def counted(*a, **k):
    n = len(out["times_s"])
    if n == 2:
        with FlopCounterMode(display=False) as fc:
            r = orig(*a, **k)
        out["gflop_per_update"] = fc.get_total_flops() / 1e9
        by_op = {}
        for mod_name, ops in fc.get_flop_counts().items():
            if mod_name == "Global":
                for op, f in ops.items():
                    by_op[str(op)] = round(f / 1e9, 2)
        out["gflop_by_op"] = by_op
        out["times_s"].append(None)
        return r
    t0 = time.perf_counter(); r = orig(*a, **k); out["times_s"].append(time.perf_counter() - t0)
    return r
mod.train = counted
for part in ("world_model_learning", "behaviour_learning"):
    f0 = getattr(mod, part)
    def timed(*a, _f=f0, _p=part, **k):
        t0 = time.perf_counter(); r = _f(*a, **k)
        out.setdefault(_p + "_s", []).append(round(time.perf_counter() - t0, 3)); return r
    setattr(mod, part, timed)
os.chdir(tempfile.mkdtemp(prefix="sheeprl-flops-"))
run()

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
