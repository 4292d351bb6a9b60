"""Write a 7-joint arm MJCF from a design of design_search.py, with its drive tuned as arm3's and the explauto
arm's were (docs/bodies.md, "Masses and drive"): I = the largest M_ii over the ctrlrange box, rounded up to three
significant figures; kp = I w^2, b = 2 I w with w = 40 rad/s; torque limit F = v b with v = span x 0.4 / 0.785 /s.

    python results/world/arm7/make_arm.py DESIGN.json OUT.xml [--header HEADER.txt] [--round]

mjcf/arm7.xml was made, from the repository root, by
    python results/world/arm7/make_arm.py results/world/arm7/design.json mjcf/arm7.xml \
        --header results/world/arm7/header.txt > results/world/arm7/drive.json
--round rounds the base and lengths to 1 mm and the rest yaws and half-ranges to 0.5 deg (half-ranges down, so
that the box only shrinks). The model is compiled once in OUT's folder (a temporary file) to measure its inertia,
so that folder must hold what the arm's file needs (it needs nothing but itself).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path

import mujoco
import numpy as np

JOINTS = 7
OMEGA_RAD_S = 40.0
GANTRY_SPEED_M_S = 0.4
SQUARE_M = 0.785
HARD_STOP_DEG = 1.0
BAR_KG_PER_M = 1.0
MOTOR_KG = 0.4
CAMERA_KG = 0.15
ARMATURE_KG_M2 = 0.05
INERTIA_SAMPLES = 20_000
SEED = 20240


def round_up(value: float, figures: int = 3) -> float:
    exponent = math.floor(math.log10(value)) - figures + 1
    return math.ceil(value / 10.0**exponent - 1e-9) * 10.0**exponent


def fmt(value: float) -> str:
    return f"{value:.6g}"


def body_xml(lengths, yaws, halves, damping) -> str:
    """Nested link bodies; link i's bar along its +x, a motor at every joint after the first, the camera under
    the last tip, turned so that at rest its image is oriented as the gantry's."""
    lines = []
    indent = "    "
    for i in range(JOINTS):
        pad = indent + "  " * i
        pos = "0 0 0" if i == 0 else f"{fmt(lengths[i - 1])} 0 0"
        extra = ' childclass="arm7"' if i == 0 else ""
        if i == 0:
            pos = "BASE"
        lines.append(f'{pad}<body name="arm7_link{i + 1}"{extra} pos="{pos}" euler="0 0 {fmt(yaws[i])}">')
        lines.append(f'{pad}  <joint name="j{i + 1}" range="{fmt(-halves[i] - HARD_STOP_DEG)} '
                     f'{fmt(halves[i] + HARD_STOP_DEG)}" damping="{fmt(damping[i])}"/>')
        if i > 0:
            lines.append(f'{pad}  <geom name="arm7_motor{i + 1}" type="cylinder" size="0.03 0.03" mass="{MOTOR_KG}"/>')
        half = lengths[i] / 2.0
        lines.append(f'{pad}  <geom name="arm7_bar{i + 1}" type="box" pos="{fmt(half)} 0 0" '
                     f'size="{fmt(half)} 0.02 0.02" mass="{fmt(BAR_KG_PER_M * lengths[i])}"/>')
    pad = indent + "  " * JOINTS
    camera_yaw = -sum(yaws)
    lines.append(f'{pad}<geom name="arm7_camera_box" type="box" pos="{fmt(lengths[-1])} 0 -0.02" size="0.02 0.02 0.02" '
                 f'mass="{CAMERA_KG}"/>')
    lines.append(f'{pad}<camera name="down" pos="{fmt(lengths[-1])} 0 -0.02" euler="0 0 {fmt(camera_yaw)}" fovy="53" '
                 f'mode="fixed"/>')
    for i in reversed(range(JOINTS)):
        lines.append(indent + "  " * i + "</body>")
    return "\n".join(lines)


