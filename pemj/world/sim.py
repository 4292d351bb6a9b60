"""The robot world: load a body's MJCF, convert commands, move it with real dynamics.

A **body** is a scene MJCF (the desk and one robot) with N ≥ 1 position actuators, each driving one slide or
hinge joint, and the camera ``down`` (docs/bodies.md, "The convention"): the 2-axis gantry of
``scene_v3.xml`` (actuators ``x``, ``y``), the arms of ``scene_v3_arm3.xml`` and ``scene_v3_arm7.xml``
(``j1``…``jN``), or a user's own file. Actuators are taken in the model's order and addressed by name, never
by a fixed count.

Units: the MJCF is in metres and radians; pemj exchanges **joint units**, mm on a slide joint and degrees on
a hinge, or **normalised commands**, a point of [0, 1]^N. Each actuator has a command range in joint units:
a hinge's is its ``ctrlrange``; a slide's is [0, ``sim.motor_range_mm``] (the authors' mapping, AC §2.2:
[0, 1] ↔ [0, 750] mm, inside the gantry's 0..785 mm ctrlrange, which the scan covers). Command p maps to
low + p · (high − low), and a joint position q to (q − low) / (high − low) (not clamped: 785 mm → 1.047).
**Where the camera looks** is the point of the desk plane z = 0 on the camera's optical axis, in mm
(``look_mm``), and its **heading** the world angle of the image's right edge, in degrees (0 on the gantry).

A move sets the N position-actuator targets and steps the physics (1 ms steps, semi-implicit Euler) until
the body has settled (every slide joint within ``settle_position_mm`` of its target and slower than
``settle_velocity_mm_s``, every hinge within ``settle_position_deg`` and slower than
``settle_velocity_deg_s``) or ``move_timeout_s`` has passed. It returns the samples along the way: the
start state, then a sample each time the travelled motor path crosses a multiple of ``sample_spacing_mm``,
then the final state. The motor path is Euclidean over the joints, summed over physics steps, with a slide
joint's metres counted as they are and a hinge's radians scaled so that its whole command range counts as
``motor_range_mm``: on the gantry that is the carriage's path (one sample per mm, AC §2.3), on an arm the
same share of a joint's range as on a gantry axis. The gantry's drive limit (0.4 m/s per axis, ≤ 0.57 mm of
path per step) is below the default 1 mm spacing, so no crossing is ever merged with the next one.

Determinism: the physics has no noise and MuJoCo is deterministic, so the same commands from the same
:meth:`Body.reset` give bit-identical positions and frames.
"""

from __future__ import annotations

from pemj.world import gl
gl.ensure_backend(required=False)

import math  # noqa: E402
import re  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from typing import Sequence  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from pemj.world.assets import scene_path  # noqa: E402
from pemj.common.config import SimConfig  # noqa: E402
from pemj.common.errors import PemjError  # noqa: E402
from pemj.world.view import CAMERA_NAME, MM_PER_M, heading_deg, look_point_mm, look_points_mm  # noqa: E402,F401

DEG_PER_RAD = 180.0 / math.pi
"""The MJCF's joint values are radians, pemj talks degrees."""
AXES = ("x", "y")
"""The gantry's actuator (and joint) names, in its order (``mjcf/gantry.xml``)."""
DESK_GEOM = "desk"
"""The desk geom of the world (``mjcf/desk_v3.xml``): the point under the camera must stay over its top face."""
DRIVE_CHECK_STEPS = 5
"""Physics steps between settle checks in :meth:`Body.drive` (the scan's fast path)."""
CAMERA_HEIGHT_NUMERIC = "camera_height_mm"
"""Optional ``<custom><numeric>`` of a scene: the carriage camera's height above the desk plane, mm."""
CAMERA_FOVY_NUMERIC = "camera_fovy_deg"
"""Optional ``<custom><numeric>`` of a scene: the carriage camera's vertical field of view, degrees."""
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
"""What :meth:`Body.state` saves: everything integration reads (time, qpos, qvel, act, ctrl, warm start…)."""
JOINT_UNITS = {int(mujoco.mjtJoint.mjJNT_SLIDE): ("mm", MM_PER_M),
               int(mujoco.mjtJoint.mjJNT_HINGE): ("deg", DEG_PER_RAD)}
