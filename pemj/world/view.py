"""Where a camera looks on the desk, and its heading: the geometry that the bodies (:mod:`pemj.world.sim`) and the fake
camera (:mod:`pemj.world.camera`) share, in a module of its own so that neither imports the other. NumPy only.

The desk is the plane z = 0; a camera's optical axis is its −z (MuJoCo's convention), its image's right edge its +x.
"""

from __future__ import annotations

import math

import numpy as np

from pemj.common.errors import PemjError

MM_PER_M = 1000.0
"""The MJCF is in metres, pemj talks millimetres."""
CAMERA_NAME = "down"
"""The camera every body carries (docs/bodies.md)."""


def look_point_mm(camera_position: np.ndarray, camera_rotation: np.ndarray) -> np.ndarray:
    """Where a camera looks: its optical axis (−z of ``camera_rotation`` (3, 3), world from camera) from
    ``camera_position`` (3,) m, met with the desk plane z = 0; (2,) float64 mm. A camera that looks straight
    down gives its own x, y (the gantry's carriage position, bit for bit)."""
    axis = -np.asarray(camera_rotation, dtype=np.float64)[:, 2]
    if axis[2] >= 0.0:
        raise PemjError(f"camera '{CAMERA_NAME}' does not look down at the desk (its axis is {axis.round(3).tolist()})")
    depth = camera_position[2] / -axis[2]
    return (camera_position[:2] + depth * axis[:2]) * MM_PER_M


def look_points_mm(camera_positions: np.ndarray, camera_rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`look_point_mm` and :func:`heading_deg` of k camera poses at once: positions (k, 3) m and rotations
    (k, 3, 3) → (k, 2) mm and (k,) degrees, with the same arithmetic element by element."""
    axis = -np.asarray(camera_rotations, dtype=np.float64)[:, :, 2]
    if np.any(axis[:, 2] >= 0.0):
        raise PemjError(f"camera '{CAMERA_NAME}' does not look down at the desk")
    depth = camera_positions[:, 2] / -axis[:, 2]
    looks = (camera_positions[:, :2] + depth[:, None] * axis[:, :2]) * MM_PER_M
    headings = np.degrees(np.arctan2(camera_rotations[:, 1, 0], camera_rotations[:, 0, 0]))
    return looks, headings


def heading_deg(camera_rotation: np.ndarray) -> float:
    """The world angle of the image's right edge (the camera's +x) in the desk plane, degrees in (−180, 180]."""
    rotation = np.asarray(camera_rotation, dtype=np.float64)
    return float(math.degrees(math.atan2(rotation[1, 0], rotation[0, 0])))