def document(base, lengths, yaws, halves, kp, damping, force, header: str) -> str:
    column = f"{fmt(base[0])} {fmt(base[1])} 0 {fmt(base[0])} {fmt(base[1])} 0.58"
    links = body_xml(lengths, yaws, halves, damping).replace("BASE", f"{fmt(base[0])} {fmt(base[1])} 0.62")
    actuators = "\n".join(
        f'    <position name="j{i + 1}" joint="j{i + 1}" kp="{fmt(kp[i])}" '
        f'ctrlrange="{-math.radians(halves[i]):.6f} {math.radians(halves[i]):.6f}" '
        f'forcerange="{-force[i]:.4g} {force[i]:.4g}"/>' for i in range(JOINTS))
    sensors = "\n".join([f'    <jointpos name="j{i + 1}_pos" joint="j{i + 1}"/>' for i in range(JOINTS)]
                        + [f'    <jointvel name="j{i + 1}_vel" joint="j{i + 1}"/>' for i in range(JOINTS)])
    return f"""<!--
{header}
-->
<mujoco model="arm7">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" integrator="Euler"/>

  <default>
    <default class="arm7">
      <geom contype="0" conaffinity="0" group="1" rgba="0.55 0.55 0.58 1"/>
      <joint type="hinge" axis="0 0 1" armature="{ARMATURE_KG_M2}"/>
    </default>
  </default>

  <worldbody>
    <geom name="arm7_column" class="arm7" type="cylinder" fromto="{column}" size="0.04"/>
{links}
  </worldbody>

  <actuator>
{actuators}
  </actuator>

  <sensor>
{sensors}
  </sensor>
</mujoco>
"""


def largest_inertia(xml: str, folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest M_ii of each joint over the box (128 corners + 20,000 samples)."""
    probe = folder / "_probe_arm7.xml"
    probe.write_text(xml)
    try:
        model = mujoco.MjModel.from_xml_path(str(probe))
    finally:
        probe.unlink()
    data = mujoco.MjData(model)
    low, high = model.actuator_ctrlrange.T
    rng = np.random.default_rng(SEED)
    corners = np.array(list(itertools.product(*zip(low, high))))
    q = np.vstack([corners, rng.uniform(low, high, (INERTIA_SAMPLES, JOINTS))])
    dofs = model.jnt_dofadr[model.actuator_trnid[:, 0]]
    qadr = model.jnt_qposadr[model.actuator_trnid[:, 0]]
    full = np.zeros((model.nv, model.nv))
    smallest, largest = np.full(JOINTS, np.inf), np.zeros(JOINTS)
    for sample in q:
        data.qpos[qadr] = sample
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, full)
        diagonal = np.diag(full)[dofs]
        smallest, largest = np.minimum(smallest, diagonal), np.maximum(largest, diagonal)
    return smallest, largest


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("design", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--round", action="store_true")
    parser.add_argument("--header", type=Path, help="text of the file's header comment")
    args = parser.parse_args()
    design = json.loads(args.design.read_text())
    base = np.array(design["base_m"])
    lengths = np.array(design["lengths_m"])
    yaws = np.array(design["rest_yaws_deg"])
    halves = np.array(design["half_ranges_deg"])
    if args.round:
        base, lengths = np.round(base, 3), np.maximum(np.round(lengths, 3), 0.001)
        yaws, halves = np.round(yaws * 2.0) / 2.0, np.floor(halves * 2.0) / 2.0
    header = (args.header.read_text().rstrip("\n") if args.header
              else "  pemj arm7 (generated by results/world/arm7/make_arm.py)")
    folder = args.out.parent
    ones = np.ones(JOINTS)
    smallest, largest = largest_inertia(document(base, lengths, yaws, halves, ones, ones, ones, header), folder)
    inertia = np.array([round_up(value) for value in largest])
    kp = inertia * OMEGA_RAD_S**2
    damping = 2.0 * inertia * OMEGA_RAD_S
    speed = np.radians(2.0 * halves) * GANTRY_SPEED_M_S / SQUARE_M
    force = speed * damping
    args.out.write_text(document(base, lengths, yaws, halves, kp, damping, force, header))
    summary = {"base_m": base.tolist(), "lengths_m": lengths.tolist(), "rest_yaws_deg": yaws.tolist(),
               "half_ranges_deg": halves.tolist(), "M_ii_min": smallest.tolist(), "M_ii_max": largest.tolist(),
               "inertia": inertia.tolist(), "kp": kp.tolist(), "damping": damping.tolist(),
               "speed_rad_s": speed.tolist(), "force": force.tolist()}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
