"""The shipped robot bodies other than the gantry: mjcf/arm3.xml and mjcf/arm7.xml, each placed in the v3 desk
(mjcf/scene_v3_arm3.xml, mjcf/scene_v3_arm7.xml = mjcf/desk_v3.xml + the arm). No GL is needed.

A body is an MJCF with N position actuators and the camera ``down``; a command is a point of [0, 1]^N, mapped
onto each actuator's ctrlrange. Checked here, for each arm (docs/bodies.md gives the design and the numbers):

- the MuJoCo model check: it compiles, 20 s of random commands raise no mjData.warning, and the camera stays
  over the desk throughout (the point under it inside the gantry's camera square [0, 0.785] m², 600 mm up,
  looking straight down);
- the kinematic claim of the MJCF headers: over the whole ctrlrange box (its 2^N corners and random samples)
  the point under the camera stays inside the square, with the documented coverage and heading range;
- the drive: kp and damping are critically damped at each joint's largest inertia, and steps from rest
  settle within 1.5 x the gantry's own time for a long move (measured here, on scene_v3.xml).
"""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest
from scipy.optimize import minimize

from pemj.world.assets import mjcf_dir, scene_files
from pemj.common.config import SimConfig
from pemj.world.sim import CAMERA_NAME, apply_camera_geometry

MJCF = mjcf_dir()
BODIES = {"arm3": 3, "arm7": 7}
"""Body name → number of joints (= position actuators j1..jN)."""

SQUARE_M = 0.785
"""Side of the gantry's camera square [0, 0.785] m²: its ctrlrange on both axes (mjcf/README.md). "The camera over
the desk" means the point under the camera stays in it; then the 0.6 m wide view stays on the desk and its margin."""
CAMERA_HEIGHT_M = 0.600
"""The v3 world's camera height above the desk plane (its camera_height_mm numeric)."""
CAMERA_HEIGHT_TOL_M = 0.001
CAMERA_FOVY_DEG = 53.0
DESIGN_MARGIN_M = 0.003
"""Both arms keep the point under the camera at least 3 mm inside the square over the ctrlrange box (the
headers' forward-kinematics figures), so that small coupled excursions of the joints cannot leave it."""
HARD_STOP_MARGIN_DEG = 1.0
"""Joint range = ctrlrange widened by 1° on each side (the arms' hard stops)."""

RANDOM_RUN_S = 20.0
COMMAND_PERIOD_S = 0.5
RANDOM_SEED = 20240
SETTLE_POSITION_DEG = 0.5
SETTLE_VELOCITY_DEG_S = 5.0
SETTLE_STEPS = 50
SETTLE_TIMEOUT_S = 6.0
SETTLE_FACTOR = 1.5
"""An arm's worst step may take at most this many times the gantry's long move."""
GANTRY_MOVE_M = (0.75, 0.75)
"""The gantry's long move, from (0, 0): both axes over the learner's whole command range (0..750 mm)."""

GANTRY_SPEED_M_S = 0.4
"""The gantry's saturated speed (mjcf/README.md): the arms' speed limits give a full-span move its duration."""
NATURAL_FREQUENCY_RAD_S = 40.0
"""The gantry's ω, used by the arms too: kp = I ω², b = 2 I ω."""

KINEMATIC_SAMPLES = 20_000
"""Uniform samples of the ctrlrange box for the kinematic check (docs/bodies.md used 200,000)."""
CELL_M = 0.005
"""Coverage grid: 5 mm cells of the square (the authors' scan step)."""
MIN_SAMPLED_COVERAGE = {"arm3": 0.44, "arm7": 0.35}
"""Lower bounds on the fraction of 5 mm cells hit by the corners + 20,000 samples (measured 0.453 and 0.361: far
fewer samples than cells near the reach's edges, so an underestimate; docs/bodies.md has the converged figures)."""
MIN_ARM3_COVERAGE = 0.78
"""arm3's reach by inverse kinematics on 10 mm cells and 360 headings (measured 0.797; 0.790 on 5 mm cells with
2,000 headings, docs/bodies.md)."""
IK_CELL_M = 0.010
IK_HEADINGS = 360
HEADING_RANGE_DEG = {"arm3": (-248.5, 248.5), "arm7": (-248.5, 248.5)}
"""Range of the camera's heading (world angle of the image's right edge) over the ctrlrange box."""


