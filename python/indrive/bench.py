"""Steps per second of the world from Python: one environment, and a vector environment
of N worlds, under random actions, beside highway-env's when it is installed.

    python -m indrive.bench [--steps 20000] [--num-envs 8] [--image 128] [--frames 4]
                            [--peer ../shared/bench/peer_sim_rate.py] [--rounds 3] [--json]

Each round times ours and then the peer, so that both see the same machine; the medians
and their ratio are printed. The peer is highway-env's highway-v0 with 50 vehicles and a
4 x 128 x 128 view (`shared/bench/peer_sim_rate.py`); ours runs the given view in
``town-seen`` with the number of moving cars ``--cars`` (default 50, as the peer).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .env import DrivingEnv
from .vector import DrivingVectorEnv


def single_rate(steps: int, kwargs: dict) -> float:
    env = DrivingEnv(**kwargs)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 2)).astype(np.float32)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - t0)


def vector_rate(steps: int, num_envs: int, kwargs: dict) -> float:
    envs = DrivingVectorEnv(num_envs, **kwargs)
    rounds = max(1, steps // num_envs)
    actions = np.random.default_rng(0).uniform(-1, 1, (rounds, num_envs, 2)).astype(np.float32)
    envs.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        envs.step(a)
    return rounds * num_envs / (time.perf_counter() - t0)


def default_peer() -> Path:
    """The peer's script in `$INDRIVE_SHARED/bench`, else in the `shared` folder beside the
    repository run from (its root or its `python` folder)."""
    name = Path("bench") / "peer_sim_rate.py"
    if os.environ.get("INDRIVE_SHARED"):
        return Path(os.environ["INDRIVE_SHARED"]) / name
    for shared in (Path("..") / "shared", Path("..") / ".." / "shared"):
        if (shared / name).is_file():
            return shared / name
    return Path("..") / "shared" / name


def peer_rate(script: Path, steps: int):
    """highway-env's steps per second, or None (with the reason) where it cannot run."""
    if not script.is_file():
        return None, f"{script} not found"
    try:
        import highway_env  # noqa: F401
    except ImportError:
        return None, "highway-env is not installed (pip install highway-env==1.12.1)"
    out = subprocess.run([sys.executable, str(script), str(steps)], capture_output=True, text=True)
    if out.returncode != 0:
        return None, out.stderr.strip().splitlines()[-1] if out.stderr else "failed"
    return json.loads(out.stdout.strip().splitlines()[-1])["steps_per_s"], None


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m indrive.bench", description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--image", type=int, default=128)
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--cars", type=int, default=50)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--peer", type=Path, default=default_peer())
    p.add_argument("--peer-steps", type=int, default=1000)
    p.add_argument("--no-peer", action="store_true")
    p.add_argument("--json", action="store_true", help="print one JSON line at the end")
    args = p.parse_args(argv)
    kwargs = dict(image=args.image, frames=args.frames, cars=args.cars)
    single, vector, peer, why = [], [], [], None
    for r in range(args.rounds):
        single.append(single_rate(args.steps, kwargs))
        vector.append(vector_rate(args.steps, args.num_envs, kwargs))
        if not args.no_peer and why is None:
            rate, why = peer_rate(args.peer, args.peer_steps)
            if rate is not None:
                peer.append(rate)
        line = f"round {r + 1}: one env {single[-1]:,.0f} steps/s, {args.num_envs} worlds {vector[-1]:,.0f}"
        if peer:
            line += f", highway-env {peer[-1]:,.1f}"
        print(line, flush=True)
    out = {
        "view": [args.frames, args.image, args.image],
        "cars": args.cars,
        "threads": os.cpu_count(),
        "one_env_steps_per_s": round(statistics.median(single), 1),
        "vector_env_worlds": args.num_envs,
        "vector_env_steps_per_s": round(statistics.median(vector), 1),
    }
    if peer:
        m = statistics.median(peer)
        out["highway_env_steps_per_s"] = round(m, 1)
        out["one_env_vs_highway_env"] = round(out["one_env_steps_per_s"] / m, 1)
        out["vector_env_vs_highway_env"] = round(out["vector_env_steps_per_s"] / m, 1)
    elif why:
        out["peer"] = why
    print(
        f"median of {args.rounds}: one env {out['one_env_steps_per_s']:,.0f} steps/s; "
        f"{args.num_envs} worlds {out['vector_env_steps_per_s']:,.0f} steps/s"
        + (f"; highway-env {out['highway_env_steps_per_s']:,.1f} steps/s: "
           f"{out['one_env_vs_highway_env']}x and {out['vector_env_vs_highway_env']}x" if peer else
           (f"; no peer: {why}" if why else ""))
    )
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
