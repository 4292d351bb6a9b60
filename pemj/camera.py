"""The one place that touches GL: 64×64 grayscale frames from a named MJCF camera.

:class:`Camera` wraps :class:`mujoco.Renderer`; :class:`FakeCamera` makes a deterministic
synthetic frame from the carriage position without any GL, for tests of other modules.
Frames are ``(64, 64) uint8``; row 0 is the far +y edge of the view and column 0 the −x edge
(the camera looks straight down, image up = world +y, image right = world +x).

Grayscale uses the ITU-R BT.601 luma weights Y = 0.299 R + 0.587 G + 0.114 B, rounded to the
nearest integer: the weights of OpenCV's ``cvtColor(BGR2GRAY)``, which the authors used (AC §2.1).
The shipped scene is gray already (R = G = B), so the conversion changes nothing there.
"""

from __future__ import annotations

from pemj import gl

gl.ensure_backend(required=False)

import mujoco  # noqa: E402  (after the backend choice, on purpose)
import numpy as np  # noqa: E402

from pemj.errors import PemjError  # noqa: E402

FRAME_SIZE = 64
"""Frame side in pixels (the CAE input, AC §2.1)."""
LUMA_WEIGHTS = np.array([0.299, 0.587, 0.114])
"""ITU-R BT.601 R, G, B weights (OpenCV's BGR2GRAY, used by the authors, AC §2.1)."""
CAMERA_NAME = "down"
"""The carriage camera of ``mjcf/gantry.xml``."""
GANTRY_GEOM_GROUP = 1
"""Geom group of the robot's own parts (``mjcf/gantry.xml``): hidden from the carriage camera, which
looks down past them (a camera set higher than the carriage, as a scene may place it, would see
the carriage's top instead of the desk)."""


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """RGB (..., 3) uint8 → luma (...) uint8 with :data:`LUMA_WEIGHTS`, rounded half to even."""
    return np.rint(rgb.astype(np.float32) @ LUMA_WEIGHTS.astype(np.float32)).astype(np.uint8)


class Camera:
    """Offscreen renderer of one named camera at ``size`` × ``size`` pixels.

    Creating it creates the GL context (:func:`pemj.gl.ensure_backend` must find a backend,
    else a :class:`PemjError` names the packages to install). Call :meth:`close` when done,
    or use it as a context manager.
    """

    def __init__(self, model: mujoco.MjModel, name: str = CAMERA_NAME, size: int = FRAME_SIZE) -> None:
        self.backend = gl.ensure_backend()
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
            raise PemjError(f"the scene has no camera named '{name}'; name the carriage camera '{name}'")
        if model.vis.global_.offwidth < size or model.vis.global_.offheight < size:
            raise PemjError(f"the scene's offscreen buffer is smaller than {size}x{size}; add "
                            f'<visual><global offwidth="{size}" offheight="{size}"/></visual>')
        self.name = name
        self.size = size
        self.model = model
        self._renderer = mujoco.Renderer(model, size, size)
        self._rgb = np.empty((size, size, 3), np.uint8)
        self._option = mujoco.MjvOption()
        self._option.geomgroup[GANTRY_GEOM_GROUP] = 0
        self.fovy_deg = float(model.cam_fovy[model.camera(name).id])

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The frame seen in ``data``'s current kinematics, (size, size) uint8 grayscale.

        ``data`` must have had at least :func:`mujoco.mj_kinematics` run on its ``qpos``.
        """
        self._renderer.update_scene(data, self.name, scene_option=self._option)
        self._renderer.render(out=self._rgb)
        return to_gray(self._rgb)

    def render_rgb(self, data: mujoco.MjData) -> np.ndarray:
        """The same view in colour, (size, size, 3) uint8 (a fresh copy)."""
        self._renderer.update_scene(data, self.name, scene_option=self._option)
        return self._renderer.render().copy()

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> "Camera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


FAKE_PERIOD_MM = 97.0
"""Spatial period of the :class:`FakeCamera` pattern, mm (any value not a divisor of the 5 mm grid)."""


class FakeCamera:
    """A GL-free stand-in: a smooth synthetic frame that is a deterministic function of position.

    Nearby positions give similar frames and distant ones different frames, like the real
    camera; ``render(data)`` reads the carriage position from the joint sensors of ``model``
    (in metres) so it can replace :class:`Camera` inside :class:`pemj.sim.Gantry`, and
    :meth:`frame_at` serves tests that have no model at all.
    """

    backend = "fake"

    def __init__(self, model: mujoco.MjModel | None = None, name: str = CAMERA_NAME,
                 size: int = FRAME_SIZE) -> None:
        self.name = name
        self.size = size
        self.model = model
        self.fovy_deg = 0.0
        pixel = np.arange(size) - (size - 1) / 2.0
        self._dy, self._dx = np.meshgrid(-pixel, pixel, indexing="ij")
        if model is not None:
            self._qpos = [model.jnt_qposadr[model.joint(axis).id] for axis in ("x", "y")]

    def frame_at(self, position_mm: np.ndarray) -> np.ndarray:
        """The synthetic frame at carriage position ``position_mm`` (2,) mm, (size, size) uint8."""
        x_mm = float(position_mm[0]) + 3.4 * self._dx
        y_mm = float(position_mm[1]) + 3.4 * self._dy
        k = 2 * np.pi / FAKE_PERIOD_MM
        value = (np.sin(k * x_mm) * np.cos(0.7 * k * y_mm)
                 + 0.5 * np.sin(0.31 * k * (x_mm + 2 * y_mm)) + 0.25 * np.cos(0.13 * k * (x_mm - y_mm)))
        return np.clip(np.rint(128 + 70 * value), 0, 255).astype(np.uint8)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The synthetic frame at ``data``'s carriage position, (size, size) uint8."""
        return self.frame_at(np.array([data.qpos[i] for i in self._qpos]) * 1000.0)

    def close(self) -> None:
        """Nothing to free."""

    def __enter__(self) -> "FakeCamera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
