"""indrive's driving world as a Gymnasium environment.

``import indrive`` registers ``indrive/Driving-v0``::

    import gymnasium as gym
    import indrive

    env = gym.make("indrive/Driving-v0", map="town-seen", task="lf")
    envs = gym.make_vec("indrive/Driving-v0", num_envs=8,
                        vectorization_mode="vector_entry_point")

The world steps in Rust; the vector environment steps its worlds in Rust threads with
the GIL released and writes their observations into numpy arrays it owns.
"""

import gymnasium

from ._indrive import (
    CLASS_NAMES,
    COLLIDERS,
    DENSITIES,
    END_CAUSES,
    PALETTE,
    TASKS,
    TOWNS,
    VECTOR_SLOTS,
    WEATHERS,
)
from .env import DrivingEnv
from .evaluate import evaluate
from .vector import DrivingVectorEnv

__all__ = [
    "CLASS_NAMES",
    "COLLIDERS",
    "DENSITIES",
    "DrivingEnv",
    "DrivingVectorEnv",
    "END_CAUSES",
    "PALETTE",
    "TASKS",
    "TOWNS",
    "VECTOR_SLOTS",
    "WEATHERS",
    "evaluate",
]

ENV_ID = "indrive/Driving-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="indrive.env:DrivingEnv",
        vector_entry_point="indrive.vector:DrivingVectorEnv",
    )