def load(name: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(MJCF / f"scene_v3_{name}.xml"))
    apply_camera_geometry(model, name)  # what pemj does to any scene: must leave the camera at 600 mm
    return model, mujoco.MjData(model)


def to_ctrl(model: mujoco.MjModel, command: np.ndarray) -> np.ndarray:
    """A command in [0, 1]^N → actuator targets, mapped onto each actuator's ctrlrange."""
    low, high = model.actuator_ctrlrange.T
    return low + np.asarray(command) * (high - low)


def joint_arrays(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """qpos and dof addresses of the actuated joints, in actuator order."""
    joints = model.actuator_trnid[:, 0]
    return model.jnt_qposadr[joints], model.jnt_dofadr[joints]


def rest_at(model: mujoco.MjModel, data: mujoco.MjData, command: np.ndarray) -> None:
    """Put the arm at rest on ``command``: joints on their targets, no velocity."""
    mujoco.mj_resetData(model, data)
    qadr, _ = joint_arrays(model)
    data.ctrl[:] = to_ctrl(model, command)
    data.qpos[qadr] = data.ctrl
    mujoco.mj_forward(model, data)


# --- the desk without the gantry -------------------------------------------------------------------------------

def _after_header(text: str) -> str:
    return text[text.index("-->") + len("-->"):]


def test_desk_v3_repeats_scene_v3_without_the_gantry():
    scene = (MJCF / "scene_v3.xml").read_text()
    desk = (MJCF / "desk_v3.xml").read_text()
    assert _after_header(desk) == _after_header(scene).replace('  <include file="gantry.xml"/>\n\n', "", 1)
    model = mujoco.MjModel.from_xml_path(str(MJCF / "desk_v3.xml"))
    assert model.nu == 0 and model.njnt == 0 and model.ncam == 0, "the desk holds no robot"
    gantry = mujoco.MjModel.from_xml_path(str(MJCF / "scene_v3.xml"))
    robot_geoms = int(np.sum(gantry.geom_group == 1))
    assert model.ngeom == gantry.ngeom - robot_geoms


@pytest.mark.parametrize("name", BODIES)
def test_arm_scene_files_are_the_desk_the_arm_and_the_textures(name):
    files = {path.relative_to(MJCF).as_posix() for path in scene_files(MJCF / f"scene_v3_{name}.xml")}
    assert files == {f"scene_v3_{name}.xml", "desk_v3.xml", f"{name}.xml", "assets/desk.png", "assets/notebook.png"}


# --- the MuJoCo model check ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", BODIES)
def test_body_compiles_with_its_names_and_camera(name):
    model, data = load(name)
    n = BODIES[name]
    names = [f"j{i}" for i in range(1, n + 1)]
    assert model.nu == n and [model.actuator(i).name for i in range(n)] == names
    for i, joint in enumerate(names):
        assert model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        assert model.joint(model.actuator_trnid[i, 0]).name == joint
        assert model.jnt_type[model.joint(joint).id] == mujoco.mjtJoint.mjJNT_HINGE
        assert np.allclose(model.jnt_axis[model.joint(joint).id], (0.0, 0.0, 1.0)), "links move in a horizontal plane"
        assert model.sensor(f"{joint}_pos").type == mujoco.mjtSensor.mjSENS_JOINTPOS
        assert model.sensor(f"{joint}_vel").type == mujoco.mjtSensor.mjSENS_JOINTVEL
    joints = model.actuator_trnid[:, 0]
    stops = np.degrees(model.jnt_range[joints] - model.actuator_ctrlrange) * (-1.0, 1.0)
    assert np.allclose(stops, HARD_STOP_MARGIN_DEG, atol=1e-3), "hard stops 1° outside the usable range"
    assert (model.actuator_ctrlrange[:, 0] < 0.0).all() and (model.actuator_ctrlrange[:, 1] > 0.0).all(), \
        "qpos0, the rest pose, lies inside the usable range"
    robot = np.array([model.geom(i).name.startswith(f"{name}_") for i in range(model.ngeom)])
    assert robot.sum() >= n + 2, "every geom of the arm is named after it"
    assert (model.geom_group[robot] == 1).all(), "pemj's camera never draws the robot (group 1)"
    assert (model.geom_group[~robot] != 1).all(), "the desk draws nothing in the robot's group"
    assert (model.geom_contype[robot] == 0).all() and (model.geom_conaffinity[robot] == 0).all()
    camera = model.camera(CAMERA_NAME).id
    assert model.cam_fovy[camera] == pytest.approx(CAMERA_FOVY_DEG)
    mujoco.mj_forward(model, data)
    assert data.cam_xpos[camera][2] == pytest.approx(CAMERA_HEIGHT_M, abs=1e-9)
    assert model.opt.timestep == pytest.approx(0.001) and model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER


@pytest.mark.parametrize("name", BODIES)
def test_random_commands_raise_no_warning_and_keep_the_camera_over_the_desk(name):
    model, data = load(name)
    rng = np.random.default_rng(RANDOM_SEED)
    camera = model.camera(CAMERA_NAME).id
    qadr, _ = joint_arrays(model)
    period = round(COMMAND_PERIOD_S / model.opt.timestep)
    steps = round(RANDOM_RUN_S / model.opt.timestep)
    positions = np.empty((steps, 3))
    view_axes = np.empty((steps, 3))
    beyond = np.empty(steps)
    low, high = model.actuator_ctrlrange.T
    for step in range(steps):
        if step % period == 0:
            data.ctrl[:] = to_ctrl(model, rng.uniform(0.0, 1.0, model.nu))
        mujoco.mj_step(model, data)
        positions[step] = data.cam_xpos[camera]
        view_axes[step] = data.cam_xmat[camera].reshape(3, 3)[:, 2]
        beyond[step] = np.max(np.maximum(low - data.qpos[qadr], data.qpos[qadr] - high))
    assert data.time == pytest.approx(RANDOM_RUN_S)
    assert [int(w.number) for w in data.warning] == [0] * len(data.warning), "no mjData.warning"
    assert np.isfinite(positions).all()
    x, y, z = positions.T
    assert x.min() >= 0.0 and x.max() <= SQUARE_M and y.min() >= 0.0 and y.max() <= SQUARE_M, \
        f"point under the camera left the square: x {x.min():.4f}..{x.max():.4f}, y {y.min():.4f}..{y.max():.4f} m"
    assert np.abs(z - CAMERA_HEIGHT_M).max() <= CAMERA_HEIGHT_TOL_M
    assert np.abs(view_axes - (0.0, 0.0, 1.0)).max() < 1e-9, "the camera looks straight down (along its -z)"
    assert np.degrees(beyond.max()) < HARD_STOP_MARGIN_DEG, "the hard stops are never touched"


# --- the kinematic claim ---------------------------------------------------------------------------------------

def _yaw(quat: np.ndarray) -> float:
    assert abs(quat[1]) < 1e-12 and abs(quat[2]) < 1e-12, "rotations about z only"
    return 2.0 * np.arctan2(quat[3], quat[0])


def planar_chain(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The arm as a planar chain read from the model: per joint body its offset (x, y) in the parent and its yaw,
    then the camera's offset and yaw in the last body. Bodies are nested in joint order from the world."""
    bodies = model.jnt_bodyid[model.actuator_trnid[:, 0]]
    for parent, child in zip(bodies[:-1], bodies[1:]):
        assert model.body_parentid[child] == parent
    assert model.body_parentid[bodies[0]] == 0
    camera = model.camera(CAMERA_NAME).id
    assert model.cam_bodyid[camera] == bodies[-1]
    offsets = model.body_pos[bodies][:, :2].copy()
    yaws = np.array([_yaw(model.body_quat[b]) for b in bodies])
    return offsets, yaws, model.cam_pos[camera][:2].copy(), _yaw(model.cam_quat[camera])


def forward(chain: tuple, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point under the camera (x, y) and its heading (rad) for joint angles q (..., N)."""
    offsets, yaws, cam_offset, cam_yaw = chain
    q = np.atleast_2d(q)
    angle = np.zeros(len(q))
    x = np.zeros(len(q))
    y = np.zeros(len(q))
    for i in range(q.shape[1]):
        x = x + np.cos(angle) * offsets[i, 0] - np.sin(angle) * offsets[i, 1]
        y = y + np.sin(angle) * offsets[i, 0] + np.cos(angle) * offsets[i, 1]
        angle = angle + yaws[i] + q[:, i]
    x = x + np.cos(angle) * cam_offset[0] - np.sin(angle) * cam_offset[1]
    y = y + np.sin(angle) * cam_offset[0] + np.cos(angle) * cam_offset[1]
    return x, y, angle + cam_yaw


def _exact_bounds(chain: tuple, q: np.ndarray, low: np.ndarray, high: np.ndarray) -> list[float]:
    """min x, max x, min y, max y over the box: local minimisation from the 5 best samples of each."""
    bounds = []
    for index, sign in ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)):
        values = sign * forward(chain, q)[index]
        best = float(values.min())
        for start in np.argsort(values)[:5]:
            result = minimize(lambda p: sign * forward(chain, p)[index][0], q[start], method="L-BFGS-B",
                              bounds=list(zip(low, high)))
            best = min(best, float(result.fun))
        bounds.append(sign * best)
    return bounds


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def reach_3r(chain: tuple, low: np.ndarray, high: np.ndarray, cell: float, headings: int) -> float:
    """Fraction of the square's cells whose centre the 3-joint arm's camera point reaches, by inverse kinematics:
    for each heading, the wrist (joint 3) lies L3 behind the point, and a 2-link solution (either elbow) must
    give all three joint angles inside the box. Needs a straight chain (offsets along x) and ranges symmetric
    about 0 and narrower than a turn, as arm3's are."""
    offsets, yaws, cam_offset, cam_yaw = chain
    assert np.allclose(offsets[1:, 1], 0.0) and cam_offset[1] == 0.0
    assert np.allclose(low, -high) and (high < np.pi).all()
    lengths = (offsets[1, 0], offsets[2, 0], cam_offset[0])
    centres = np.arange(cell / 2.0, SQUARE_M, cell)
    px, py = (grid.ravel() for grid in np.meshgrid(centres, centres, indexing="ij"))
    px, py = px - offsets[0, 0], py - offsets[0, 1]
    reached = np.zeros(px.shape, bool)
    for heading in np.linspace(-high.sum(), high.sum(), headings):
        a3 = heading - cam_yaw  # world angle of link 3
        wx, wy = px - lengths[2] * np.cos(a3), py - lengths[2] * np.sin(a3)
        cos_elbow = (wx**2 + wy**2 - lengths[0] ** 2 - lengths[1] ** 2) / (2.0 * lengths[0] * lengths[1])
        possible = np.abs(cos_elbow) <= 1.0
        for sign in (1.0, -1.0):
            elbow = sign * np.arccos(np.clip(cos_elbow, -1.0, 1.0))
            a1 = np.arctan2(wy, wx) - np.arctan2(lengths[1] * np.sin(elbow), lengths[0] + lengths[1] * np.cos(elbow))
            a2 = a1 + elbow
            q = np.stack([_wrap(a1 - yaws[0]), _wrap(a2 - a1 - yaws[1]), _wrap(a3 - a2 - yaws[2])], -1)
            reached |= possible & (np.abs(q) <= high).all(-1)
    return float(reached.mean())


@pytest.mark.parametrize("name", BODIES)
def test_the_camera_stays_over_the_desk_for_the_whole_motor_range(name):
    model, data = load(name)
    n = BODIES[name]
    chain = planar_chain(model)
    low, high = model.actuator_ctrlrange.T
    rng = np.random.default_rng(RANDOM_SEED)
    corners = np.array(list(itertools.product(*zip(low, high))))
    q = np.vstack([corners, rng.uniform(low, high, (KINEMATIC_SAMPLES, n))])
    qadr, _ = joint_arrays(model)
    camera = model.camera(CAMERA_NAME).id
    for sample in q[:: len(q) // 20]:  # the planar chain is the model's kinematics
        data.qpos[qadr] = sample
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        x, y, heading = forward(chain, sample)
        xmat = data.cam_xmat[camera].reshape(3, 3)
        assert data.cam_xpos[camera][:2] == pytest.approx([x[0], y[0]], abs=1e-9)
        assert np.arctan2(xmat[1, 0], xmat[0, 0]) == pytest.approx(np.angle(np.exp(1j * heading[0])), abs=1e-9)
    x, y, heading = forward(chain, q)
    x_min, x_max, y_min, y_max = _exact_bounds(chain, q, low, high)
    margin = min(x_min, y_min, SQUARE_M - x_max, SQUARE_M - y_max)
    assert margin >= DESIGN_MARGIN_M, \
        f"{name}: x {x_min:.4f}..{x_max:.4f}, y {y_min:.4f}..{y_max:.4f} m over the ctrlrange box"
    assert np.degrees([heading.min(), heading.max()]) == pytest.approx(HEADING_RANGE_DEG[name], abs=0.01)
    cells = int(round(SQUARE_M / CELL_M))
    hit = np.zeros((cells, cells), bool)
    hit[np.minimum((x / CELL_M).astype(int), cells - 1), np.minimum((y / CELL_M).astype(int), cells - 1)] = True
    print(f"\n{name}: x {x_min:.4f}..{x_max:.4f} m, y {y_min:.4f}..{y_max:.4f} m (margin {margin * 1000:.1f} mm); "
          f"5 mm cells hit by {len(q)} configurations {hit.mean():.3f}; heading "
          f"{np.degrees(heading.min()):.1f}..{np.degrees(heading.max()):.1f} deg")
    assert hit.mean() >= MIN_SAMPLED_COVERAGE[name]
    if n == 3:
        reach = reach_3r(chain, low, high, IK_CELL_M, IK_HEADINGS)
        print(f"{name}: reach by inverse kinematics, {IK_CELL_M * 1000:.0f} mm cells: {reach:.3f}")
        assert reach >= MIN_ARM3_COVERAGE


# --- the drive -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", BODIES)
def test_gains_are_critically_damped_at_the_largest_inertia(name):
    """kp = I ω², b = 2 I ω with I ≥ every M_ii over the box (ζ ≥ 1, = 1 within 1 % at the largest), and the
    torque limit F = v b gives a full span the gantry's cruise time (0.785 m at 0.4 m/s)."""
    model, data = load(name)
    n = BODIES[name]
    low, high = model.actuator_ctrlrange.T
    rng = np.random.default_rng(RANDOM_SEED)
    q = np.vstack([np.array(list(itertools.product(*zip(low, high)))), rng.uniform(low, high, (500, n))])
    qadr, vadr = joint_arrays(model)
    full = np.zeros((model.nv, model.nv))
    largest = np.zeros(n)
    for sample in q:
        data.qpos[qadr] = sample
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, full)
        largest = np.maximum(largest, np.diag(full)[vadr])
    kp = model.actuator_gainprm[:, 0]
    assert np.allclose(-model.actuator_biasprm[:, 1], kp) and np.allclose(model.actuator_biasprm[:, 2], 0.0)
    damping = model.dof_damping[vadr]
    inertia = kp / NATURAL_FREQUENCY_RAD_S**2
    assert damping == pytest.approx(2.0 * inertia * NATURAL_FREQUENCY_RAD_S, rel=1e-9)
    zeta = damping / (2.0 * np.sqrt(kp * largest))
    assert (zeta >= 1.0).all() and (zeta <= 1.01).all(), f"damping ratio at the largest inertia: {zeta}"
    speed = (high - low) * GANTRY_SPEED_M_S / SQUARE_M
    assert model.actuator_forcerange[:, 1] == pytest.approx(speed * damping, rel=2e-3)
    assert np.allclose(model.actuator_forcerange[:, 0], -model.actuator_forcerange[:, 1])


@pytest.fixture(scope="module")
def gantry_settle_s() -> float:
    """The gantry's own time for its long move, (0, 0) → (0.75, 0.75) m, settled as pemj.world.sim settles a move
    (both axes within settle_position_mm of the target and slower than settle_velocity_mm_s)."""
    config = SimConfig()
    model = mujoco.MjModel.from_xml_path(str(MJCF / "scene_v3.xml"))
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(axis).id] for axis in ("x", "y")]
    vadr = [model.jnt_dofadr[model.joint(axis).id] for axis in ("x", "y")]
    for axis, target in zip(("x", "y"), GANTRY_MOVE_M):
        data.ctrl[model.actuator(axis).id] = target
    tol = config.settle_position_mm / 1000.0
    vtol = config.settle_velocity_mm_s / 1000.0
    while data.time < SETTLE_TIMEOUT_S:
        mujoco.mj_step(model, data)
        if (np.abs(data.qpos[qadr] - GANTRY_MOVE_M) < tol).all() and (np.abs(data.qvel[vadr]) < vtol).all():
            return float(data.time)
    raise AssertionError("the gantry's long move did not settle")


def settle_time(model: mujoco.MjModel, data: mujoco.MjData, start: np.ndarray, command: np.ndarray) -> float:
    """Simulated time from rest at ``start`` until every joint is within 0.5° of its target and slower than
    5°/s after the step to ``command`` (inf if that takes longer than SETTLE_TIMEOUT_S)."""
    rest_at(model, data, start)
    qadr, vadr = joint_arrays(model)
    target = to_ctrl(model, command)
    data.ctrl[:] = target
    tol = np.radians(SETTLE_POSITION_DEG)
    vtol = np.radians(SETTLE_VELOCITY_DEG_S)
    while data.time < SETTLE_TIMEOUT_S:
        mujoco.mj_step(model, data)
        if (np.abs(data.qpos[qadr] - target) < tol).all() and (np.abs(data.qvel[vadr]) < vtol).all():
            return float(data.time)
    return float("inf")


@pytest.mark.parametrize("name", BODIES)
def test_steps_settle_in_about_the_gantry_time(name, gantry_settle_s):
    model, data = load(name)
    rng = np.random.default_rng(RANDOM_SEED)
    times = np.array([settle_time(model, data, rng.uniform(0, 1, model.nu), rng.uniform(0, 1, model.nu))
                      for _ in range(SETTLE_STEPS)])
    full_span = settle_time(model, data, np.zeros(model.nu), np.ones(model.nu))
    print(f"\n{name}: {SETTLE_STEPS} random steps from rest settle in {np.median(times):.3f} s (median), "
          f"{times.max():.3f} s (worst); all joints 0 -> 1: {full_span:.3f} s; gantry (0,0) -> (0.75,0.75) m: "
          f"{gantry_settle_s:.3f} s")
    assert np.isfinite(times).all()
    assert times.max() <= SETTLE_FACTOR * gantry_settle_s
    assert full_span <= SETTLE_FACTOR * gantry_settle_s
