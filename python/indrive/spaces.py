"""The observation and action spaces, shared by the single and the vector environment."""

import numpy as np
from gymnasium import spaces

from ._indrive import CLASS_NAMES, VECTOR_SLOTS


def observation_space(frames: int, image: int) -> spaces.Dict:
    """``view``: class ids (uint8, frames x image x image, oldest frame first, the ego at
    the bottom centre pointing up); ``vector``: float32, one value per ``VECTOR_SLOTS``."""
    return spaces.Dict(
        {
            "view": spaces.Box(0, len(CLASS_NAMES) - 1, (frames, image, image), np.uint8),
            "vector": spaces.Box(-np.inf, np.inf, (len(VECTOR_SLOTS),), np.float32),
        }
    )


def action_space() -> spaces.Box:
    """Steer, then acceleration, each in [-1, 1] (values outside are clipped)."""
    return spaces.Box(-1.0, 1.0, (2,), np.float32)


def as_actions(action, shape) -> np.ndarray:
    """``action`` as a C-contiguous float32 array of ``shape``, or a ValueError that says
    what is wrong with it (its shape, a NaN and where)."""
    a = np.ascontiguousarray(action, dtype=np.float32)
    if a.shape != shape:
        raise ValueError(
            f"action must have shape {shape} (steer, acceleration), got {a.shape}"
        )
    if np.isnan(a).any():
        where = [tuple(int(i) for i in ix) for ix in np.argwhere(np.isnan(a))]
        raise ValueError(f"action holds NaN at {where}: {action!r}")
    return a


def check_render_mode(render_mode, modes):
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be one of {modes} or None, got {render_mode!r}")


def check_seed(seed):
    """None, or a non-negative int that fits the world's 64-bit seed."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**64:
        raise ValueError(f"seed must be a non-negative int under 2**64 or None, got {seed!r}")
    return int(seed)
