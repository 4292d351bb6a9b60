"""Camera: 64×64 grayscale uint8 frames, BT.601 luma, validation; FakeCamera without GL."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pemj.world import gl
from pemj.world.assets import scene_path
from pemj.world.camera import Camera, FakeCamera, to_gray
from pemj.common.errors import PemjError


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(scene_path("scene.xml")))


def _data_at(model, x_mm, y_mm):
    data = mujoco.MjData(model)
    data.qpos[model.joint("x").qposadr[0]] = x_mm / 1000.0
    data.qpos[model.joint("y").qposadr[0]] = y_mm / 1000.0
    mujoco.mj_forward(model, data)
    return data


def test_luma_weights_are_bt601():
    rgb = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255], [10, 10, 10]]], np.uint8)
    assert to_gray(rgb).tolist() == [[76, 150, 29, 255, 10]]
    assert to_gray(rgb).dtype == np.uint8


@pytest.mark.gl
def test_frame_is_64x64_gray_uint8_and_deterministic(model):
    with Camera(model) as camera:
        data = _data_at(model, 400.0, 400.0)
        frame = camera.render(data)
        assert frame.shape == (64, 64) and frame.dtype == np.uint8
        assert frame.std() > 5.0
        assert np.array_equal(frame, camera.render(data))
        assert np.array_equal(frame, to_gray(camera.render_rgb(data)))


@pytest.mark.gl
def test_near_views_are_similar_and_far_views_distinct(model):
    with Camera(model) as camera:
        here = camera.render(_data_at(model, 300.0, 300.0)).astype(float)
        near = camera.render(_data_at(model, 305.0, 300.0)).astype(float)
        far = camera.render(_data_at(model, 600.0, 100.0)).astype(float)
    assert 0 < np.abs(here - near).mean() < 0.5 * np.abs(here - far).mean()


@pytest.mark.gl
def test_camera_validates_name_and_buffer(model):
    with pytest.raises(PemjError, match="no camera named 'nose'"):
        Camera(model, "nose")
    with pytest.raises(PemjError, match="offwidth"):
        Camera(model, size=4096)


def test_fake_camera_is_smooth_and_deterministic(model):
    camera = FakeCamera(model)
    data = _data_at(model, 200.0, 100.0)
    frame = camera.render(data)
    assert frame.shape == (64, 64) and frame.dtype == np.uint8
    assert np.array_equal(frame, camera.frame_at(np.array([200.0, 100.0])))
    near = camera.frame_at(np.array([205.0, 100.0])).astype(float)
    far = camera.frame_at(np.array([600.0, 500.0])).astype(float)
    assert 0 < np.abs(frame - near).mean() < 0.5 * np.abs(frame - far).mean()


@pytest.fixture(scope="module")
def wide():
    """The wide scene's (v2, scene_wide.xml: its margin is a plane under the desk plane) gantry and poses to
    render: samples of real moves and random places."""
    from pemj.common.config import SimConfig
    from pemj.world.sim import Gantry

    if not gl.backend():
        pytest.skip("no GL")
    with Gantry(SimConfig(scene="scene_wide.xml")) as gantry:
        rng = np.random.default_rng(13)
        samples = [gantry.move(rng.random(2)).qpos for _ in range(4)]
        poses = np.concatenate([q[np.linspace(0, len(q) - 1, 12).astype(int)] for q in samples])
        places = np.tile(gantry.data.qpos, (60, 1))
        places[:, [model_axis(gantry.model, axis) for axis in ("x", "y")]] = rng.uniform(-0.005, 0.790, (60, 2))
        yield gantry, np.concatenate([poses, places])


def model_axis(model, axis):
    return model.joint(axis).qposadr[0]


def _renderer_frames(model, data, poses):
    """Frames of :class:`mujoco.Renderer` (what :class:`Camera` wrapped before it made the calls itself)."""
    from pemj.world.camera import GANTRY_GEOM_GROUP

    option = mujoco.MjvOption()
    option.geomgroup[GANTRY_GEOM_GROUP] = 0
    frames = []
    with mujoco.Renderer(model, 64, 64) as renderer:
        for row in poses:
            data.qpos[:] = row
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, "down", scene_option=option)
            frames.append(to_gray(renderer.render()))
    return np.array(frames)


@pytest.mark.gl
def test_frames_are_byte_identical_to_mujoco_renderer(wide):
    gantry, poses = wide
    model, data = gantry.model, gantry.data
    expected = _renderer_frames(model, data, poses)
    single = []
    for row in poses:
        data.qpos[:] = row
        mujoco.mj_forward(model, data)
        single.append(gantry.camera.render(data))
    assert np.array_equal(np.array(single), expected)
    assert np.array_equal(gantry.camera.render_poses(data, poses), expected)
    distinct_poses = len(np.unique(poses, axis=0))
    assert len(np.unique(expected.reshape(len(expected), -1), axis=0)) == distinct_poses, "distinct views"


@pytest.mark.gl
def test_render_poses_equals_single_renders_for_any_batch(wide):
    gantry, poses = wide
    model, data = gantry.model, gantry.data
    single = []
    for row in poses:
        data.qpos[:] = row
        mujoco.mj_forward(model, data)
        single.append(gantry.camera.render(data))
    single = np.array(single)
    for start, count in ((0, 1), (3, 17), (20, 16), (0, len(poses))):
        batch = gantry.camera.render_poses(data, poses[start:start + count])
        assert batch.shape == (count, 64, 64) and batch.dtype == np.uint8
        assert np.array_equal(batch, single[start:start + count])
        assert np.array_equal(data.qpos, poses[start + count - 1]), "data is left at the last pose"
    assert gantry.camera.render_poses(data, poses[:0]).shape == (0, 64, 64)


@pytest.mark.gl
def test_a_closed_camera_says_so(model):
    data = _data_at(model, 400.0, 400.0)
    camera = Camera(model)
    camera.close()
    camera.close()
    with pytest.raises(PemjError, match="closed"):
        camera.render(data)


def test_fake_camera_renders_poses(model):
    camera = FakeCamera(model)
    data = mujoco.MjData(model)
    poses = np.tile(data.qpos, (3, 1))
    poses[:, model.joint("x").qposadr[0]] = [0.1, 0.2, 0.3]
    frames = camera.render_poses(data, poses)
    assert frames.shape == (3, 64, 64)
    assert np.array_equal(frames[1], camera.frame_at(np.array([200.0, 0.0])))


def test_covering_depth_is_the_footprint_inside_the_plane():
    from pemj.world.camera import covering_depth, view_corner_rays

    down = np.eye(3)  # MuJoCo's camera frame: it looks along its −z, here world −z; image up = world +y
    rays = view_corner_rays(down, fovy_deg=90.0, size=64, guard_pixels=0.0)
    assert np.allclose(np.abs(rays), 1.0)
    flat, origin = np.eye(3), np.zeros(3)
    above = np.array([0.0, 0.0, 1.0])
    assert covering_depth(above, rays, origin, flat, np.array([1.01, 1.01]), (0.01, 10.0)) == pytest.approx(1.0)
    assert covering_depth(above, rays, origin, flat, np.array([0.99, 5.0]), (0.01, 10.0)) is None, "too narrow"
    assert covering_depth(above + [0.05, 0, 0], rays, origin, flat, np.array([1.01, 1.01]), (0.01, 10.0)) is None
    assert covering_depth(-above, rays, origin, flat, np.array([5.0, 5.0]), (0.01, 10.0)) is None, "camera behind"
    assert covering_depth(above, rays, origin, flat, np.array([5.0, 5.0]), (0.01, 0.5)) is None, "beyond far"
    tilted = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.2), -np.sin(0.2)], [0.0, np.sin(0.2), np.cos(0.2)]])
    assert covering_depth(above, rays, origin, tilted, np.array([5.0, 5.0]), (0.01, 10.0)) > 1.0, "farthest corner"
    widened = view_corner_rays(down, fovy_deg=90.0, size=64, guard_pixels=2.0)
    assert covering_depth(above, widened, origin, flat, np.array([1.01, 1.01]), (0.01, 10.0)) is None, "guard"


@pytest.mark.gl
def test_hiding_the_margin_under_the_desk_keeps_every_byte(wide):
    gantry, poses = wide
    model, data = gantry.model, gantry.data
    half_view_mm = 600.0 * np.tan(np.radians(53.0 / 2))
    first_inside_mm = -207.5 + half_view_mm  # the desk's −x edge (scene.xml) plus half the view
    edge_mm = first_inside_mm + np.linspace(-15.0, 15.0, 31)
    edges = np.tile(poses[0], (2 * len(edge_mm), 1))
    edges[:len(edge_mm), model_axis(model, "x")] = edge_mm / 1000.0
    edges[:len(edge_mm), model_axis(model, "y")] = 0.4
    edges[len(edge_mm):, model_axis(model, "x")] = 0.4
    edges[len(edge_mm):, model_axis(model, "y")] = (785.0 - edge_mm) / 1000.0
    every = np.concatenate([poses, edges])
    hidden = []
    for row in every:
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        hidden.append(gantry.camera.hidden_planes(data))
    margin = model.geom("desk_margin").id
    assert {frozenset(h) for h in hidden} == {frozenset(), frozenset({margin})}
    assert 20 < sum(map(bool, hidden)) < len(every) - 20, "both cases are exercised"
    with Camera(model, hide_occluded=False) as plain:
        assert np.array_equal(gantry.camera.render_poses(data, every), plain.render_poses(data, every))
    assert model.geom_group[margin] == 0, "the world's model is left as it was"


@pytest.mark.gl
def test_pemj_bench_world_reports_rendering_with_and_without_hidden_planes(capsys):
    """In world v2 (scene_wide.xml, whose margin plane the desk plane can cover), beside no other world."""
    from pemj.cli import main

    tiny = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml")
    assert main(["bench", "world", "--config", tiny, "--set", "sim.scene=scene_wide.xml", "--repeats", "1",
                 "--quick"]) == 0
    out = capsys.readouterr().out
    assert "frames/s drawing every plane, in rotation" in out
    share = float(out.split("of the poses leave a hidden plane out")[0].rsplit(";", 1)[1].strip().rstrip("%"))
    assert 10 < share < 90, "the diagonal runs from outside the desk's cover through it and out again"
    assert "full scan" in out and "extrapolated" in out and "world v2" not in out


@pytest.mark.gl
def test_pemj_bench_world_times_world_v2_beside_the_default_world_in_rotation(capsys):
    from pemj.cli import main

    tiny = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml")
    assert main(["bench", "world", "--config", tiny, "--repeats", "1", "--quick"]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("render, world v2"))
    ratio = float(line.split("frame costs ")[1].split(" x")[0])
    assert 0 < ratio < 1.5 and "scene_wide.xml" in line


@pytest.mark.gl
def test_a_camera_left_open_at_exit_is_closed_quietly():
    import subprocess
    import sys

    script = ("import pemj\n"  # first, as every entry point does (pemj.common.numerics)
              "import mujoco\n"
              "from pemj.world.assets import scene_path\n"
              "from pemj.world.camera import Camera\n"
              "camera = Camera(mujoco.MjModel.from_xml_path(str(scene_path('scene.xml'))))\n"
              "print(camera.backend)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() in ("egl", "osmesa")
    assert done.stderr == "", "no traceback from freeing GL at interpreter shutdown"


@pytest.mark.gl
def test_a_plane_too_close_behind_its_cover_is_still_drawn():
    """Planes closer than the depth buffer can tell apart could fight for pixels in a full render, so the
    camera leaves out only a plane well behind its cover."""
    def two_planes(gap_m):
        return mujoco.MjModel.from_xml_string(f"""
        <mujoco>
          <visual><global offwidth="64" offheight="64"/><quality shadowsize="0"/></visual>
          <worldbody>
            <light directional="true" dir="0 0 -1"/>
            <geom name="top" type="plane" size="1 1 0.1" rgba="0.6 0.6 0.6 1"/>
            <geom name="under" type="plane" pos="0 0 {-gap_m}" size="2 2 0.1" rgba="0.2 0.2 0.2 1"/>
            <camera name="down" pos="0 0 0.6" fovy="53"/>
          </worldbody>
        </mujoco>""")

    for gap_m, expected in ((1e-3, {"under"}), (1e-6, set())):
        model = two_planes(gap_m)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        with Camera(model) as camera:
            assert {model.geom(g).name for g in camera.hidden_planes(data)} == expected, gap_m
            with Camera(model, hide_occluded=False) as plain:
                assert np.array_equal(camera.render(data), plain.render(data))
