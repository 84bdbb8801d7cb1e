"""The vector environment as Stable-Baselines3 steps one (``VecEnv``): same-step
autoreset, the episode's last observation in ``info["terminal_observation"]``, and
``info["TimeLimit.truncated"]`` where the step budget ended it. Needs
``stable-baselines3``.

``keys`` picks the observation's parts: ``("vector",)`` gives the vector alone as a Box
(for ``MlpPolicy``), both give a Dict (for ``MultiInputPolicy``; the view's class ids
are then flattened by SB3's default extractor, so a convolutional extractor of one's own
suits it better).
"""

from typing import Any, Optional, Sequence

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .vector import SAME_STEP, DrivingVectorEnv

KEYS = ("view", "vector")


class IndriveVecEnv(VecEnv):
    """``num_envs`` worlds of ``DrivingVectorEnv`` (its keyword arguments) for SB3."""

    def __init__(self, num_envs: int = 8, keys: Sequence[str] = KEYS, **kwargs):
        keys = tuple(keys)
        if not keys or any(k not in KEYS for k in keys):
            raise ValueError(f"keys must be some of {KEYS}, got {keys}")
        self.keys = keys
        self.render_mode = kwargs.get("render_mode")
        self.envs = DrivingVectorEnv(num_envs, autoreset_mode=SAME_STEP, copy=True, **kwargs)
        single = self.envs.single_observation_space
        space = single[keys[0]] if len(keys) == 1 else spaces.Dict({k: single[k] for k in keys})
        super().__init__(num_envs, space, self.envs.single_action_space)
        self._actions: Optional[np.ndarray] = None

    def _select(self, obs: dict):
        return obs[self.keys[0]] if len(self.keys) == 1 else {k: obs[k] for k in self.keys}

    def reset(self):
        seed = self._seeds[0]
        obs, info = self.envs.reset(seed=seed)
        self._reset_seeds()
        self.reset_infos = [dict(info) for _ in range(self.num_envs)]
        return self._select(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, np.float32).reshape(self.num_envs, 2)

    def step_wait(self):
        obs, reward, terminated, truncated, infos = self.envs.step(self._actions)
        dones = terminated | truncated
        per_world = []
        for i in range(self.num_envs):
            info: dict[str, Any] = {k: v[i] for k, v in infos.items() if not k.startswith("_")}
            del info["final_obs"]
            if dones[i]:
                info["terminal_observation"] = self._select(infos["final_obs"][i])
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            per_world.append(info)
        return self._select(obs), reward.astype(np.float32), dones, per_world

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        method = getattr(self.envs, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        frames = self.envs.render()
        return list(frames) if frames is not None else [None] * self.num_envs
