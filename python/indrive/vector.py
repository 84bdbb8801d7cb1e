"""Many driving worlds as one Gymnasium vector environment, stepped in Rust threads."""

from typing import Optional

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import VectorEnv
from gymnasium.vector.utils import batch_space

from . import _indrive
from .spaces import action_space, as_actions, check_render_mode, check_seed, observation_space

try:  # Gymnasium 1.1 on
    from gymnasium.vector import AutoresetMode

    NEXT_STEP, SAME_STEP = AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP
except ImportError:  # Gymnasium 1.0 knows only the next-step autoreset
    AutoresetMode = None
    NEXT_STEP, SAME_STEP = "next_step", "same_step"

PALETTE = np.array(_indrive.PALETTE, np.uint8)


class DrivingVectorEnv(VectorEnv):
    """``num_envs`` driving worlds, each as ``indrive.DrivingEnv`` (the same keyword
    arguments, ``**world``), stepped together in Rust threads with the GIL released.

    Observations are written by the worlds straight into arrays the environment owns;
    with ``copy=True`` (the default) a step returns copies of them, with ``copy=False``
    the arrays themselves, which the next step overwrites.

    A finished world starts its next episode by itself. ``autoreset_mode`` next-step
    (Gymnasium's default): the step after the one that ended it returns the new
    episode's first observation, reward 0 and neither flag, ignoring that world's action
    (``info["restarted"]`` marks it). Same-step: the step that ended it returns the new
    episode's first observation, with the last one of the episode that ended in
    ``info["final_obs"]`` (masked by ``info["_final_obs"]``); the rest of ``info`` is
    that step's.

    ``reset(seed=s)``: world i starts the i-th episode of base seed ``s``, and later
    episodes take the next ones in the order the worlds finish them (as the Rust
    ``VecEnv``). ``info`` holds one array per number of ``DrivingEnv``'s info
    (``indrive._indrive.INFO_NUMBERS``), ``end`` and ``collision`` as arrays of names
    (None where there is none, masked by ``_end`` and ``_collision``), and ``restarted``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10, "autoreset_mode": NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 8,
        render_mode: Optional[str] = None,
        autoreset_mode=NEXT_STEP,
        copy: bool = True,
        **world,
    ):
        check_render_mode(render_mode, self.metadata["render_modes"])
        if autoreset_mode not in (NEXT_STEP, SAME_STEP):
            raise ValueError(
                f"autoreset_mode must be next-step or same-step, got {autoreset_mode!r}"
            )
        self._worlds = _indrive.Worlds(num_envs, same_step=autoreset_mode == SAME_STEP, **world)
        self._arrays = dict(self._worlds.arrays())
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.task = world.get("task", "lf")
        self.copy = copy
        self.metadata = dict(self.metadata, autoreset_mode=autoreset_mode)
        frames, image, _ = self._worlds.view_shape
        self.single_observation_space = observation_space(frames, image)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._same_step = autoreset_mode == SAME_STEP

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = check_seed(seed)
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        base = seed if seed is not None else int(self.np_random.integers(0, 2**63))
        self._worlds.reset(base)
        return self._observation(), {"base_seed": base}

    def step(self, actions):
        a = as_actions(actions, (self.num_envs, 2))
        self._worlds.step(a)
        arr = self._arrays
        infos = self._infos()
        return (
            self._observation(),
            arr["reward"].copy(),
            arr["terminated"].copy(),
            arr["truncated"].copy(),
            infos,
        )

    def _observation(self):
        view, vector = self._arrays["view"], self._arrays["vector"]
        if self.copy:
            return {"view": view.copy(), "vector": vector.copy()}
        return {"view": view, "vector": vector}

    def _infos(self) -> dict:
        arr = self._arrays
        infos = {
            name: arr["numbers"][:, k].copy()
            for k, name in enumerate(_indrive.INFO_NUMBERS)
        }
        infos["step"] = infos["step"].astype(np.int64)
        for key, names in (("end", _indrive.END_CAUSES), ("collision", _indrive.COLLIDERS)):
            codes = arr[key]
            infos[key] = np.array([names[c] if c >= 0 else None for c in codes], dtype=object)
            infos["_" + key] = codes >= 0
        infos["restarted"] = arr["restarted"].copy()
        if self._same_step:
            ended = arr["terminated"] | arr["truncated"]
            final = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                final[i] = {
                    "view": arr["final_view"][i].copy(),
                    "vector": arr["final_vector"][i].copy(),
                }
            infos["final_obs"] = final
            infos["_final_obs"] = ended.copy()
        return infos

    def render(self):
        """Each world's latest frame in the palette of CARLA's semantic camera."""
        if self.render_mode != "rgb_array":
            return None
        return tuple(PALETTE[self._arrays["view"][:, -1]])