"""Joint type → (pemj's unit, its factor from MuJoCo's m or rad)."""
ACTUATOR_NAME = re.compile(r"[A-Za-z0-9_.-]+")
"""An actuator's name becomes metrics columns (``command_<name>``): no comma, quote or space."""
REACH_CHECK_SAMPLES = 2048
"""Seeded uniform poses of the command box (beside its 2^N corners, up to :data:`REACH_CHECK_MAX_CORNERS`) at
which a body's camera must look at the desk (:meth:`Body.check_reach`)."""
REACH_CHECK_MAX_CORNERS = 1024
"""At most this many corners of the command box are checked (2^10; a body with more joints gets samples only)."""
REACH_CHECK_SEED = 20261218
"""Seed of the reach check's poses (fixed: the check is part of loading a body, and must not vary)."""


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

    ``joint_positions`` (n, N) float64: each actuated joint's position, in joint units (mm on a slide joint,
    degrees on a hinge).
    ``positions`` (n, N) float64: the same, normalised onto the command ranges (may leave [0, 1] slightly).
    ``look_mm`` (n, 2) float64: where the camera looks on the desk plane, mm.
    ``heading_deg`` (n,) float64: the camera's heading, degrees in (−180, 180].
    ``times_s`` (n,) float64: simulated time of each sample, s.
    ``frames`` (n, 64, 64) uint8 or None: the camera frame at each sample, if asked for.
    ``settled``: whether the move settled before the time-out.
    ``duration_s``: simulated time from start to the final sample, s.
    ``target`` (N,) float64: the clamped target the actuators were given, joint units.
    ``qpos`` (n, nq) float64: the model's full joint positions at each sample (m, rad), for
    :meth:`Body.render_states`.
    """

    joint_positions: np.ndarray
    positions: np.ndarray
    look_mm: np.ndarray
    heading_deg: np.ndarray
    times_s: np.ndarray
    frames: np.ndarray | None
    settled: bool
    duration_s: float
    target: np.ndarray
    qpos: np.ndarray

    @property
    def positions_mm(self) -> np.ndarray:
        """The gantry's name for :attr:`joint_positions` (its joints are slides, in mm)."""
        return self.joint_positions

    @property
    def target_mm(self) -> np.ndarray:
        """The gantry's name for :attr:`target`."""
        return self.target

    def __len__(self) -> int:
        return len(self.times_s)


