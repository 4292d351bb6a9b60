"""The Gymnasium environment pemj/GantryCamera-v0: Gymnasium's checker, seeding, and the same move as pemj's world."""

import subprocess
import sys
import warnings

import numpy as np
import pytest

import pemj
from pemj.common.config import SimConfig
from pemj.common.errors import PemjError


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
@pytest.mark.parametrize("env_id", sorted(pemj.GYMNASIUM_BODY_ENV_IDS))
def test_each_body_has_an_environment_that_passes_the_checker_and_is_seeded(gym, env_id):
    """The arms' environments (docs/bodies.md): N-D action and position spaces, Gymnasium's checker without a
    warning, the same seed → the same frames, the view turning with the joints (the heading in ``info``)."""
    from gymnasium.utils.env_checker import check_env

    joints = int(env_id.split("Arm")[1][0])

    def episode(seed):
        env = gym.make(env_id)
        try:
            env.action_space.seed(seed)
            observations = [env.reset(seed=seed)[0]]
            headings = [env.step(env.action_space.sample())[4]["heading_deg"] for _ in range(3)]
            observations.append(env.step(env.action_space.sample())[0])
            return observations, headings
        finally:
            env.close()

    env = gym.make(env_id)
    try:
        assert env.action_space.shape == (joints,) and env.observation_space["position"].shape == (joints,)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
    finally:
        env.close()
    assert [str(w.message) for w in caught] == []
    first, headings = episode(5)
    second, _ = episode(5)
    for a, b in zip(first, second):
        assert np.array_equal(a["frame"], b["frame"]) and np.array_equal(a["position"], b["position"])
    assert len(set(headings)) == 3


def test_a_body_id_refuses_another_scene_instead_of_giving_another_body(gym):
    """``gym.make("pemj/Arm3Camera-v0", scene="scene_v3.xml")`` once gave the gantry under the arm's id, and
    ``overrides={"sim.scene": …}`` was silently replaced by the arm: either is now one line naming the id to use."""
    from pemj.common.errors import PemjError

    for options in ({"scene": "scene_v3.xml"}, {"overrides": {"sim.scene": "scene_v3_arm7.xml"}},
                    {"overrides": ["sim.scene=scene_v3.xml"]}):
        with pytest.raises(PemjError, match=r"this environment id is the body of scene_v3_arm3.xml, not .*; for "
                                            r"another scene make pemj/GantryCamera-v0 with scene="):
            gym.make("pemj/Arm3Camera-v0", **options)


@pytest.mark.gl
def test_the_same_seed_gives_the_same_observations_and_another_seed_others(gym):
    def episode(seed):
        env = _make(gym, path_info=True)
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
    from pemj.world.sim import Gantry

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
    assert observation["frame"].shape == (64, 64, 1) and np.array_equal(observation["frame"][:, :, 0], move.frames[-1])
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

    env = _make(gym, reward=reward, path_info=True)
    try:
        env.reset(seed=0)
        observation, value, _, _, info = env.step(np.array([0.4, 0.4], np.float32))
    finally:
        env.close()
    assert "frames" not in info and info["positions"].shape[1] == 2 and len(info["positions"]) >= 2
    assert info["samples"] == len(info["positions"])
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
    ({"world": "moon"}, "world must be one of gantry, lookup"),
    ({"overrides": {"goals.fixed": True}}, "the override goals.fixed would be ignored"),
    ({"overrides": {"run.iterations": 10}}, "reads only the sim section"),
    ({"overrides": {"dataset.authors_folder": "photos"}}, "gives the look-up world's frames"),
    ({"world": "gantry", "overrides": {"sim.world": "lookup"}}, "disagree"),
    ({"scene": "no-such-scene.xml"}, "does not exist"),
    ({"overrides": {"sim.no_such_key": 1}}, "unknown key 'sim.no_such_key'"),
    ({"reward": 3}, "reward must be a function"),
])
def test_bad_arguments_are_one_line_errors(gym, kwargs, message):
    from pemj.world.gym_env import GantryCameraEnv

    with pytest.raises(PemjError, match=message) as error:
        GantryCameraEnv(**kwargs)
    assert "\n" not in str(error.value)


