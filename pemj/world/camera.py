"""The one place that touches GL: 64×64 grayscale frames from a named MJCF camera.

:class:`Camera` makes MuJoCo's rendering calls itself (a GL context, an ``MjrContext``, an
``MjvScene``): the calls :class:`mujoco.Renderer` makes, and its bytes, without its per-frame Python
work; :meth:`Camera.render_poses` renders a batch of joint positions in one call. :class:`FakeCamera`
makes a deterministic synthetic frame from the carriage position without any GL, for tests of other
modules.
Frames are ``(64, 64) uint8``; row 0 is the far +y edge of the view and column 0 the −x edge
(the camera looks straight down, image up = world +y, image right = world +x).

Grayscale uses the ITU-R BT.601 luma weights Y = 0.299 R + 0.587 G + 0.114 B, rounded to the
nearest integer: the weights of OpenCV's ``cvtColor(BGR2GRAY)``, which the authors used (AC §2.1).
The shipped scene is gray already (R = G = B), so the conversion changes nothing there.

One frame, one read-back (issue 13): drawing several poses into tiles of one offscreen buffer with a
single read-back was measured and not taken. Viewports at an offset round vertex positions
differently, so 15 % of frames differ from single renders at 16 tiles (a few edge pixels each, up to
109 gray levels); drawing each pose at the origin and copying it into a tile on the GPU keeps the
bytes but is no faster: on llvmpipe a frame's cost is drawing the geometry (above all the desk
planes' render grids, ``size[2]`` = 10 mm), not the read-back.

Hidden planes are not drawn (issue 13): a plane that lies wholly behind a nearer, opaque, finite plane
which covers the whole view (the wide scene's margin under the desk, whenever the view is inside the
desk) cannot change a pixel, so it is left out of the frame; the check is geometric, per pose
(:func:`covering_depth`), with :data:`OCCLUSION_GUARD_PIXELS` of slack, and the frames stay those of
:class:`mujoco.Renderer`, byte for byte.
"""

from __future__ import annotations

import atexit
import copy
import weakref

from pemj.world import gl
gl.ensure_backend(required=False)

import mujoco  # noqa: E402  (after the backend choice, on purpose)
import numpy as np  # noqa: E402

from pemj.common.errors import PemjError  # noqa: E402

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


FONT_SCALE = mujoco.mjtFontScale.mjFONTSCALE_150
"""Font scale of the ``MjrContext`` (:class:`mujoco.Renderer`'s default; frames carry no text)."""
MAX_GEOMS = 10000
"""Geoms an ``MjvScene`` can hold (:class:`mujoco.Renderer`'s default)."""
OCCLUSION_GUARD_PIXELS = 2
"""Pixels by which the view is widened on every side before asking whether a plane covers it
(:func:`covering_depth`): slack for the rasteriser's rounding at the view's edge."""
PARALLEL_TOLERANCE = 1e-9
"""Largest 1 − |n₁·n₂| for two plane normals to count as parallel."""
DEPTH_BITS = 24
"""Bits of MuJoCo's offscreen depth buffer (a 24-bit depth, 8-bit stencil renderbuffer)."""
DEPTH_SEPARATION_STEPS = 100
"""A plane is left out only if it lies at least this many depth-buffer steps behind its cover at the
farthest corner of the view: closer planes could fight for pixels in a full render, and leaving one out
would then change the frame. (The wide scene's margin, 1 mm under the desk seen from 600 mm, is about
900 steps behind.)"""
DEPTH_MAP = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
"""The ``MjrContext``'s depth mapping, set as :class:`mujoco.Renderer` sets it so that the context is
configured as that one is (on the shipped scene, the other mapping changes no frame either)."""


_OPEN_CAMERAS: "weakref.WeakSet[Camera]" = weakref.WeakSet()
"""The cameras not closed yet, closed at interpreter exit (:func:`_close_open_cameras`)."""


