"""CARLA's own towns from their .xodr files (in ../shared/maps): the environment loads
and drives them. Skipped with a note where that folder is absent, failed under CI."""

import os
from pathlib import Path

import numpy as np
import pytest

import indrive

SHARED = Path(os.environ.get("INDRIVE_SHARED", Path(__file__).resolve().parents[2] / ".." / "shared"))
MAPS = SHARED / "maps"


def carla_map(name: str) -> Path:
    path = MAPS / name
    if not path.is_file():
        if os.environ.get("CI") == "true":
            pytest.fail(f"{path} is missing: CI runs with ../shared beside the repository")
        pytest.skip(f"{path} is absent (../shared holds CARLA's maps)")
    return path


@pytest.mark.parametrize("name", ["Town01.xodr", "Town02.xodr", "Town06.xodr"])
def test_a_carla_town_loads_and_steps(name):
    env = indrive.DrivingEnv(map=carla_map(name), image=64, frames=2)
    obs, _ = env.reset(seed=0)
    assert env._world.town == name
    for _ in range(50):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.3], np.float32))
        if terminated or truncated:
            break
    assert info["speed"] > 0
    assert (obs["view"] == indrive.CLASS_NAMES.index("road")).any()