@pytest.mark.gl
def test_bad_actions_and_start_positions_are_one_line_errors(gym):
    env = _make(gym)
    try:
        env.reset(seed=0)
        with pytest.raises(PemjError, match="2 finite numbers"):
            env.unwrapped.step(np.array([np.nan, 0.5]))
        with pytest.raises(PemjError, match="2 numbers in"):
            env.reset(options={"position": (1.5, 0.0)})
    finally:
        env.close()


def test_pemj_imports_without_gymnasium_and_the_env_module_names_the_extra():
    code = ("import sys; sys.modules['gymnasium'] = None\n"
            "import pemj\n"
            "try:\n    import pemj.world.gym_env\nexcept ModuleNotFoundError as error:\n    print(error)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "pip install 'pemj[gym]'" in result.stdout


@pytest.mark.gl
def test_the_bare_frame_is_an_option_and_the_default_info_has_a_fixed_size(gym):
    bare = _make(gym, frame_channel_axis=False)
    channel = _make(gym)
    try:
        assert bare.observation_space["frame"].shape == (64, 64)
        assert channel.observation_space["frame"].shape == (64, 64, 1)
        a, b = bare.reset(seed=3)[0]["frame"], channel.reset(seed=3)[0]["frame"]
        assert np.array_equal(a, b[:, :, 0])
        info = channel.step(np.array([0.3, 0.6], np.float32))[4]
    finally:
        bare.close()
        channel.close()
    assert set(info) == {"samples", "settled", "target", "look_mm", "heading_deg", "duration_s"}


VECTOR_SCRIPT = """
import sys, numpy as np, gymnasium as gym, pemj
mode = sys.argv[1]
envs = gym.make_vec(pemj.GYMNASIUM_ENV_ID, 2, vectorization_mode=mode, **({{}} if len(sys.argv) < 3 else
                    {{"config_files": [sys.argv[2]], "world": "lookup"}}))
observations, infos = envs.reset(seed=0)
for _ in range(3):
    observations, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
envs.close()
print(observations["frame"].shape, infos["samples"].shape, infos["target"].shape)
"""


@pytest.mark.gl
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_with_defaults_steps_two_environments_in_both_modes(gym, mode, tmp_path):
    """Async's default start method on Linux is fork: the environment opens no GL until its first reset, so
    the forked children open their own (a context made in the parent would hang them)."""
    script = tmp_path / "vector.py"
    script.write_text(VECTOR_SCRIPT.format())
    done = subprocess.run([sys.executable, str(script), mode], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "(2, 64, 64, 1) (2,) (2, 2)"


@pytest.mark.gl
def test_the_look_up_world_through_gym_make(gym, tiny_cache):
    from pathlib import Path

    tiny = str(Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml")
    env = _make(gym, config_files=[tiny], world="lookup", render_mode="rgb_array", path_info=True)
    try:
        assert env.unwrapped.gantry.__class__.__name__ == "LookupWorld"
        observation, _ = env.reset(options={"position": (0.0, 0.0)})
        observation, _, _, _, info = env.step(np.array([0.5, 0.5], np.float32))
        view = env.render()
    finally:
        env.close()
    assert observation["frame"].shape == (64, 64, 1) and "duration_s" not in info
    assert info["positions"][0].tolist() == [0.0, 0.0] and np.allclose(info["positions"][-1], [0.5, 0.5], atol=0.04)
    assert view.shape == (256, 256, 3)
    from gymnasium.utils.env_checker import check_env

    checked = _make(gym, config_files=[tiny], world="lookup")
    try:
        check_env(checked.unwrapped)
    finally:
        checked.close()


@pytest.mark.gl
def test_stable_baselines3_sees_an_image_and_its_checker_passes(gym):
    """SB3 takes a Box of uint8 in [0, 255] with the channel last (1, 3 or 4 channels) for an image, which its
    CNN policies scale by 255; its checker passes, with only its advice to use [-1, 1] actions (the README says
    why the space is [0, 1]²)."""
    env = _make(gym)
    try:
        frame = env.observation_space["frame"]
        assert frame.dtype == np.uint8 and frame.shape[-1] in (1, 3, 4) and len(frame.shape) == 3
        assert np.all(frame.low == 0) and np.all(frame.high == 255)
        env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
        from stable_baselines3.common.preprocessing import is_image_space

        assert is_image_space(frame)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env_checker.check_env(env.unwrapped, warn=True)
    finally:
        env.close()
    messages = [str(w.message) for w in caught]
    assert all("symmetric and normalized Box action space" in message for message in messages), messages
