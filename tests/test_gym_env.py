"""The Gymnasium environment pemj/GantryCamera-v0: Gymnasium's checker, seeding, and the same move as pemj's world."""

import subprocess
import sys
import warnings

import numpy as np
import pytest

import pemj
from pemj.config import SimConfig
from pemj.errors import PemjError


@pytest.fixture
def gym():
    """Gymnasium, or a clean skip where the optional extra is not installed."""
    return pytest.importorskip("gymnasium")


def _make(gym, **kwargs):
    return gym.make(pemj.GYMNASIUM_ENV_ID, **kwargs)


@pytest.mark.gl
def test_gymnasium_env_checker_passes_without_warnings(gym):
    from gymnasium.utils.env_checker import check_env

    env = _make(gym, render_mode="rgb_array")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
    finally:
        env.close()
    assert [str(w.message) for w in caught] == []


@pytest.mark.gl
def test_the_same_seed_gives_the_same_observations_and_another_seed_others(gym):
    def episode(seed):
        env = _make(gym)
        try:
            env.action_space.seed(seed)
            observations = [env.reset(seed=seed)[0]]
            infos = []
            for _ in range(3):
                observation, _, _, _, info = env.step(env.action_space.sample())
                observations.append(observation)
                infos.append(info)
            return observations, infos
        finally:
            env.close()

    first, first_infos = episode(7)
    second, second_infos = episode(7)
    for a, b in zip(first, second):
        assert np.array_equal(a["frame"], b["frame"]) and np.array_equal(a["position"], b["position"])
    for a, b in zip(first_infos, second_infos):
        assert np.array_equal(a["positions"], b["positions"]) and a["duration_s"] == b["duration_s"]
    other, _ = episode(8)
    assert not np.array_equal(first[0]["position"], other[0]["position"])


@pytest.mark.gl
def test_a_step_ends_on_the_frame_of_the_same_move_made_with_pemjs_world(gym):
    from pemj.sim import Gantry

    start, action = np.array([0.2, 0.7]), np.array([0.65, 0.3])
    env = _make(gym, path_frames=True)
    try:
        env.reset(options={"position": start})
        observation, reward, terminated, truncated, info = env.step(action.astype(np.float32).astype(np.float64))
    finally:
        env.close()
    with Gantry(SimConfig()) as gantry:
        gantry.reset(gantry.normalised_to_mm(start))
        move = gantry.move(action.astype(np.float32).astype(np.float64), frames=True)
    assert np.array_equal(observation["frame"], move.frames[-1])
    assert np.array_equal(info["frames"], move.frames)
    assert np.array_equal(info["positions"], move.positions) and np.array_equal(info["times_s"], move.times_s)
    assert info["duration_s"] == move.duration_s > 0 and info["settled"] == move.settled
    assert np.allclose(observation["position"], move.positions[-1], atol=1e-6)
    assert np.allclose(observation["position"], action, atol=0.001), "the move settles at its target"
    assert (reward, terminated, truncated) == (0.0, False, False)


@pytest.mark.gl
def test_frames_come_on_request_only_and_a_reward_function_is_used(gym):
    calls = []

    def reward(observation, action, info):
        calls.append((observation, action, info))
        return float(np.mean(observation["frame"])) / 255.0

    env = _make(gym, reward=reward)
    try:
        env.reset(seed=0)
        observation, value, _, _, info = env.step(np.array([0.4, 0.4], np.float32))
    finally:
        env.close()
    assert "frames" not in info and info["positions"].shape[1] == 2 and len(info["positions"]) >= 2
    assert len(calls) == 1 and calls[0][0] is observation and calls[0][2] is info
    assert value == pytest.approx(float(np.mean(observation["frame"])) / 255.0) and value > 0


@pytest.mark.gl
def test_render_gives_a_larger_colour_view_and_close_may_be_called_twice(gym):
    env = _make(gym, render_mode="rgb_array", render_size=128)
    try:
        env.reset(seed=1)
        view = env.render()
    finally:
        env.close()
        env.close()
    assert view.shape == (128, 128, 3) and view.dtype == np.uint8 and view.std() > 0
    plain = _make(gym)
    try:
        plain.reset(seed=1)
        assert plain.render() is None
    finally:
        plain.close()


@pytest.mark.gl
def test_another_scene_gives_another_world(gym):
    frames = []
    for kwargs in ({}, {"scene": "scene.xml"}, {"overrides": {"sim.scene": "scene.xml"}}):
        env = _make(gym, **kwargs)
        try:
            frames.append(env.reset(options={"position": (0.5, 0.5)})[0]["frame"])
        finally:
            env.close()
    assert not np.array_equal(frames[0], frames[1])
    assert np.array_equal(frames[1], frames[2])


@pytest.mark.gl
@pytest.mark.parametrize("kwargs, message", [
    ({"render_mode": "ansi"}, "render_mode must be None or 'rgb_array'"),
    ({"world": "lookup"}, "world must be one of gantry"),
    ({"scene": "no-such-scene.xml"}, "does not exist"),
    ({"overrides": {"sim.no_such_key": 1}}, "unknown key 'sim.no_such_key'"),
    ({"reward": 3}, "reward must be a function"),
])
def test_bad_arguments_are_one_line_errors(gym, kwargs, message):
    from pemj.gym_env import GantryCameraEnv

    with pytest.raises(PemjError, match=message) as error:
        GantryCameraEnv(**kwargs)
    assert "\n" not in str(error.value)


@pytest.mark.gl
def test_bad_actions_and_start_positions_are_one_line_errors(gym):
    env = _make(gym)
    try:
        env.reset(seed=0)
        with pytest.raises(PemjError, match="two finite numbers"):
            env.unwrapped.step(np.array([np.nan, 0.5]))
        with pytest.raises(PemjError, match="two numbers in"):
            env.reset(options={"position": (1.5, 0.0)})
    finally:
        env.close()


def test_pemj_imports_without_gymnasium_and_the_env_module_names_the_extra():
    code = ("import sys; sys.modules['gymnasium'] = None\n"
            "import pemj\n"
            "try:\n    import pemj.gym_env\nexcept ModuleNotFoundError as error:\n    print(error)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "pip install 'pemj[gym]'" in result.stdout
