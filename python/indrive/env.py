"""One driving world as a Gymnasium environment."""

from typing import Any, Optional

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from . import _indrive
from .spaces import action_space, as_actions, check_render_mode, check_seed, observation_space


class DrivingEnv(gym.Env):
    """A car in a town with traffic, lights and weather, seen from above.

    Keyword arguments (the world's, checked in Rust: an unknown one, or one of the wrong
    type, is a ValueError):

    - ``map``: a built-in town (``indrive.TOWNS``: ``town-seen``, ``town-unseen``,
      ``town-val``, ``carla-town01``, ``carla-town02``) or the path of an OpenDRIVE (.xodr)
      file, CARLA's towns among them.
    - ``task``: the reward: ``lf`` (lane following), ``ca`` (collision avoidance) or
      ``lfca`` (their sum). Every task's reward is in ``info`` whatever the task.
    - ``density``: traffic, ``empty``, ``light``, ``moderate`` or ``dense``; ``cars``
      sets the number of moving cars instead.
    - ``weather``: ``clear``, ``rain``, ``fog``, ``night``, ``wet`` (``indrive.WEATHERS``).
    - ``image``, ``frames``, ``meters_per_pixel``: the view, ``frames`` x ``image`` x
      ``image`` class ids at that resolution.
    - ``episode_steps``: the step budget of an episode (0.1 s each).
    - ``cruise_speed``: 0 (the default) makes the second action the pedals (throttle when
      positive, brake when not); a speed in m/s makes it a target speed from standing
      (-1) to that speed (1), held by a cruise control.
    - ``render_mode``: ``"rgb_array"``: ``render()`` gives the latest frame in the palette
      of CARLA's semantic camera (``indrive.PALETTE``), image x image x 3.

    Observation: a dict of ``view`` (uint8 class ids, frames x image x image, oldest frame
    first; the classes are ``indrive.CLASS_NAMES``) and ``vector`` (float32): speed (m/s),
    the last steer, throttle and brake, the offset from the route's lane centre (m,
    positive left), the heading error against it (rad), the bearing of the route 8 m on
    (rad, positive left), the gap to the car ahead in the ego's path (m, 30 when none is
    nearer), the speed the ego closes on it at (m/s) and the seconds stood free (0 here);
    ``indrive.VECTOR_SLOTS`` names them.

    Action: steer and acceleration in [-1, 1].

    An episode is ``terminated`` by an infraction (a collision, leaving the road, driving
    the wrong way) or a stall (standing for 60 s), and ``truncated`` when its step budget
    runs out with none of these: that is a success. ``info`` carries the end (``end``:
    one of ``indrive.END_CAUSES`` or None), what was hit (``collision``), every task's
    reward (``reward_lf``, ``reward_ca``, ``reward_lfca``) and the driving state (speed,
    lateral offset, heading error, route progress, distance moved this step, the nearest
    car, time to collision, the place in the lane graph, red lights run).

    ``reset(seed=s)`` starts the world's episode of seed ``s`` (the same as the Rust
    world's ``reset(s)``); ``reset()`` without a seed draws the next episode's seed from
    the environment's generator, itself seeded by the last seed given.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: Optional[str] = None, **world):
        check_render_mode(render_mode, self.metadata["render_modes"])
        self._world = _indrive.World(**world)
        self.render_mode = render_mode
        self.task = world.get("task", "lf")
        self._view_shape = self._world.view_shape
        self.observation_space = observation_space(*self._view_shape[:2])
        self.action_space = action_space()
        self._ended = True

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        seed = check_seed(seed)
        super().reset(seed=seed)
        world_seed = seed if seed is not None else int(self.np_random.integers(0, 2**63))
        view = np.empty(self._view_shape, np.uint8)
        vector = np.empty(len(_indrive.VECTOR_SLOTS), np.float32)
        self._world.reset(world_seed, view, vector)
        self._ended = False
        return {"view": view, "vector": vector}, {"world_seed": world_seed}

    def step(self, action):
        if self._ended:
            raise ResetNeeded("step called on an episode that has ended; call reset")
        a = as_actions(action, (2,))
        view = np.empty(self._view_shape, np.uint8)
        vector = np.empty(len(_indrive.VECTOR_SLOTS), np.float32)
        reward, terminated, truncated, info = self._world.step(
            float(a[0]), float(a[1]), view, vector
        )
        self._ended = terminated or truncated
        return {"view": view, "vector": vector}, reward, terminated, truncated, info

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode == "rgb_array":
            return self._world.render()
        return None

    def stats(self) -> dict[str, Any]:
        """The share of the town's lanes driven this episode, and its junction turns."""
        return self._world.stats()
