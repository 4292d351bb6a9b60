"""The gantry world: load the MJCF, convert commands, move the carriage with real dynamics.

Units: the MJCF is in metres; everything pemj exchanges is in millimetres (``*_mm``) or in
normalised motor units, p = mm / ``motor_range_mm`` (AC §2.2: [0, 1] ↔ [0, 750] mm). The two
axes are addressed by name (joints, actuators and sensors ``x``/``y``, ``x_pos``/``y_pos``,
``x_vel``/``y_vel``; camera ``down``), never by index.

A move sets the two position-actuator targets and steps the physics (1 ms steps, semi-implicit
Euler) until the carriage has settled (both axes within ``settle_position_mm`` of the target and
slower than ``settle_velocity_mm_s``) or ``move_timeout_s`` has passed. It returns the samples
along the way: the start state, then a sample each time the travelled path length (Euclidean,
summed over physics steps) crosses a multiple of ``sample_spacing_mm``, then the final state.
The drive's speed limit (0.4 m/s per axis, ≤ 0.57 mm of path per step) is below the default 1 mm
spacing, so no crossing is ever merged with the next one.

Determinism: the physics has no noise and MuJoCo is deterministic, so the same commands from
the same :meth:`Gantry.reset` give bit-identical positions and frames.
"""

from __future__ import annotations

from pemj import gl

gl.ensure_backend(required=False)

import math  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Sequence  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from pemj.assets import scene_path  # noqa: E402
from pemj.config import SimConfig  # noqa: E402
from pemj.errors import PemjError  # noqa: E402

MM_PER_M = 1000.0
"""The MJCF is in metres, pemj talks millimetres."""
AXES = ("x", "y")
"""Joint, actuator and sensor-prefix names of the two axes, in this order everywhere."""
CAMERA_NAME = "down"
"""The carriage camera (``mjcf/gantry.xml``)."""
DRIVE_CHECK_STEPS = 5
"""Physics steps between settle checks in :meth:`Gantry.drive_mm` (the scan's fast path)."""
CAMERA_HEIGHT_NUMERIC = "camera_height_mm"
"""Optional ``<custom><numeric>`` of a scene: the carriage camera's height above the desk plane, mm."""
CAMERA_FOVY_NUMERIC = "camera_fovy_deg"
"""Optional ``<custom><numeric>`` of a scene: the carriage camera's vertical field of view, degrees."""
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
"""What :meth:`Gantry.state` saves: everything integration reads (time, qpos, qvel, act, ctrl, warm start…)."""


def apply_camera_geometry(model: mujoco.MjModel, path: object = "the scene") -> None:
    """Set the carriage camera's height and field of view from the scene's custom numerics.

    A scene includes ``gantry.xml``, whose camera flies 300 mm above the desk with a 40° field of
    view; a scene can give its own geometry with ``<custom><numeric name="camera_height_mm"
    data="…"/><numeric name="camera_fovy_deg" data="…"/></custom>`` (either or both). The height
    is measured from the desk plane z = 0 with the carriage at the origin.
    """
    names = {model.numeric(i).name for i in range(model.nnumeric)}
    camera = model.camera(CAMERA_NAME).id
    if CAMERA_FOVY_NUMERIC in names:
        fovy = float(model.numeric(CAMERA_FOVY_NUMERIC).data[0])
        if not 1.0 <= fovy <= 170.0:
            raise PemjError(f"scene {path}: {CAMERA_FOVY_NUMERIC} must lie in [1, 170] degrees, not {fovy}")
        model.cam_fovy[camera] = fovy
    if CAMERA_HEIGHT_NUMERIC in names:
        height_m = float(model.numeric(CAMERA_HEIGHT_NUMERIC).data[0]) / MM_PER_M
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        body_height = float(data.xpos[model.cam_bodyid[camera]][2])
        if height_m <= 0.0:
            raise PemjError(f"scene {path}: {CAMERA_HEIGHT_NUMERIC} must be positive, not {height_m * MM_PER_M}")
        model.cam_pos[camera][2] = height_m - body_height