class Body:
    """The body of ``config.scene`` with its camera ``down``: N position actuators (module doc).

    ``render``: create the GL camera (needs a backend); False gives physics only.
    ``fake_camera``: use :class:`pemj.world.camera.FakeCamera` (no GL) instead of the real camera.
    A scene that breaks the convention (docs/bodies.md) is refused in one line (:class:`PemjError`).
    """

    def __init__(self, config: SimConfig, render: bool = True, fake_camera: bool = False) -> None:
        self.config = config
        path = scene_path(config.scene)
        if not path.is_file():
            raise PemjError(f"scene file {path} does not exist; set sim.scene to a file in mjcf/ or a path")
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as error:
            message = " ".join(line.strip() for line in str(error).strip().splitlines() if line.strip())
            raise PemjError(f"scene {path} does not compile: {message or error}") from None  # every line, on one
        self.scene_file = path
        self._read_actuators()
        apply_camera_geometry(self.model, path)
        self.data = mujoco.MjData(self.model)
        self._probe = mujoco.MjData(self.model)
        """A second ``MjData`` for kinematic questions (where the camera looks), so the simulation is never touched."""
        self.dt = float(self.model.opt.timestep)
        self._camera_id = int(self.model.camera(CAMERA_NAME).id)
        self._camera_position_view = self.data.cam_xpos[self._camera_id]
        self._camera_rotation_view = self.data.cam_xmat[self._camera_id]
        self.check_reach()
        self.camera = None
        if fake_camera:
            from pemj.world.camera import FakeCamera

            self.camera = FakeCamera(self.model, CAMERA_NAME)
        elif render:
            from pemj.world.camera import Camera

            self.camera = Camera(self.model, CAMERA_NAME)
        self.reset()

    # --- the convention ---------------------------------------------------------------------------

    def _read_actuators(self) -> None:
        """Read the actuators, joints, units and command ranges; refuse a scene that breaks the convention."""
        model, path = self.model, self.scene_file
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME) < 0:
            raise PemjError(f"scene {path} has no camera named '{CAMERA_NAME}'; a body carries it (docs/bodies.md)")
        if model.nu == 0:
            raise PemjError(f"scene {path} has no actuators; a body needs N >= 1 position actuators (docs/bodies.md)")
        names, joints, qadr, vadr, units, scale, types = [], [], [], [], [], [], []
        for index in range(model.nu):
            actuator = model.actuator(index)
            name = actuator.name or f"a{index}"
            if not ACTUATOR_NAME.fullmatch(name):
                raise PemjError(f"scene {path}: actuator name '{name}' names metrics columns; use letters, digits, "
                                "'_', '-' or '.' only")
            position = (int(model.actuator_trntype[index]) == int(mujoco.mjtTrn.mjTRN_JOINT)
                        and int(model.actuator_gaintype[index]) == int(mujoco.mjtGain.mjGAIN_FIXED)
                        and int(model.actuator_biastype[index]) == int(mujoco.mjtBias.mjBIAS_AFFINE)
                        and model.actuator_biasprm[index][1] == -model.actuator_gainprm[index][0] != 0.0
                        and model.actuator_biasprm[index][0] == 0.0)
            if not position:
                raise PemjError(f"scene {path}: actuator '{name}' is not a position actuator on a joint; a body's "
                                "actuators are all <position joint=...> (docs/bodies.md)")
            if model.actuator_gear[index][0] != 1.0:
                raise PemjError(f"scene {path}: actuator '{name}' has gear {model.actuator_gear[index][0]:g}; a body's "
                                "position actuators drive their joints directly (gear 1), so that a target is a pose")
            joint = int(model.actuator_trnid[index][0])
            if joint in joints:
                raise PemjError(f"scene {path}: actuator '{name}' drives a joint another actuator drives; give each "
                                "joint one position actuator")
            kind = int(model.jnt_type[joint])
            if kind not in JOINT_UNITS:
                raise PemjError(f"scene {path}: actuator '{name}' drives a {mujoco.mjtJoint(kind).name} joint; "
                                "a body's joints are slides or hinges (docs/bodies.md)")
            low, high = (float(v) for v in model.actuator_ctrlrange[index])
            if not model.actuator_ctrllimited[index] and low == high == 0.0:
                raise PemjError(f"scene {path}: actuator '{name}' has no ctrlrange; give it ctrlrange=\"low high\"")
            if not model.actuator_ctrllimited[index] and low < high:
                raise PemjError(f"scene {path}: actuator '{name}' has ctrllimited false; a command maps onto the "
                                "ctrlrange, so leave it limited")
            if not low < high or not model.actuator_ctrllimited[index]:  # MuJoCo leaves an empty range unlimited
                raise PemjError(f"scene {path}: actuator '{name}' has an empty ctrlrange {low}..{high}; "
                                "low must be below high")
            names.append(name)
            joints.append(joint)
            qadr.append(int(model.jnt_qposadr[joint]))
            vadr.append(int(model.jnt_dofadr[joint]))
            units.append(JOINT_UNITS[kind][0])
            scale.append(JOINT_UNITS[kind][1])
            types.append(kind)
        if len(set(names)) != len(names):
            raise PemjError(f"scene {path}: actuator names {names} repeat; give every actuator its own name")
        self.motor_names = tuple(names)
        """The actuators' names, in order: the metrics' ``command_<name>`` columns (``x``, ``y`` on the gantry)."""
        self.motor_size = len(names)
        self.joint_units = tuple(units)
        """``mm`` or ``deg`` per actuator."""
        self._qadr, self._vadr, self._act = qadr, vadr, list(range(model.nu))
        self._scale = np.array(scale)
        limited = model.jnt_limited[joints].astype(bool)
        stops = np.where(limited[:, None], model.jnt_range[joints], model.actuator_ctrlrange)
        self.joint_range = stops * self._scale[:, None]
        """(N, 2) joint units: each actuated joint's range (its hard stops; the ctrlrange where it has none)."""
        ctrl = model.actuator_ctrlrange * self._scale[:, None]
        self.travel = ctrl.copy()
        """(N, 2) joint units: per actuator, its [low, high] ctrlrange (the scan's reach)."""
        command = ctrl.copy()
        motor_range = self.config.motor_range_mm
        slide = np.array([kind == int(mujoco.mjtJoint.mjJNT_SLIDE) for kind in types])
        command[slide] = (0.0, motor_range)
        if np.any(slide & ((ctrl[:, 1] < motor_range) | (ctrl[:, 0] > 0.0))):
            raise PemjError(f"scene {path}: actuator ctrlrange {ctrl[slide].tolist()} mm does not cover the motor "
                            f"range 0..{motor_range} mm")
        self.command_range = command
        """(N, 2) joint units: where commands 0 and 1 put each actuator (module doc)."""
        self._low, self._span = command[:, 0].copy(), command[:, 1] - command[:, 0]
        tolerance = [self.config.settle_position_mm / MM_PER_M if s else math.radians(self.config.settle_position_deg)
                     for s in slide]
        speed = [self.config.settle_velocity_mm_s / MM_PER_M if s else math.radians(self.config.settle_velocity_deg_s)
                 for s in slide]
        self._tolerance, self._speed_tolerance = np.array(tolerance), np.array(speed)
        span_si = self._span / self._scale
        self._path_weight = [1.0 if s else motor_range / MM_PER_M / span for s, span in zip(slide, span_si)]
        """Per joint, metres of motor path per metre (slide) or radian (hinge) of motion (module doc)."""

    def check_reach(self) -> None:
        """Refuse a body whose camera can leave the desk: at the command box's corners and
        :data:`REACH_CHECK_SAMPLES` seeded poses, the point under the camera must lie over the top face of the
        geom :data:`DESK_GEOM`, and the camera must look down."""
        model = self.model
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, DESK_GEOM) < 0:
            raise PemjError(f"scene {self.scene_file} has no geom named '{DESK_GEOM}'; put the body in the v3 desk "
                            "scene (include desk_v3.xml, docs/bodies.md)")
        desk = model.geom(DESK_GEOM)
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        centre_mm = data.geom_xpos[desk.id][:2] * MM_PER_M
        half_mm = model.geom_size[desk.id][:2] * MM_PER_M
        n = self.motor_size
        corners = (np.array(np.meshgrid(*[[0.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
                   if 2 ** n <= REACH_CHECK_MAX_CORNERS else np.zeros((0, n)))
        samples = np.random.default_rng(REACH_CHECK_SEED).random((REACH_CHECK_SAMPLES, n))
        for command in np.concatenate([corners, samples]):
            data.qpos[self._qadr] = self.command_to_joint(command) / self._scale
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            look = look_point_mm(data.cam_xpos[self._camera_id], data.cam_xmat[self._camera_id].reshape(3, 3))
            if np.any(np.abs(look - centre_mm) > half_mm):
                raise PemjError(f"scene {self.scene_file}: at command {np.round(command, 3).tolist()} the camera looks "
                                f"at {np.round(look, 1).tolist()} mm, off the desk; narrow the ctrlranges or move the "
                                "body (docs/bodies.md)")

    # --- units --------------------------------------------------------------------------------------

    def command_to_joint(self, p: Sequence[float]) -> np.ndarray:
        """Normalised command (N,) → joint units (N,): clamped to [0, 1]^N, then low + p · (high − low)."""
        p = np.asarray(p, dtype=np.float64)
        return self._low + np.clip(p, 0.0, 1.0) * self._span

    def normalise(self, joint_positions: Sequence[float] | np.ndarray) -> np.ndarray:
        """Joint positions (..., N) in joint units → normalised, (q − low) / (high − low) (not clamped)."""
        return (np.asarray(joint_positions, dtype=np.float64) - self._low) / self._span

    def normalised_to_mm(self, p: Sequence[float]) -> np.ndarray:
        """The gantry's name for :meth:`command_to_joint` (AC §2.2: [0, 1] ↔ [0, 750] mm)."""
        return self.command_to_joint(p)

    def mm_to_normalised(self, p_mm: Sequence[float] | np.ndarray) -> np.ndarray:
        """The gantry's name for :meth:`normalise` (785 mm → 1.047)."""
        return self.normalise(p_mm)

    @property
    def travel_mm(self) -> np.ndarray:
        """The gantry's name for :attr:`travel` (its joints are slides, in mm)."""
        return self.travel

    # --- state ----------------------------------------------------------------------------------------

    @property
    def position(self) -> np.ndarray:
        """The actuated joints' positions, (N,) float64 joint units."""
        return self.data.qpos[self._qadr] * self._scale

    @property
    def position_mm(self) -> np.ndarray:
        """The gantry's name for :attr:`position` (carriage position, (2,) mm)."""
        return self.position

    @property
    def velocity(self) -> np.ndarray:
        """The actuated joints' speeds, (N,) float64 joint units per second."""
        return self.data.qvel[self._vadr] * self._scale

    @property
    def velocity_mm_s(self) -> np.ndarray:
        """The gantry's name for :attr:`velocity`."""
        return self.velocity

    @property
    def look_mm(self) -> np.ndarray:
        """Where the camera looks now (module doc), (2,) float64 mm."""
        return look_point_mm(self.data.cam_xpos[self._camera_id], self.data.cam_xmat[self._camera_id].reshape(3, 3))

    @property
    def heading_deg(self) -> float:
        """The camera's heading now (module doc), degrees in (−180, 180]."""
        return heading_deg(self.data.cam_xmat[self._camera_id].reshape(3, 3))

    @property
    def time_s(self) -> float:
        """Simulated time since the last :meth:`reset`, s."""
        return float(self.data.time)

    def reset(self, position: Sequence[float] | None = None) -> None:
        """Put the body at rest at ``position`` (N,) joint units (clamped to the travel; default: where command
        0 puts it, the gantry's (0, 0) mm), time 0."""
        target = self._clamp(self.command_to_joint(np.zeros(self.motor_size)) if position is None else position)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = target / self._scale
        self.data.ctrl[self._act] = target / self._scale
        mujoco.mj_forward(self.model, self.data)

    def _clamp(self, target: Sequence[float]) -> np.ndarray:
        """(N,) joint units clamped to the actuators' ctrlrange; non-finite input or another size is an error."""
        target = np.asarray(target, dtype=np.float64)
        if target.size != self.motor_size:
            raise PemjError(f"this body has {self.motor_size} actuators {list(self.motor_names)}; a target of "
                            f"{target.size} values does not fit it")
        target = target.reshape(self.motor_size)
        if not np.all(np.isfinite(target)):
            raise PemjError(f"body target must be finite, not {target.tolist()}")
        return np.clip(target, self.travel[:, 0], self.travel[:, 1])

    # --- moves ----------------------------------------------------------------------------------------

    def move(self, target: Sequence[float], frames: bool = False) -> Move:
        """Drive to the normalised target (N,) in [0, 1]^N (clamped) and return the samples."""
        target = np.asarray(target, dtype=np.float64)
        if not np.all(np.isfinite(target)):
            raise PemjError(f"body target must be finite, not {target.tolist()}")
        if target.size != self.motor_size:
            raise PemjError(f"this body has {self.motor_size} actuators {list(self.motor_names)}; a command of "
                            f"{target.size} values does not fit it")
        return self.move_to(self.command_to_joint(target.reshape(self.motor_size)), frames=frames)

    def move_mm(self, target_mm: Sequence[float], frames: bool = False) -> Move:
        """The gantry's name for :meth:`move_to`."""
        return self.move_to(target_mm, frames=frames)

    def move_to(self, target: Sequence[float], frames: bool = False) -> Move:
        """Drive to ``target`` (N,) joint units, clamped to the travel, and return the samples (module doc)."""
        if frames and self.camera is None:
            raise PemjError("this body was made with render=False; it cannot return frames")
        target = self._clamp(target)
        self.data.ctrl[self._act] = target / self._scale
        if self.motor_size == 2:
            qpos, cameras, times, shots, settled = self._settle_two(target / self._scale, frames)
        else:
            qpos, cameras, times, shots, settled = self._settle_any(target / self._scale, frames)
        qpos_array = np.array(qpos)
        joint_positions = qpos_array[:, self._qadr] * self._scale
        looks, headings = look_points_mm(np.array(cameras[0]), np.array(cameras[1]).reshape(-1, 3, 3))
        times_s = np.array(times)
        return Move(joint_positions=joint_positions, positions=self.normalise(joint_positions), look_mm=looks,
                    heading_deg=headings, times_s=times_s, frames=np.array(shots) if frames else None,
                    settled=settled, duration_s=float(times_s[-1] - times_s[0]), target=target, qpos=qpos_array)

    def _settle_two(self, target_si: np.ndarray, frames: bool) -> tuple[list, tuple, list, list, bool]:
        """:meth:`move_to`'s physics loop for two actuators, unrolled (the gantry's hot path): the samples'
        qpos, camera poses (positions and row-major rotations, as ``mj_step1``'s kinematics left them), times,
        frames and whether it settled. The same arithmetic as
        :meth:`_settle_any`."""
        model, data = self.model, self.data
        tx, ty = target_si.tolist()
        tol_x, tol_y = self._tolerance.tolist()
        vtol_x, vtol_y = self._speed_tolerance.tolist()
        wx, wy = self._path_weight
        spacing = self.config.sample_spacing_mm / MM_PER_M
        (ix, iy), (ivx, ivy) = self._qadr, self._vadr
        steps = max(1, int(math.ceil(self.config.move_timeout_s / self.dt - 1e-9)))
        qpos_now, qvel_now = data.qpos, data.qvel

        mujoco.mj_step1(model, data)
        x, y = float(qpos_now[ix]), float(qpos_now[iy])
        position_view, rotation_view = self._camera_position_view, self._camera_rotation_view
        qpos, times = [data.qpos.copy()], [data.time]
        cameras = ([position_view.copy()], [rotation_view.copy()])
        shots = [self.camera.render(data)] if frames else []
        path, mark = 0.0, spacing
        settled = False
        recorded_last = True
        for _ in range(steps):
            mujoco.mj_step2(model, data)
            mujoco.mj_step1(model, data)
            nx, ny = float(qpos_now[ix]), float(qpos_now[iy])
            path += math.hypot(wx * (nx - x), wy * (ny - y))
            x, y = nx, ny
            recorded_last = path >= mark
            if recorded_last:
                mark = (math.floor(path / spacing) + 1.0) * spacing
                qpos.append(data.qpos.copy())
                cameras[0].append(position_view.copy())
                cameras[1].append(rotation_view.copy())
                times.append(data.time)
                if frames:
                    shots.append(self.camera.render(data))
            if (abs(x - tx) < tol_x and abs(y - ty) < tol_y
                    and abs(float(qvel_now[ivx])) < vtol_x and abs(float(qvel_now[ivy])) < vtol_y):
                settled = True
                break
        if not recorded_last:
            qpos.append(data.qpos.copy())
            cameras[0].append(position_view.copy())
            cameras[1].append(rotation_view.copy())
            times.append(data.time)
            if frames:
                shots.append(self.camera.render(data))
        return qpos, cameras, times, shots, settled

    def _settle_any(self, target_si: np.ndarray, frames: bool) -> tuple[list, tuple, list, list, bool]:
        """:meth:`move_to`'s physics loop for any number of actuators (see :meth:`_settle_two`), on Python floats:
        per physics step, N joint values read once, the path's step and the settle test in plain arithmetic (the
        numpy calls of a vector version cost more than the step itself at N ≤ 7)."""
        model, data = self.model, self.data
        qadr, vadr = self._qadr, self._vadr
        contiguous = (qadr == list(range(qadr[0], qadr[0] + len(qadr)))
                      and vadr == list(range(vadr[0], vadr[0] + len(vadr))))
        q_slice, v_slice = (slice(qadr[0], qadr[-1] + 1), slice(vadr[0], vadr[-1] + 1)) if contiguous else (qadr, vadr)
        weight = list(self._path_weight)
        targets, tolerance, speed = target_si.tolist(), self._tolerance.tolist(), self._speed_tolerance.tolist()
        spacing = self.config.sample_spacing_mm / MM_PER_M
        steps = max(1, int(math.ceil(self.config.move_timeout_s / self.dt - 1e-9)))
        qpos_now, qvel_now = data.qpos, data.qvel

        mujoco.mj_step1(model, data)
        current = qpos_now[q_slice].tolist()
        position_view, rotation_view = self._camera_position_view, self._camera_rotation_view
        qpos, times = [data.qpos.copy()], [data.time]
        cameras = ([position_view.copy()], [rotation_view.copy()])
        shots = [self.camera.render(data)] if frames else []
        path, mark = 0.0, spacing
        settled = False
        recorded_last = True
        for _ in range(steps):
            mujoco.mj_step2(model, data)
            mujoco.mj_step1(model, data)
            now = qpos_now[q_slice].tolist()
            path += math.hypot(*[w * (a - b) for w, a, b in zip(weight, now, current)])
            current = now
            recorded_last = path >= mark
            if recorded_last:
                mark = (math.floor(path / spacing) + 1.0) * spacing
                qpos.append(data.qpos.copy())
                cameras[0].append(position_view.copy())
                cameras[1].append(rotation_view.copy())
                times.append(data.time)
                if frames:
                    shots.append(self.camera.render(data))
            if (all(abs(a - t) < tol for a, t, tol in zip(now, targets, tolerance))
                    and all(abs(v) < vtol for v, vtol in zip(qvel_now[v_slice].tolist(), speed))):
                settled = True
                break
        if not recorded_last:
            qpos.append(data.qpos.copy())
            cameras[0].append(position_view.copy())
            cameras[1].append(rotation_view.copy())
            times.append(data.time)
            if frames:
                shots.append(self.camera.render(data))
        return qpos, cameras, times, shots, settled

    def _views(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the camera looks, (k, 2) mm, and its heading, (k,) degrees, at each row of ``qpos`` (k, nq),
        by the kinematics on a second ``MjData`` (the simulation's own is not touched)."""
        model, probe, camera = self.model, self._probe, self._camera_id
        looks, headings = np.empty((len(qpos), 2)), np.empty(len(qpos))
        for row, pose in enumerate(qpos):
            probe.qpos[:] = pose
            mujoco.mj_kinematics(model, probe)
            mujoco.mj_camlight(model, probe)
            rotation = probe.cam_xmat[camera].reshape(3, 3)
            looks[row] = look_point_mm(probe.cam_xpos[camera], rotation)
            headings[row] = heading_deg(rotation)
        return looks, headings

    def settled_qpos(self, commands: np.ndarray) -> np.ndarray:
        """The pose each normalised command (k, N) (clamped) settles in, (k, nq) float64 (m, rad): the actuated
        joints at the position actuators' targets, every other joint at ``qpos0``.

        A position servo with no load on its joint (the bodies move in the desk's plane, so gravity does no work
        on their joints, docs/bodies.md) comes to rest where its spring force is zero, which is the target: a
        move that settles ends within ``sim.settle_position_mm``/``_deg`` of this pose."""
        commands = np.asarray(commands, dtype=np.float64).reshape(-1, self.motor_size)
        qpos = np.repeat(self.model.qpos0[None], len(commands), axis=0)
        qpos[:, self._qadr] = (self._low + np.clip(commands, 0.0, 1.0) * self._span) / self._scale
        return qpos

    def look_at(self, commands: np.ndarray) -> np.ndarray:
        """Where the camera would look at each normalised command (k, N) (clamped; the body at rest there),
        (k, 2) float64 mm: for the figures of where the inverse model sends its goals."""
        return self.views_at(commands)[0]

    def views_at(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the camera would look, (k, 2) float64 mm, and its heading, (k,) degrees, at the settled pose of
        each normalised command (k, N) (:meth:`settled_qpos`); the simulation is not touched."""
        return self._views(self.settled_qpos(commands))

    def render_commands(self, commands: np.ndarray) -> np.ndarray:
        """The frame at the settled pose of each normalised command (k, N) (:meth:`settled_qpos`),
        (k, 64, 64) uint8, drawn on the second ``MjData``: the simulation's state is not touched, so a run that
        asks for these frames goes on exactly as one that does not."""
        if self.camera is None:
            raise PemjError("this body was made with render=False; it cannot render")
        return self.camera.render_poses(self._probe, self.settled_qpos(commands))

    def drive(self, target: Sequence[float]) -> bool:
        """The scan's fast path: drive to ``target`` (N,) joint units without samples; True if it settled.

        Same physics as :meth:`move_to`, with the settle test made every :data:`DRIVE_CHECK_STEPS` steps;
        afterwards :attr:`position` is current.
        """
        model, data = self.model, self.data
        target = self._clamp(target) / self._scale
        data.ctrl[self._act] = target
        chunks = max(1, int(math.ceil(self.config.move_timeout_s / (self.dt * DRIVE_CHECK_STEPS) - 1e-9)))
        settled = False
        for _ in range(chunks):
            mujoco.mj_step(model, data, DRIVE_CHECK_STEPS)
            if (np.all(np.abs(data.qpos[self._qadr] - target) < self._tolerance)
                    and np.all(np.abs(data.qvel[self._vadr]) < self._speed_tolerance)):
                settled = True
                break
        mujoco.mj_forward(model, data)
        return settled

    def drive_mm(self, target_mm: Sequence[float]) -> bool:
        """The gantry's name for :meth:`drive`."""
        return self.drive(target_mm)

    # --- frames -----------------------------------------------------------------------------------------

    def open_camera(self) -> None:
        """Open the GL camera of a body made with ``render=False``, where it is first needed (a Gymnasium
        environment does so lazily, so that a process may build one and fork before any GL context exists)."""
        if self.camera is None:
            from pemj.world.camera import Camera

            self.camera = Camera(self.model, CAMERA_NAME)

    def render(self) -> np.ndarray:
        """The camera frame at the current state, (64, 64) uint8."""
        if self.camera is None:
            raise PemjError("this body was made with render=False; it cannot render")
        return self.camera.render(self.data)

    def render_states(self, move: Move, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """Frames of the chosen samples of ``move``, (k, 64, 64) uint8, rendered after the fact.

        Each sample's joint positions are set, the kinematics recomputed and the frame rendered
        (:meth:`pemj.world.camera.Camera.render_poses`); the current state is restored afterwards with
        :func:`mujoco.mj_forward`. The frames equal those of ``move(frames=True)``.
        """
        if self.camera is None:
            raise PemjError("this body was made with render=False; it cannot render")
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        saved = self.data.qpos.copy()
        try:
            return self.camera.render_poses(self.data, move.qpos[indices])
        finally:
            self.data.qpos[:] = saved
            mujoco.mj_forward(self.model, self.data)

    # --- checkpoints ------------------------------------------------------------------------------------

    def state(self) -> np.ndarray:
        """A checkpoint of the simulation, (k,) float64 (MuJoCo's full integration state)."""
        state = np.empty(mujoco.mj_stateSize(self.model, STATE_SPEC))
        mujoco.mj_getState(self.model, self.data, state, STATE_SPEC)
        return state

    def restore(self, state: np.ndarray) -> None:
        """Return to a :meth:`state` checkpoint; the continuation is bit-identical."""
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (mujoco.mj_stateSize(self.model, STATE_SPEC),):
            raise PemjError(f"body checkpoint has shape {state.shape}, this scene needs "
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

    def __enter__(self) -> "Body":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


Gantry = Body
"""The gantry's name for :class:`Body` (every scene before the bodies held the gantry)."""


def require_gantry(config: SimConfig, what: str) -> None:
    """Refuse in one line a scene whose body is not the gantry (actuators ``x``, ``y`` on slides), for ``what`` (a
    command or measurement written for the gantry alone)."""
    with Body(config, render=False) as body:
        if body.motor_names != AXES or body.joint_units != ("mm", "mm"):
            raise PemjError(f"{what} measures the gantry; the body of {config.scene} has actuators "
                            f"{', '.join(body.motor_names)}: leave sim.scene at a gantry scene (docs/bodies.md)")
