"""The single environment: Gymnasium's checks, determinism, ends, info, rendering."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import indrive

SMALL = dict(image=32, frames=2, meters_per_pixel=0.5)


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def test_gymnasium_check_env_passes():
    env = gym.make("indrive/Driving-v0", render_mode="rgb_array", **SMALL)
    check_env(env.unwrapped, skip_render_check=False)


def test_the_registered_id_makes_the_environment_with_its_keywords():
    env = gym.make("indrive/Driving-v0", map="town-unseen", task="ca", **SMALL)
    obs, _ = env.reset(seed=0)
    assert obs["view"].shape == (2, 32, 32) and obs["view"].dtype == np.uint8
    assert obs["vector"].shape == (len(indrive.VECTOR_SLOTS),)
    assert obs["vector"].dtype == np.float32
    assert env.unwrapped._world.town == "town-unseen"
    assert env.observation_space.contains(obs)


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    actions = np.random.default_rng(1).uniform(-0.3, 1, (120, 2)).astype(np.float32)
    a = rollout(indrive.DrivingEnv(**SMALL), 7, actions)
    b = rollout(indrive.DrivingEnv(**SMALL), 7, actions)
    c = rollout(indrive.DrivingEnv(**SMALL), 8, actions)
    assert same(a, b)
    assert not same(a, c)


def test_a_reset_without_a_seed_follows_from_the_last_seed_given():
    env = indrive.DrivingEnv(**SMALL)
    env.reset(seed=3)
    seeds = [env.reset()[1]["world_seed"] for _ in range(3)]
    env.reset(seed=3)
    assert [env.reset()[1]["world_seed"] for _ in range(3)] == seeds
    assert len(set(seeds)) == 3


def test_a_spent_budget_truncates_as_a_success_and_an_infraction_terminates():
    env = indrive.DrivingEnv(density="empty", episode_steps=20, **SMALL)
    env.reset(seed=0)
    for t in range(20):
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert not terminated
        assert truncated == (t == 19)
    assert info["end"] == "success"
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))

    env.reset(seed=0)
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["end"] in ("off_road", "collision", "wrong_way")


@pytest.mark.parametrize("task", indrive.TASKS)
def test_the_reward_is_the_tasks_and_info_carries_every_tasks(task):
    env = indrive.DrivingEnv(task=task, **SMALL)
    env.reset(seed=2)
    for _ in range(30):
        _, reward, _, _, info = env.step(np.array([0.0, 0.6], np.float32))
        assert reward == info["reward_" + task]
        assert info["reward_lfca"] == pytest.approx(info["reward_lf"] + info["reward_ca"])
    for key in ("speed", "lateral_offset", "heading_error", "route_progress", "distance",
                "nearest_vehicle", "time_to_collision", "road", "lane", "s", "step",
                "collision", "end", "ran_red_light", "skidding"):
        assert key in info
    assert info["speed"] > 0 and info["step"] == 30
    # The route's progress is the metres driven since the start, on a straight start.
    assert 0 < info["route_progress"] < 30 * 0.1 * info["speed"] + 1


def test_a_map_given_as_a_path_is_read_and_its_errors_name_it():
    from pathlib import Path

    not_a_map = Path(__file__).parent.joinpath("data", "trace.json")
    with pytest.raises(ValueError, match="trace.json"):
        indrive.DrivingEnv(map=not_a_map, **SMALL)


def test_the_rgb_view_is_the_latest_frame_in_the_palette():
    env = indrive.DrivingEnv(render_mode="rgb_array", **SMALL)
    obs, _ = env.reset(seed=4)
    rgb = env.render()
    assert rgb.shape == (32, 32, 3) and rgb.dtype == np.uint8
    palette = np.array(indrive.PALETTE, np.uint8)
    assert np.array_equal(rgb, palette[obs["view"][-1]])
    assert indrive.DrivingEnv(**SMALL).render() is None


def test_the_cruise_control_holds_the_target_speed():
    env = indrive.DrivingEnv(density="empty", cruise_speed=6.0, **SMALL)
    obs, _ = env.reset(seed=0)
    bearing = indrive.VECTOR_SLOTS.index("route_bearing")
    for t in range(100):
        # Steering toward the route ahead; full target speed, then half of it.
        steer = np.clip(2.0 * obs["vector"][bearing], -1.0, 1.0)
        obs, _, terminated, truncated, _ = env.step(np.array([steer, 1.0 if t < 60 else 0.0], np.float32))
        assert not (terminated or truncated)
        if t == 59:
            assert obs["vector"][0] == pytest.approx(6.0, abs=0.1)
    assert obs["vector"][0] == pytest.approx(3.0, abs=0.1), "half-way is half the speed"