@dataclass(frozen=True, eq=False)
class Move:
    """The samples of one move, in time order (n ≥ 2: the start and the final state).

    ``positions_mm`` (n, 2) float64: joint positions from the sensors, mm.
    ``positions`` (n, 2) float64: the same / ``motor_range_mm`` (normalised, may exceed 1 past 750 mm).
    ``times_s`` (n,) float64: simulated time of each sample, s.
    ``frames`` (n, 64, 64) uint8 or None: the camera frame at each sample, if asked for.
    ``settled``: whether the move settled before the time-out.
    ``duration_s``: simulated time from start to the final sample, s.
    ``target_mm`` (2,) float64: the clamped target the actuators were given, mm.
    ``qpos`` (n, nq) float64: the model's full joint positions at each sample (m), for
    :meth:`Gantry.render_states`.
    """

    positions_mm: np.ndarray
    positions: np.ndarray
    times_s: np.ndarray
    frames: np.ndarray | None
    settled: bool
    duration_s: float
    target_mm: np.ndarray
    qpos: np.ndarray

    def __len__(self) -> int:
        return len(self.times_s)


class Gantry:
    """The 2-axis gantry of ``config.scene`` with its carriage camera.

    ``render``: create the GL camera (needs a backend); False gives physics only.
    ``fake_camera``: use :class:`pemj.camera.FakeCamera` (no GL) instead of the real camera.
    """

    def __init__(self, config: SimConfig, render: bool = True, fake_camera: bool = False) -> None:
        self.config = config
        path = scene_path(config.scene)
        if not path.is_file():
            raise PemjError(f"scene file {path} does not exist; set sim.scene to a file in mjcf/ or a path")
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as error:
            message = str(error).strip().splitlines()
            raise PemjError(f"scene {path} does not compile: {message[0] if message else error}") from None
        self.scene_file = path
        self._check_names()
        apply_camera_geometry(self.model, path)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self._qadr = [int(self.model.jnt_qposadr[self.model.joint(a).id]) for a in AXES]
        self._vadr = [int(self.model.jnt_dofadr[self.model.joint(a).id]) for a in AXES]
        self._act = [int(self.model.actuator(a).id) for a in AXES]
        self._pos_sensor = [int(self.model.sensor_adr[self.model.sensor(f"{a}_pos").id]) for a in AXES]
        self._vel_sensor = [int(self.model.sensor_adr[self.model.sensor(f"{a}_vel").id]) for a in AXES]
        low = self.model.actuator_ctrlrange[self._act, 0] * MM_PER_M
        high = self.model.actuator_ctrlrange[self._act, 1] * MM_PER_M
        self.travel_mm = np.stack([low, high], axis=1)
        """(2, 2) mm: per axis, the [low, high] actuator command range (the scan's reach)."""
        if np.any(high < config.motor_range_mm) or np.any(low > 0):
            raise PemjError(f"scene {path}: actuator ctrlrange {low.tolist()}..{high.tolist()} mm does not "
                            f"cover the motor range 0..{config.motor_range_mm} mm")
        self.camera = None
        if fake_camera:
            from pemj.camera import FakeCamera

            self.camera = FakeCamera(self.model, CAMERA_NAME)
        elif render:
            from pemj.camera import Camera

            self.camera = Camera(self.model, CAMERA_NAME)
        self.reset()

    def _check_names(self) -> None:
        """The scene must name what pemj addresses."""
        required = [(mujoco.mjtObj.mjOBJ_JOINT, a) for a in AXES]
        required += [(mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in AXES]
        required += [(mujoco.mjtObj.mjOBJ_SENSOR, f"{a}_{k}") for a in AXES for k in ("pos", "vel")]
        required += [(mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)]
        for kind, name in required:
            if mujoco.mj_name2id(self.model, kind, name) < 0:
                what = kind.name.removeprefix("mjOBJ_").lower()
                raise PemjError(f"scene {self.scene_file} has no {what} named '{name}'; see mjcf/README.md")

    @property
    def position_mm(self) -> np.ndarray:
        """Carriage position from the joint-position sensors, (2,) float64 mm."""
        return self.data.sensordata[self._pos_sensor] * MM_PER_M

    @property
    def velocity_mm_s(self) -> np.ndarray:
        """Carriage velocity from the joint-velocity sensors, (2,) float64 mm/s."""
        return self.data.sensordata[self._vel_sensor] * MM_PER_M

    @property
    def time_s(self) -> float:
        """Simulated time since the last :meth:`reset`, s."""
        return float(self.data.time)

    def reset(self, position_mm: Sequence[float] = (0.0, 0.0)) -> None:
        """Put the carriage at rest at ``position_mm`` (2,) mm (clamped to the travel), time 0."""
        target = self._clamp_mm(position_mm)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = target / MM_PER_M
        self.data.ctrl[self._act] = target / MM_PER_M
        mujoco.mj_forward(self.model, self.data)

    def _clamp_mm(self, target_mm: Sequence[float]) -> np.ndarray:
        """(2,) mm clamped to the actuators' command range; non-finite input is an error."""
        target = np.asarray(target_mm, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(target)):
            raise PemjError(f"gantry target must be finite, not {target.tolist()}")
        return np.clip(target, self.travel_mm[:, 0], self.travel_mm[:, 1])

    def normalised_to_mm(self, p: Sequence[float]) -> np.ndarray:
        """Normalised command (2,) → mm (2,): clamped to [0, 1]², then × ``motor_range_mm`` (AC §2.2)."""
        p = np.asarray(p, dtype=np.float64)
        return np.clip(p, 0.0, 1.0) * self.config.motor_range_mm

    def mm_to_normalised(self, p_mm: Sequence[float] | np.ndarray) -> np.ndarray:
        """Positions (..., 2) mm → normalised, / ``motor_range_mm`` (not clamped: 785 mm → 1.047)."""
        return np.asarray(p_mm, dtype=np.float64) / self.config.motor_range_mm

    def move(self, target: Sequence[float], frames: bool = False) -> Move:
        """Drive to the normalised target (2,) in [0, 1]² (clamped) and return the samples."""
        target = np.asarray(target, dtype=np.float64)
        if not np.all(np.isfinite(target)):
            raise PemjError(f"gantry target must be finite, not {target.tolist()}")
        return self.move_mm(self.normalised_to_mm(target), frames=frames)

    def move_mm(self, target_mm: Sequence[float], frames: bool = False) -> Move:
        """Drive to ``target_mm`` (2,) mm, clamped to the travel (0..785 mm), and return the samples."""
        if frames and self.camera is None:
            raise PemjError("this Gantry was made with render=False; it cannot return frames")
        model, data = self.model, self.data
        target = self._clamp_mm(target_mm)
        data.ctrl[self._act] = target / MM_PER_M
        tx, ty = (target / MM_PER_M).tolist()
        tol = self.config.settle_position_mm / MM_PER_M
        vtol = self.config.settle_velocity_mm_s / MM_PER_M
        spacing = self.config.sample_spacing_mm / MM_PER_M
        (ix, iy), (ivx, ivy) = self._pos_sensor, self._vel_sensor
        steps = max(1, int(math.ceil(self.config.move_timeout_s / self.dt - 1e-9)))

        mujoco.mj_step1(model, data)
        sensors = data.sensordata
        x, y = float(sensors[ix]), float(sensors[iy])
        qpos, times = [data.qpos.copy()], [data.time]
        shots = [self.camera.render(data)] if frames else []
        path, mark = 0.0, spacing
        settled = False
        recorded_last = True
        for _ in range(steps):
            mujoco.mj_step2(model, data)
            mujoco.mj_step1(model, data)
            nx, ny = float(sensors[ix]), float(sensors[iy])
            path += math.hypot(nx - x, ny - y)
            x, y = nx, ny
            recorded_last = path >= mark
            if recorded_last:
                mark = (math.floor(path / spacing) + 1.0) * spacing
                qpos.append(data.qpos.copy())
                times.append(data.time)
                if frames:
                    shots.append(self.camera.render(data))
            if (abs(x - tx) < tol and abs(y - ty) < tol
                    and abs(float(sensors[ivx])) < vtol and abs(float(sensors[ivy])) < vtol):
                settled = True
                break
        if not recorded_last:
            qpos.append(data.qpos.copy())
            times.append(data.time)
            if frames:
                shots.append(self.camera.render(data))
        qpos_array = np.array(qpos)
        positions_mm = qpos_array[:, self._qadr] * MM_PER_M
        times_s = np.array(times)
        return Move(positions_mm=positions_mm, positions=self.mm_to_normalised(positions_mm),
                    times_s=times_s, frames=np.array(shots) if frames else None, settled=settled,
                    duration_s=float(times_s[-1] - times_s[0]), target_mm=target, qpos=qpos_array)

    def drive_mm(self, target_mm: Sequence[float]) -> bool:
        """The scan's fast path: drive to ``target_mm`` (2,) mm without samples; True if it settled.

        Same physics as :meth:`move_mm`, with the settle test made every
        :data:`DRIVE_CHECK_STEPS` steps; afterwards :attr:`position_mm` is current.
        """
        model, data = self.model, self.data
        target = self._clamp_mm(target_mm) / MM_PER_M
        data.ctrl[self._act] = target
        tol = self.config.settle_position_mm / MM_PER_M
        vtol = self.config.settle_velocity_mm_s / MM_PER_M
        chunks = max(1, int(math.ceil(self.config.move_timeout_s / (self.dt * DRIVE_CHECK_STEPS) - 1e-9)))
        settled = False
        for _ in range(chunks):
            mujoco.mj_step(model, data, DRIVE_CHECK_STEPS)
            if (np.all(np.abs(data.qpos[self._qadr] - target) < tol)
                    and np.all(np.abs(data.qvel[self._vadr]) < vtol)):
                settled = True
                break
        mujoco.mj_forward(model, data)
        return settled

    def open_camera(self) -> None:
        """Open the GL camera of a Gantry made with ``render=False``, where it is first needed (a Gymnasium
        environment does so lazily, so that a process may build one and fork before any GL context exists)."""
        if self.camera is None:
            from pemj.camera import Camera

            self.camera = Camera(self.model, CAMERA_NAME)

    def render(self) -> np.ndarray:
        """The camera frame at the current state, (64, 64) uint8."""
        if self.camera is None:
            raise PemjError("this Gantry was made with render=False; it cannot render")
        return self.camera.render(self.data)

    def render_states(self, move: Move, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """Frames of the chosen samples of ``move``, (k, 64, 64) uint8, rendered after the fact.

        Each sample's joint positions are set, the kinematics recomputed and the frame rendered
        (:meth:`pemj.camera.Camera.render_poses`); the current state is restored afterwards with
        :func:`mujoco.mj_forward`. The frames equal those of ``move(frames=True)``.
        """
        if self.camera is None:
            raise PemjError("this Gantry was made with render=False; it cannot render")
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        saved = self.data.qpos.copy()
        try:
            return self.camera.render_poses(self.data, move.qpos[indices])
        finally:
            self.data.qpos[:] = saved
            mujoco.mj_forward(self.model, self.data)

    def state(self) -> np.ndarray:
        """A checkpoint of the simulation, (k,) float64 (MuJoCo's full integration state)."""
        state = np.empty(mujoco.mj_stateSize(self.model, STATE_SPEC))
        mujoco.mj_getState(self.model, self.data, state, STATE_SPEC)
        return state

    def restore(self, state: np.ndarray) -> None:
        """Return to a :meth:`state` checkpoint; the continuation is bit-identical."""
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (mujoco.mj_stateSize(self.model, STATE_SPEC),):
            raise PemjError(f"gantry checkpoint has shape {state.shape}, this scene needs "
                            f"({mujoco.mj_stateSize(self.model, STATE_SPEC)},); was it saved from another scene?")
        mujoco.mj_setState(self.model, self.data, state, STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised since the last reset: {name: count}, only non-zero ones."""
        return {mujoco.mjtWarning(i).name: int(self.data.warning[i].number)
                for i in range(len(self.data.warning)) if self.data.warning[i].number}

    def close(self) -> None:
        """Free the camera's GL context."""
        if self.camera is not None:
            self.camera.close()

    def __enter__(self) -> "Gantry":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
