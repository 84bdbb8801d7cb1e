"""A short Stable-Baselines3 PPO run on the vector environment, through its VecEnv."""

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")

from indrive.sb3 import IndriveVecEnv  # noqa: E402

SMALL = dict(image=32, frames=2, meters_per_pixel=0.5)


def test_the_vecenv_hands_sb3_the_terminal_observation():
    env = IndriveVecEnv(2, keys=("vector",), density="empty", episode_steps=5, **SMALL)
    env.seed(3)
    obs = env.reset()
    assert obs.shape == (2, 10)
    for t in range(5):
        obs, reward, dones, infos = env.step(np.zeros((2, 2), np.float32))
    assert dones.all() and reward.dtype == np.float32
    for info in infos:
        assert info["TimeLimit.truncated"] and info["end"] == "success"
        assert info["terminal_observation"].shape == (10,)
    # The returned observation is the new episode's first: standing, no last action.
    assert (obs[:, :4] == 0).all()


def test_ppo_learns_on_it_for_a_few_updates():
    from stable_baselines3 import PPO

    env = IndriveVecEnv(2, keys=("vector",), **SMALL)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert model.num_timesteps == 256
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (2, 2)


def test_a_dict_observation_suits_the_multi_input_policy():
    from stable_baselines3 import PPO

    env = IndriveVecEnv(2, **SMALL)
    assert set(env.observation_space.spaces) == {"view", "vector"}
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    assert model.num_timesteps == 64
