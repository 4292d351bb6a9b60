"""The gantry: scene compiles and steps cleanly, names, moves with transients, clamping, samples,
determinism, after-the-fact rendering and checkpoints."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from pemj.world.assets import scene_path
from pemj.common.config import SimConfig
from pemj.common.errors import PemjError
from pemj.world.sim import Gantry

NAMED = {"BODY": "nbody", "GEOM": "ngeom", "JOINT": "njnt", "ACTUATOR": "nu", "SENSOR": "nsensor",
         "CAMERA": "ncam", "LIGHT": "nlight", "MATERIAL": "nmat", "TEXTURE": "ntex"}
"""Element kinds of the scene that must all carry a name (the world body excepted) → their count."""


@pytest.fixture
def gantry(sim_config):
    with Gantry(sim_config, render=False) as g:
        yield g


def test_scene_compiles_and_every_element_is_named():
    model = mujoco.MjModel.from_xml_path(str(scene_path("scene.xml")))
    assert model.ngeom >= 30 and model.nbody - 3 >= 10, "at least ten desk objects"
    for kind, count in NAMED.items():
        obj = getattr(mujoco.mjtObj, f"mjOBJ_{kind}")
        names = [mujoco.mj_id2name(model, obj, i) for i in range(1 if kind == "BODY" else 0, getattr(model, count))]
        assert names and all(names), f"unnamed {kind.lower()}"
        assert len(set(names)) == len(names)


def test_moves_step_without_mujoco_warnings(gantry):
    for target in ([1.0, 1.0], [0.0, 0.3], [2.0, -1.0], [0.5, 0.5]):
        gantry.move(target)
    gantry.drive_mm((785.0, 785.0))
    assert gantry.warnings() == {}
    assert all(w.number == 0 for w in gantry.data.warning)


@pytest.mark.parametrize("target", [(0.2, 0.9), (1.0, 0.0), (0.5, 0.5)])
def test_move_settles_at_the_target(gantry, sim_config, target):
    move = gantry.move(target)
    assert move.settled
    goal = np.array(target) * sim_config.motor_range_mm
    assert np.allclose(move.target_mm, goal)
    assert np.all(np.abs(move.positions_mm[-1] - goal) < sim_config.settle_position_mm)
    assert np.all(np.abs(gantry.velocity_mm_s) < sim_config.settle_velocity_mm_s)
    assert np.array_equal(gantry.position_mm, move.positions_mm[-1])
    assert np.allclose(move.positions, move.positions_mm / sim_config.motor_range_mm)


def test_out_of_range_commands_are_clamped(gantry):
    assert np.array_equal(gantry.move([-0.5, 3.0]).target_mm, [0.0, 750.0])
    assert np.array_equal(gantry.move_mm((-20.0, 900.0)).target_mm, [0.0, 785.0])
    assert np.array_equal(gantry.normalised_to_mm([1.5, -2.0]), [750.0, 0.0])
    assert np.allclose(gantry.mm_to_normalised([785.0, 375.0]), [785 / 750, 0.5])
    with pytest.raises(PemjError, match="finite"):
        gantry.move([np.nan, 0.5])


def test_a_long_move_has_real_transients(gantry):
    move = gantry.move([1.0, 0.0])
    x, t = move.positions_mm[:, 0], move.times_s
    speed = np.diff(x) / np.diff(t)
    assert 300.0 < speed.max() < 450.0, "finite top speed: the 0.4 m/s drive limit"
    assert 1.7 < move.duration_s < 3.0
    assert x[np.searchsorted(t, 0.02)] < 10.0, "rise: still near the start after 20 ms"
    assert x.max() < 750.0 + 0.5, "no overshoot beyond the settle tolerance"
    assert np.all(np.diff(t) > 0)


def test_samples_follow_the_path_spacing(gantry):
    move = gantry.move([0.4, 0.3])
    steps = np.linalg.norm(np.diff(move.positions_mm, axis=0), axis=1)
    path = steps.sum()
    assert len(move) == pytest.approx(path + 2, abs=2)
    assert np.all(steps[:-1] < 1.6) and np.all(steps[1:-1] > 0.4)
    coarse = dataclasses.replace(gantry.config, sample_spacing_mm=10.0)
    with Gantry(coarse, render=False) as other:
        assert len(other.move([0.4, 0.3])) == pytest.approx(path / 10 + 2, abs=2)


def test_zero_length_move_has_start_and_end(gantry):
    gantry.reset((100.0, 200.0))
    move = gantry.move_mm((100.0, 200.0))
    assert len(move) == 2 and move.settled
    assert np.allclose(move.positions_mm, [[100.0, 200.0]] * 2)


def test_timeout_ends_an_unsettled_move(sim_config):
    with Gantry(dataclasses.replace(sim_config, move_timeout_s=0.2), render=False) as g:
        move = g.move([1.0, 1.0])
    assert not move.settled
    assert move.duration_s == pytest.approx(0.2, abs=0.002)


def test_reset_puts_the_carriage_at_rest(gantry):
    gantry.move([0.7, 0.2])
    gantry.reset((300.0, 50.0))
    assert np.array_equal(gantry.position_mm, [300.0, 50.0])
    assert gantry.time_s == 0.0 and np.all(gantry.velocity_mm_s == 0.0)
    assert len(gantry.move_mm((300.0, 50.0))) == 2


COMMANDS = ([0.3, 0.8], [0.9, 0.1], [0.31, 0.79], [0.0, 0.0])
SHORT_COMMANDS = ([0.1, 0.15], [0.12, 0.05], [0.02, 0.0])
"""Short moves (a few hundred samples) for the tests that render every sample with GL."""


def _replay(gantry, frames, commands=COMMANDS):
    gantry.reset()
    return [gantry.move(c, frames=frames) for c in commands]


def test_same_commands_same_positions_and_fake_frames(sim_config):
    runs = []
    for _ in range(2):
        with Gantry(sim_config, fake_camera=True) as g:
            runs.append(_replay(g, frames=True))
    for a, b in zip(*runs):
        assert np.array_equal(a.positions_mm, b.positions_mm) and np.array_equal(a.times_s, b.times_s)
        assert np.array_equal(a.frames, b.frames)


@pytest.mark.gl
def test_same_commands_same_frames_and_render_states_matches(sim_config):
    with Gantry(sim_config) as g:
        first = _replay(g, frames=True, commands=SHORT_COMMANDS)
        second = _replay(g, frames=True, commands=SHORT_COMMANDS)
        for a, b in zip(first, second):
            assert np.array_equal(a.positions_mm, b.positions_mm) and np.array_equal(a.frames, b.frames)
        g.reset()
        move = g.move(SHORT_COMMANDS[0])
        before = g.state()
        chosen = [0, 7, len(move) // 2, len(move) - 1]
        assert np.array_equal(g.render_states(move, chosen), first[0].frames[chosen])
        assert np.array_equal(g.state(), before), "render_states restores the state"
        assert not np.array_equal(first[0].frames[0], first[0].frames[-1]), "distinct places, distinct frames"


def test_render_states_with_fake_camera(sim_config):
    with Gantry(sim_config, fake_camera=True) as g:
        move = g.move([0.6, 0.6], frames=True)
        assert np.array_equal(g.render_states(move, [0, 3, len(move) - 1]), move.frames[[0, 3, -1]])
        assert move.frames.shape == (len(move), 64, 64) and move.frames.dtype == np.uint8


def test_checkpoint_gives_bit_identical_continuation(gantry, sim_config):
    gantry.move([0.2, 0.2])
    checkpoint = gantry.state()
    expected = [gantry.move(c) for c in COMMANDS]
    with Gantry(sim_config, render=False) as other:
        other.restore(checkpoint)
        for a, b in zip(expected, (other.move(c) for c in COMMANDS)):
            assert np.array_equal(a.positions_mm, b.positions_mm) and np.array_equal(a.times_s, b.times_s)
    with pytest.raises(PemjError, match="checkpoint"):
        gantry.restore(checkpoint[:-1])


def test_frames_need_a_camera(gantry):
    with pytest.raises(PemjError, match="render=False"):
        gantry.move([0.5, 0.5], frames=True)


def test_bad_scene_is_reported(tmp_path):
    with pytest.raises(PemjError, match="does not exist"):
        Gantry(SimConfig(scene=str(tmp_path / "none.xml")), render=False)
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body name='b'><joint name='x' type='slide'/>")
    with pytest.raises(PemjError, match="does not compile"):
        Gantry(SimConfig(scene=str(broken)), render=False)
    mismatched = tmp_path / "mismatched.xml"
    mismatched.write_text("<mujoco>\n<worldbody>\n<body>\n</worldbody>\n</mujoco>\n")
    with pytest.raises(PemjError, match="does not compile") as refused:
        Gantry(SimConfig(scene=str(mismatched)), render=False)
    message = str(refused.value)  # MuJoCo's whole text, on one line: what is wrong and where
    assert "\n" not in message and "MISMATCHED_ELEMENT" in message and "Line number=3" in message
    unnamed = tmp_path / "unnamed.xml"
    unnamed.write_text("<mujoco><worldbody><body><joint type='slide'/><geom size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(PemjError, match="no camera named 'down'"):
        Gantry(SimConfig(scene=str(unnamed)), render=False)


def test_the_gantrys_look_point_is_its_carriage_position_bit_for_bit():
    """Where the camera looks (pemj.world.sim.look_point_mm) is, on the gantry, exactly the carriage position the runs
    logged before the bodies: so path_mm, the coverage and the figures of gantry runs did not change a bit."""
    gantry = Gantry(SimConfig(), render=False)
    rng = np.random.default_rng(3)
    for _ in range(5):
        move = gantry.move(rng.random(2))
        assert np.array_equal(move.look_mm, move.joint_positions)
        assert np.all(move.heading_deg == 0.0)
    assert np.array_equal(gantry.look_mm, gantry.position_mm)
    assert np.array_equal(gantry.look_at(np.array([[0.2, 0.4]])), np.array([[150.0, 300.0]]))


def test_an_arm_maps_commands_onto_its_ctrlranges_and_its_view_turns_with_the_joints():
    import math

    arm = Gantry(SimConfig(scene="scene_v3_arm3.xml"), render=False)
    assert arm.motor_names == ("j1", "j2", "j3") and arm.joint_units == ("deg", "deg", "deg")
    ctrl_deg = np.degrees(arm.model.actuator_ctrlrange)
    assert np.allclose(arm.command_range, ctrl_deg, rtol=0, atol=1e-12)
    assert np.allclose(arm.command_to_joint(np.zeros(3)), ctrl_deg[:, 0]) and np.allclose(
        arm.command_to_joint(np.ones(3)), ctrl_deg[:, 1])
    p = np.array([0.2, 0.5, 0.9])
    assert np.allclose(arm.normalise(arm.command_to_joint(p)), p, rtol=0, atol=1e-15)
    move = arm.move(p)
    assert move.settled and move.joint_positions.shape[1] == 3
    assert np.allclose(move.positions[-1], p, atol=math.radians(0.5) / np.radians(np.ptp(ctrl_deg, axis=1)).min())
    # the heading is the sum of the joint angles (mjcf/arm3.xml), wrapped to (-180, 180]
    expected = (move.joint_positions[-1].sum() + 180.0) % 360.0 - 180.0
    assert move.heading_deg[-1] == pytest.approx(expected, abs=1e-6)
    path = np.linalg.norm(np.diff(move.look_mm, axis=0), axis=1).sum()
    assert path > 0.0 and len(move) > 2


def test_the_motor_sample_is_seeded_and_fills_the_command_box():
    from pemj.world.dataset import motor_sample

    a, b, other = motor_sample(3, 4096, 0), motor_sample(3, 4096, 0), motor_sample(3, 4096, 1)
    assert np.array_equal(a, b) and not np.array_equal(a, other)
    assert a.shape == (4096, 3) and a.min() >= 0.0 and a.max() < 1.0
    from scipy.stats import qmc

    # space-filling: a lower (centred L2) discrepancy than independent uniform draws of the same size
    uniform = np.random.default_rng(0).random((4096, 3))
    assert qmc.discrepancy(a) < qmc.discrepancy(uniform) / 4