@atexit.register
def _close_open_cameras() -> None:
    """Close the cameras a program left open while GL can still be called: left to the garbage collector
    at interpreter shutdown, OSMesa's free fails and prints a traceback."""
    for camera in list(_OPEN_CAMERAS):
        camera.close()


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """RGB (..., 3) uint8 → luma (...) uint8 with :data:`LUMA_WEIGHTS`, rounded half to even."""
    return np.rint(rgb.astype(np.float32) @ LUMA_WEIGHTS.astype(np.float32)).astype(np.uint8)


def view_corner_rays(camera_rotation: np.ndarray, fovy_deg: float, size: int,
                     guard_pixels: float = OCCLUSION_GUARD_PIXELS) -> np.ndarray:
    """The four corner rays of a square perspective view widened by ``guard_pixels`` on each side, (4, 3).

    ``camera_rotation`` (3, 3) is the camera's world-from-camera matrix (MuJoCo's ``cam_xmat``: the
    camera looks along its −z, image up is its +y). Each ray is scaled to depth 1 along the view axis,
    so that the ray parameter of a hit is its depth (m)."""
    half = np.tan(np.radians(fovy_deg) / 2.0) * (size / 2.0 + guard_pixels) / (size / 2.0)
    local = np.array([[sx * half, sy * half, -1.0] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0)])
    return local @ np.asarray(camera_rotation, dtype=np.float64).T


def covering_depth(camera_position: np.ndarray, rays: np.ndarray, plane_position: np.ndarray,
                   plane_rotation: np.ndarray, plane_half_size: np.ndarray,
                   depth_range: tuple[float, float]) -> float | None:
    """The farthest depth (m) at which the corner rays (:func:`view_corner_rays`) from ``camera_position``
    (3,) m hit the finite plane (centre (3,) m, world-from-plane rotation (3, 3), half sizes (2,) m), if
    every ray hits it from its front side, inside its rectangle and at a depth strictly within
    ``depth_range`` (near, far) m; else None.

    The view's footprint on a plane in front of the camera is the convex quadrilateral of the corner
    hits, and depth is extreme at corners, so then the whole view sees the plane (or something nearer)
    and nothing behind it."""
    rotation = np.asarray(plane_rotation, dtype=np.float64)
    normal = rotation[:, 2]
    offset = np.asarray(camera_position, dtype=np.float64) - plane_position
    height = float(normal @ offset)
    approach = rays @ normal
    if height <= 0.0 or np.any(approach >= 0.0):
        return None
    depth = height / -approach
    if depth.min() <= depth_range[0] or depth.max() >= depth_range[1]:
        return None
    local = (offset + depth[:, None] * rays) @ rotation
    return float(depth.max()) if np.all(np.abs(local[:, :2]) <= plane_half_size) else None


