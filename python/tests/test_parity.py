"""Python steps the world as Rust does: the episode in data/trace.json, which the Rust test
`crates/world/tests/python_trace.rs` checks against the Rust world of the same commit,
replayed through the binding."""

import json
from pathlib import Path

import numpy as np

import indrive

TRACE = json.loads((Path(__file__).parent / "data" / "trace.json").read_text())


def view_sum(view: np.ndarray) -> str:
    """As `view_sum` in python_trace.rs: each byte times (index mod 65521, plus 1)."""
    flat = view.reshape(-1).astype(np.uint64)
    weights = np.arange(flat.size, dtype=np.uint64) % np.uint64(65521) + np.uint64(1)
    return str(int(np.sum(flat * weights, dtype=np.uint64)))


def check(obs, want, where):
    assert view_sum(obs["view"]) == want["view_sum"], f"view at {where}"
    assert np.array_equal(obs["vector"], np.array(want["vector"], np.float32)), f"vector at {where}"


def test_python_and_rust_give_the_same_observations_and_rewards():
    env = indrive.DrivingEnv(**TRACE["settings"])
    obs, _ = env.reset(seed=TRACE["seed"])
    check(obs, TRACE["first"], "reset")
    for t, want in enumerate(TRACE["steps"]):
        obs, reward, terminated, truncated, info = env.step(np.array(want["action"], np.float32))
        check(obs, want["observation"], f"step {t}")
        assert reward == want["rewards"]["lf"], f"reward at step {t}"
        for task, r in want["rewards"].items():
            assert info["reward_" + task] == r, f"{task} reward at step {t}"
        assert (terminated, truncated, info["end"]) == (
            want["terminated"], want["truncated"], want["end"]
        ), f"end at step {t}"
    assert terminated or truncated
