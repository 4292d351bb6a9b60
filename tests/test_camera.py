"""Camera: 64×64 grayscale uint8 frames, BT.601 luma, validation; FakeCamera without GL."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pemj.assets import scene_path
from pemj.camera import Camera, FakeCamera, to_gray
from pemj.errors import PemjError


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
