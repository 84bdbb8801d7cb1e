"""Evaluation by the rules of ``indrive eval``: episodes one after another, each from the
world seed ``seed * 1_000_033 + episode``, until the episode ends; a success is an
episode whose step budget ran out with no infraction and no stall."""

from typing import Callable

import numpy as np

from .env import DrivingEnv


def episode_seed(seed: int, episode: int) -> int:
    """The world seed of an evaluation episode, as ``indrive eval`` draws it."""
    return (seed * 1_000_033 + episode) % 2**64


def evaluate(policy: Callable[[dict], np.ndarray], episodes: int = 50, seed: int = 0, **env_kwargs) -> dict:
    """Runs ``policy`` (observation -> action) for ``episodes`` episodes of
    ``DrivingEnv(**env_kwargs)`` and tallies them as ``indrive eval`` does: success and
    infraction rates, the mean return under the task and under every task, metres per
    episode (and per end), mean speed, end causes and what the collisions hit."""
    env = DrivingEnv(**env_kwargs)
    ends: dict = {}
    collisions: dict = {}
    returns, task_returns, metres, speeds = [], {"lf": [], "ca": [], "lfca": []}, [], []
    metres_by_end: dict = {}
    for ep in range(episodes):
        obs, _ = env.reset(seed=episode_seed(seed, ep))
        total, per_task, dist = 0.0, {k: 0.0 for k in task_returns}, 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += reward
            for k in per_task:
                per_task[k] += info["reward_" + k]
            dist += info["distance"]
            speeds.append(info["speed"])
            if terminated or truncated:
                break
        end = info["end"]
        ends[end] = ends.get(end, 0) + 1
        metres_by_end.setdefault(end, []).append(dist)
        if info["collision"] is not None:
            collisions[info["collision"]] = collisions.get(info["collision"], 0) + 1
        returns.append(total)
        for k in per_task:
            task_returns[k].append(per_task[k])
        metres.append(dist)
    infractions = sum(n for e, n in ends.items() if e in ("collision", "wrong_way", "off_road"))
    return {
        "episodes": episodes,
        "success_rate": ends.get("success", 0) / episodes,
        "infraction_rate": infractions / episodes,
        "mean_return": float(np.mean(returns)),
        "task_returns": {k: float(np.mean(v)) for k, v in task_returns.items()},
        "mean_distance_m": float(np.mean(metres)),
        "mean_distance_by_end_m": {k: float(np.mean(v)) for k, v in metres_by_end.items()},
        "mean_speed_m_s": float(np.mean(speeds)),
        "end_causes": ends,
        "collisions": collisions,
    }
