"""Bad input raises ValueError with the loader's or the check's message, and steps
nothing."""

import gymnasium as gym
import numpy as np
import pytest

import indrive

SMALL = dict(image=32, frames=2, meters_per_pixel=0.5)


@pytest.mark.parametrize("make", [indrive.DrivingEnv, lambda **k: indrive.DrivingVectorEnv(2, **k)])
@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(task="drift"), "unknown task 'drift' (one of: lf, ca, lfca)"),
        (dict(map="town-nowhere"), "town-nowhere: neither a file nor a built-in town"),
        (dict(density="rush"), "unknown density 'rush' (one of: empty, light, moderate, dense)"),
        (dict(weather="snow"), "unknown weather 'snow'"),
        (dict(image=8), "bev.size must be in 16..1024, got 8"),
        (dict(frames=0), "bev.frames must be in 1..16, got 0"),
        (dict(episode_steps=0), "episode_steps must be at least 1"),
        (dict(cruise_speed=-1.0), "cruise_speed must be 0 (pedals) or a positive speed"),
        (dict(render_mode="human"), "render_mode must be one of ['rgb_array'] or None"),
        (dict(maps="town-seen"), "unknown keyword 'maps' (the world takes: map, task,"),
        (dict(image="big"), "image must be a non-negative int, got str: big"),
        (dict(frames=-2), "frames must be a non-negative int, got int: -2"),
        (dict(map=42), "map must be a town's name or a path, got int: 42"),
    ],
)
def test_bad_keywords_raise_value_error_saying_what(make, kwargs, message):
    with pytest.raises(ValueError) as e:
        make(**{**SMALL, **kwargs})
    assert message in str(e.value)


def test_a_missing_xodr_names_the_file(tmp_path):
    path = tmp_path / "Town99.xodr"
    with pytest.raises(ValueError, match="Town99.xodr: neither a file nor a built-in town"):
        indrive.DrivingEnv(map=str(path), **SMALL)


def test_a_malformed_xodr_names_the_file_and_the_line(tmp_path):
    path = tmp_path / "broken.xodr"
    path.write_text('<?xml version="1.0"?>\n<OpenDRIVE>\n  <header/>\n  <road id="1" length="x">\n')
    with pytest.raises(ValueError) as e:
        indrive.DrivingEnv(map=str(path), **SMALL)
    assert str(e.value).startswith(f"{path}:"), str(e.value)


def test_a_road_with_a_bad_attribute_names_its_place(tmp_path):
    path = tmp_path / "bad_length.xodr"
    path.write_text(
        '<?xml version="1.0"?>\n<OpenDRIVE>\n  <header/>\n'
        '  <road id="1" length="ten" junction="-1">\n    <planView/>\n  </road>\n</OpenDRIVE>\n'
    )
    with pytest.raises(ValueError) as e:
        indrive.DrivingEnv(map=str(path), **SMALL)
    assert str(e.value).startswith(f"{path}:4:"), str(e.value)


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((1, 2)), [0.1], "fast"])
def test_a_wrong_action_shape_raises(action):
    env = indrive.DrivingEnv(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(action)


def test_a_nan_action_raises_and_does_not_step():
    env = indrive.DrivingEnv(**SMALL)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.5], np.float32))
    *_, info = env.step(np.zeros(2, np.float32))
    assert info["step"] == 1


def test_the_vector_env_refuses_bad_actions_before_any_world_steps():
    envs = indrive.DrivingVectorEnv(3, **SMALL)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        envs.step(np.zeros((2, 2), np.float32))
    bad = np.zeros((3, 2), np.float32)
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"NaN at \[\(2, 1\)\]"):
        envs.step(bad)
    *_, info = envs.step(np.zeros((3, 2), np.float32))
    assert (info["step"] == 1).all()


def test_the_rust_layer_refuses_a_nan_itself():
    envs = indrive.DrivingVectorEnv(2, **SMALL)
    envs.reset(seed=0)
    bad = np.array([[0.0, 0.0], [np.nan, 0.0]], np.float32)
    with pytest.raises(ValueError, match="action steer is NaN"):
        envs._worlds.step(bad)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 2\)"):
        envs._worlds.step(np.zeros((3, 2), np.float32))


def test_seeds_must_be_non_negative_ints():
    envs = indrive.DrivingVectorEnv(2, **SMALL)
    for seed in (-1, 2**64, 1.5, "7"):
        with pytest.raises(ValueError, match="non-negative int"):
            envs.reset(seed=seed)
        with pytest.raises(ValueError, match="non-negative int"):
            indrive.DrivingEnv(**SMALL).reset(seed=seed)
    with pytest.raises(ValueError, match="map must be"):
        gym.make("indrive/Driving-v0", map=42)