class _HiddenPlanes:
    """Which planes of a model can be left out of a frame because a nearer plane covers the whole view.

    Covers are the finite, opaque (alpha 1, RGB texture or none), non-reflective planes in drawn groups;
    a plane counts as hidden behind a cover when it is parallel to it, non-reflective, drawn, and farther
    from the camera than the cover's plane. Only perspective cameras with a field of view (no sensor
    size) are handled; otherwise nothing is ever hidden."""

    def __init__(self, model: mujoco.MjModel, option: mujoco.MjvOption, camera_id: int, size: int) -> None:
        self.pairs: list[tuple[int, list[int]]] = []
        self.candidates: list[int] = []
        self.camera_id, self.size = camera_id, size
        drawn = [bool(option.geomgroup[int(group)]) for group in model.geom_group]
        hide_groups = [group for group in range(mujoco.mjNGROUP) if not option.geomgroup[group]]
        perspective = (model.cam_projection[camera_id] == mujoco.mjtProjection.mjPROJ_PERSPECTIVE.value
                       and not np.any(model.cam_sensorsize[camera_id]))
        if not hide_groups or not perspective:
            return
        self.hide_group = hide_groups[0]
        self.fovy_deg = float(model.cam_fovy[camera_id])
        self.depth_range = (float(model.vis.map.znear * model.stat.extent),
                            float(model.vis.map.zfar * model.stat.extent))
        planes = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and drawn[g]
                  and self._matte(model, g)]
        for cover in planes:
            if np.all(model.geom_size[cover, :2] > 0.0) and self._opaque(model, cover):
                behind = [g for g in planes if g != cover]
                if behind:
                    self.pairs.append((cover, behind))
        self.half_sizes = {cover: model.geom_size[cover, :2].copy() for cover, _ in self.pairs}
        self.candidates = sorted({geom for _, behind in self.pairs for geom in behind})
        self.groups = model.geom_group.copy()

    @staticmethod
    def _matte(model: mujoco.MjModel, geom: int) -> bool:
        material = model.geom_matid[geom]
        return material < 0 or model.mat_reflectance[material] == 0.0

    @staticmethod
    def _opaque(model: mujoco.MjModel, geom: int) -> bool:
        material = model.geom_matid[geom]
        if model.geom_rgba[geom, 3] != 1.0:
            return False
        if material < 0:
            return True
        texture = model.mat_texid[material, mujoco.mjtTextureRole.mjTEXROLE_RGB.value]
        return model.mat_rgba[material, 3] == 1.0 and (texture < 0 or model.tex_nchannel[texture] == 3)

    def hidden(self, data: mujoco.MjData) -> set[int]:
        """The geoms that ``data``'s current kinematics lets the frame leave out."""
        position = data.cam_xpos[self.camera_id]
        rays = None
        hidden: set[int] = set()
        for cover, candidates in self.pairs:
            rotation = data.geom_xmat[cover].reshape(3, 3)
            normal = rotation[:, 2]
            cover_height = float(normal @ (position - data.geom_xpos[cover]))
            gaps = {geom: float(normal @ (position - data.geom_xpos[geom])) - cover_height for geom in candidates
                    if 1.0 - abs(float(normal @ data.geom_xmat[geom].reshape(3, 3)[:, 2])) <= PARALLEL_TOLERANCE}
            gaps = {geom: gap for geom, gap in gaps.items() if gap > 0.0}
            if not gaps:
                continue
            if rays is None:
                rays = view_corner_rays(data.cam_xmat[self.camera_id].reshape(3, 3), self.fovy_deg, self.size)
            farthest = covering_depth(position, rays, data.geom_xpos[cover], rotation, self.half_sizes[cover],
                                      self.depth_range)
            if farthest is None:
                continue
            step = farthest ** 2 / (self.depth_range[0] * 2.0 ** DEPTH_BITS)
            hidden.update(geom for geom, gap in gaps.items() if gap >= DEPTH_SEPARATION_STEPS * step)
        return hidden

    def apply(self, draw_model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Move the planes hidden in ``data``'s view to a group the camera does not draw, the others
        back to their own group, in ``draw_model`` (the camera's copy of the model)."""
        hidden = self.hidden(data)
        for geom in self.candidates:
            draw_model.geom_group[geom] = self.hide_group if geom in hidden else self.groups[geom]


class Camera:
    """Offscreen renderer of one named camera at ``size`` × ``size`` pixels.

    Creating it creates the GL context (:func:`pemj.world.gl.ensure_backend` must find a backend,
    else a :class:`PemjError` names the packages to install). Call :meth:`close` when done,
    or use it as a context manager. The frames are those of :class:`mujoco.Renderer` with the
    robot's geom group hidden, byte for byte (``tests/test_camera.py``). With ``hide_occluded`` (the
    default) planes wholly behind a plane that covers the view are left out (:class:`_HiddenPlanes`);
    where the scene has such planes, the camera draws from its own copy of ``model``, whose geom groups it
    changes for that.
    """

    def __init__(self, model: mujoco.MjModel, name: str = CAMERA_NAME, size: int = FRAME_SIZE,
                 hide_occluded: bool = True) -> None:
        self.backend = gl.ensure_backend()
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
            raise PemjError(f"the scene has no camera named '{name}'; name the carriage camera '{name}'")
        if model.vis.global_.offwidth < size or model.vis.global_.offheight < size:
            raise PemjError(f"the scene's offscreen buffer is smaller than {size}x{size}; add "
                            f'<visual><global offwidth="{size}" offheight="{size}"/></visual>')
        self.name = name
        self.size = size
        self.model = model
        self._option = mujoco.MjvOption()
        self._option.geomgroup[GANTRY_GEOM_GROUP] = 0
        hidden = _HiddenPlanes(model, self._option, model.camera(name).id, size) if hide_occluded else None
        self._hidden = hidden if hidden is not None and hidden.pairs else None
        self._draw_model = copy.copy(model) if self._hidden is not None else model
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = model.camera(name).id
        self._rect = mujoco.MjrRect(0, 0, size, size)
        self._rgb = np.empty((size, size, 3), np.uint8)
        self.fovy_deg = float(model.cam_fovy[model.camera(name).id])
        self._scene = mujoco.MjvScene(self._draw_model, maxgeom=MAX_GEOMS)
        self._context = None
        self._gl = mujoco.GLContext(size, size)
        try:
            self._gl.make_current()
            self._context = mujoco.MjrContext(self._draw_model, FONT_SCALE.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
            self._context.readDepthMap = DEPTH_MAP
        except BaseException:
            self.close()
            raise
        _OPEN_CAMERAS.add(self)

    def _draw(self, data: mujoco.MjData, rgb: np.ndarray) -> None:
        """Draw ``data``'s current kinematics and read the pixels into ``rgb`` (size, size, 3), bottom row first."""
        if self._hidden is not None:
            self._hidden.apply(self._draw_model, data)
        mujoco.mjv_updateScene(self._draw_model, data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(rgb, None, self._rect, self._context)

    def _current(self) -> None:
        if self._context is None:
            raise PemjError("this camera was closed; create a new Camera to render")
        self._gl.make_current()

    def hidden_planes(self, data: mujoco.MjData) -> set[int]:
        """Ids of the planes a frame of ``data``'s current kinematics leaves out (none with ``hide_occluded``
        off): wholly behind a nearer plane that covers the view."""
        return self._hidden.hidden(data) if self._hidden is not None else set()

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The frame seen in ``data``'s current kinematics, (size, size) uint8 grayscale.

        ``data`` must have had at least :func:`mujoco.mj_kinematics` and :func:`mujoco.mj_camlight`
        (both part of :func:`mujoco.mj_forward`) run on its ``qpos``.
        """
        self._current()
        self._draw(data, self._rgb)
        return to_gray(self._rgb[::-1])

    def render_poses(self, data: mujoco.MjData, qpos: np.ndarray) -> np.ndarray:
        """Frames at each row of ``qpos`` (k, nq) joint positions (m), (k, size, size) uint8 grayscale.

        Each row is written to ``data.qpos`` and the kinematics recomputed (:func:`mujoco.mj_kinematics`
        and :func:`mujoco.mj_camlight`: all a frame reads) before it is drawn; ``data`` is left at the
        last row, and the caller restores it. The frames equal :meth:`render` of each pose, byte for byte.
        """
        qpos = np.asarray(qpos, dtype=np.float64).reshape(-1, self.model.nq)
        rgb = np.empty((len(qpos), self.size, self.size, 3), np.uint8)
        self._current()
        for row, frame in zip(qpos, rgb):
            data.qpos[:] = row
            mujoco.mj_kinematics(self.model, data)
            mujoco.mj_camlight(self.model, data)
            self._draw(data, frame)
        return to_gray(rgb[:, ::-1])

    def render_rgb(self, data: mujoco.MjData) -> np.ndarray:
        """The same view in colour, (size, size, 3) uint8 (a fresh copy)."""
        self._current()
        self._draw(data, self._rgb)
        return self._rgb[::-1].copy()

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        _OPEN_CAMERAS.discard(self)
        if self._gl is None:
            return
        if self._context is not None:
            with self._gl.as_current():
                self._context.free()
            self._context = None
        self._gl.free()
        self._gl = None

    def __del__(self) -> None:
        # As mujoco.Renderer does: an MjrContext left to the garbage collector is freed in whatever GL
        # context is current then; closing first frees it in this camera's own context.
        if getattr(self, "_gl", None) is not None:
            self.close()

    def __enter__(self) -> "Camera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


FAKE_PERIOD_MM = 97.0
"""Spatial period of the :class:`FakeCamera` pattern, mm (any value not a divisor of the 5 mm grid)."""


class FakeCamera:
    """A GL-free stand-in: a smooth synthetic frame that is a deterministic function of position.

    Nearby positions give similar frames and distant ones different frames, like the real
    camera; ``render(data)`` reads the carriage position from the joints of ``model`` (in metres), or on
    a body without joints ``x``/``y`` where its camera looks, so it can replace :class:`Camera` inside
    :class:`pemj.world.sim.Body`, and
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
        self._qpos: list[int] | None = None
        if model is not None:
            joints = {model.joint(j).name for j in range(model.njnt)}
            if {"x", "y"} <= joints:
                self._qpos = [model.jnt_qposadr[model.joint(axis).id] for axis in ("x", "y")]
            else:
                self._camera_id = int(model.camera(name).id)

    def frame_at(self, position_mm: np.ndarray, heading_deg: float = 0.0) -> np.ndarray:
        """The synthetic frame looking at ``position_mm`` (2,) mm with the image's right edge at ``heading_deg``
        degrees in the world, (size, size) uint8."""
        cos, sin = np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg))
        dx, dy = (self._dx, self._dy) if heading_deg == 0.0 else (cos * self._dx - sin * self._dy,
                                                                   sin * self._dx + cos * self._dy)
        x_mm = float(position_mm[0]) + 3.4 * dx
        y_mm = float(position_mm[1]) + 3.4 * dy
        k = 2 * np.pi / FAKE_PERIOD_MM
        value = (np.sin(k * x_mm) * np.cos(0.7 * k * y_mm)
                 + 0.5 * np.sin(0.31 * k * (x_mm + 2 * y_mm)) + 0.25 * np.cos(0.13 * k * (x_mm - y_mm)))
        return np.clip(np.rint(128 + 70 * value), 0, 255).astype(np.uint8)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The synthetic frame at ``data``'s carriage position (a gantry's joints ``x``, ``y``), or, on another
        body, where its camera looks and with its heading (:mod:`pemj.world.view`'s definitions), (size, size) uint8."""
        if self._qpos is not None:
            return self.frame_at(np.array([data.qpos[i] for i in self._qpos]) * 1000.0)
        from pemj.world.view import heading_deg, look_point_mm

        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_camlight(self.model, data)
        rotation = data.cam_xmat[self._camera_id].reshape(3, 3)
        return self.frame_at(look_point_mm(data.cam_xpos[self._camera_id], rotation), heading_deg(rotation))

    def render_poses(self, data: mujoco.MjData, qpos: np.ndarray) -> np.ndarray:
        """Frames at each row of ``qpos`` (k, nq) joint positions (m), (k, size, size) uint8.

        As :meth:`Camera.render_poses`: ``data.qpos`` is left at the last row.
        """
        qpos = np.asarray(qpos, dtype=np.float64).reshape(-1, self.model.nq)
        out = np.empty((len(qpos), self.size, self.size), np.uint8)
        for row, frame in zip(qpos, out):
            data.qpos[:] = row
            frame[:] = self.render(data)
        return out

    def close(self) -> None:
        """Nothing to free."""

    def __enter__(self) -> "FakeCamera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
