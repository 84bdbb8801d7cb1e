"""The vector environment: Gymnasium's make_vec, worlds that step as single worlds do, and
both autoreset modes."""

import gymnasium as gym
import numpy as np
import pytest

import indrive
from indrive.vector import NEXT_STEP, SAME_STEP

SMALL = dict(image=32, frames=2, meters_per_pixel=0.5)


def world_seed(base, k):
    """The k-th episode of base seed `base`, as the Rust VecEnv numbers them."""
    return (base * 1_000_003 + k) % 2**64


def test_make_vec_builds_it_from_the_vector_entry_point():
    envs = gym.make_vec("indrive/Driving-v0", num_envs=3,
                        vectorization_mode="vector_entry_point", **SMALL)
    assert isinstance(envs, indrive.DrivingVectorEnv)
    obs, _ = envs.reset(seed=0)
    assert obs["view"].shape == (3, 2, 32, 32) and obs["vector"].shape == (3, 10)
    assert envs.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert reward.shape == terminated.shape == truncated.shape == (3,)
    assert info["speed"].shape == (3,) and info["end"].shape == (3,)
    assert envs.metadata["autoreset_mode"] == NEXT_STEP


def test_each_world_steps_as_a_single_world_of_its_seed():
    n, base = 3, 5
    envs = indrive.DrivingVectorEnv(n, **SMALL)
    singles = [indrive.DrivingEnv(**SMALL) for _ in range(n)]
    obs, _ = envs.reset(seed=base)
    for i, env in enumerate(singles):
        first, _ = env.reset(seed=world_seed(base, i))
        assert np.array_equal(first["view"], obs["view"][i])
        assert np.array_equal(first["vector"], obs["vector"][i])
    actions = np.random.default_rng(0).uniform(-0.2, 1, (40, n, 2)).astype(np.float32)
    live = [True] * n
    for a in actions:
        obs, reward, terminated, truncated, info = envs.step(a)
        for i, env in enumerate(singles):
            if not live[i]:
                continue
            o, r, te, tr, inf = env.step(a[i])
            assert np.array_equal(o["view"], obs["view"][i])
            assert np.array_equal(o["vector"], obs["vector"][i])
            assert (r, te, tr, inf["end"]) == (reward[i], terminated[i], truncated[i], info["end"][i])
            assert inf["speed"] == info["speed"][i]
            live[i] = not (te or tr)


def short_worlds(mode, n=2):
    return indrive.DrivingVectorEnv(n, density="empty", episode_steps=5, autoreset_mode=mode, **SMALL)


def test_next_step_autoreset_starts_the_next_episode_on_the_following_step():
    envs = short_worlds(NEXT_STEP)
    envs.reset(seed=9)
    still = np.zeros((2, 2), np.float32)
    for t in range(5):
        obs, reward, terminated, truncated, info = envs.step(still)
    assert truncated.all() and not terminated.any()
    assert list(info["end"]) == ["success", "success"] and info["_end"].all()
    obs, reward, terminated, truncated, info = envs.step(still)
    assert info["restarted"].all() and not (terminated | truncated).any()
    assert (reward == 0).all() and not info["_end"].any()
    # The worlds took the next two episodes of the seed, in order.
    for i in range(2):
        first, _ = indrive.DrivingEnv(density="empty", episode_steps=5, **SMALL).reset(
            seed=world_seed(9, 2 + i))
        assert np.array_equal(first["view"], obs["view"][i])


def test_same_step_autoreset_returns_the_new_episode_and_the_last_observation():
    nxt, same = short_worlds(NEXT_STEP), short_worlds(SAME_STEP)
    nxt.reset(seed=9)
    same.reset(seed=9)
    still = np.zeros((2, 2), np.float32)
    for t in range(5):
        last, *_ = nxt.step(still)
        obs, reward, terminated, truncated, info = same.step(still)
        assert info["_final_obs"].all() == (t == 4)
    assert truncated.all()
    for i in range(2):
        assert np.array_equal(info["final_obs"][i]["view"], last["view"][i])
        assert np.array_equal(info["final_obs"][i]["vector"], last["vector"][i])
    restarted, *_ = nxt.step(still)
    assert np.array_equal(restarted["view"], obs["view"])
    assert np.array_equal(restarted["vector"], obs["vector"])


def test_copy_false_returns_the_arrays_the_worlds_write():
    envs = indrive.DrivingVectorEnv(2, copy=False, **SMALL)
    a, _ = envs.reset(seed=0)
    b, *_ = envs.step(np.zeros((2, 2), np.float32))
    assert a["view"] is b["view"]
    copied = indrive.DrivingVectorEnv(2, **SMALL)
    c, _ = copied.reset(seed=0)
    d, *_ = copied.step(np.zeros((2, 2), np.float32))
    assert c["view"] is not d["view"]


def test_render_gives_each_worlds_latest_frame():
    envs = indrive.DrivingVectorEnv(2, render_mode="rgb_array", **SMALL)
    obs, _ = envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and frames[0].shape == (32, 32, 3)
    assert np.array_equal(frames[1], np.array(indrive.PALETTE, np.uint8)[obs["view"][1, -1]])


def test_the_worlds_run_with_the_gil_released():
    """Another Python thread runs during one long call into the worlds (a reset that
    renders 8 frames of 512 x 512 in each world): it could not while the call held the
    GIL. The number of worlds grows until one call lasts 50 ms, so a fast machine still
    gives the other thread time to tick."""
    import threading
    import time

    ticks = []
    stop = threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    t = threading.Thread(target=count)
    t.start()
    try:
        for worlds in (16, 64, 128):
            envs = indrive.DrivingVectorEnv(worlds, image=512, frames=8, density="empty")
            time.sleep(0.01)
            start = time.perf_counter()
            envs.reset(seed=0)
            end = time.perf_counter()
            if end - start > 0.05:
                break
    finally:
        stop.set()
        t.join()
    assert end - start > 0.05, "the call is long enough to tell"
    assert sum(start < x < end for x in ticks) >= 5
