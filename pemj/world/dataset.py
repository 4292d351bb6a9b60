"""The synthetic visuo-motor dataset: raster scan or motor sample, fixed test set, file format, readers.

**Scan** (the gantry, and any body whose two actuators are slides). The gantry drives under its actuators
over the 5 mm grid 0..785 mm (158 × 158 = 24,964 points, AC §2.1) in a serpentine raster (x fast, y slow;
every move is one 5 mm step), settles at each point (``sim.settle_*`` tolerances) and takes one 64×64
grayscale frame there. Samples are stored in grid order, index = ix · n + iy with x = ix · step,
y = iy · step (the authors' table ``[x/5][y/5]``, AC §2.3), so the order does not depend on the scan path.

**Motor sample** (every other body, docs/bodies.md): as many commands as the scan has points (158² with the
default grid), a scrambled Halton sequence over the command box [0, 1]^N (:class:`scipy.stats.qmc.Halton`,
seeded by ``dataset.sample_seed``: fixed and space-filling), visited in that order; the body settles at each
and takes one frame. ``grid_mm`` then holds each commanded pose and ``positions_mm`` the measured one, in
joint units (mm on a slide, degrees on a hinge; the field names are the gantry's). Every dataset also holds
where the camera looked (``look_mm``, mm) and its heading (``heading_deg``), the quantities the diagnostics
predict from the codes.

**Test set.** ``dataset.test_size`` (200) indices drawn uniformly from all N samples by
``Seeds(dataset.test_seed).generator("test_set")``, distinct unless
``dataset.test_with_replacement`` (the authors' draw, which allowed duplicates, AC §8.1); kept
in draw order. ``dataset.test_draw: authors`` draws with their own generator instead (NumPy's legacy
``RandomState(test_seed).choice(n, test_size)``), so that on the same file order the test set is theirs. As in the
authors' code it may include points beyond the 750 mm motor range.

**File.** One ``.npz`` (zip of arrays) holding ``frames``, ``positions_mm``, ``grid_mm``,
``test_indices``, ``look_mm``, ``heading_deg`` (older files lack these two) and ``manifest`` (a JSON string:
scene hash, body, camera, GL backend, versions, grid, seed, time). It is written to a temporary file beside
the target and renamed, so a killed write never leaves a half file under the real name.

**Authors' layout.** A folder of ``x{XXX}_y{YYY}.jpeg`` files, coordinates in mm (AC §2.1);
:func:`read_jpeg_folder` converts to gray with the BT.601 weights and resizes to 64×64 by
bilinear interpolation with half-pixel centres and no antialiasing, which is what the authors'
``cv2.cvtColor`` + ``cv2.resize`` did, without needing OpenCV.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import time
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import imageio.v3 as iio
import numpy as np

from pemj.common.files import atomic_writer
from pemj.common.cache import cache_dir
from pemj.common.config import Config, DatasetConfig, SimConfig
from pemj.common.errors import PemjError
from pemj.common.fingerprint import frames_fingerprint
from pemj.common.seeding import Seeds

FORMAT = "pemj-dataset"
"""The ``manifest["format"]`` tag of a pemj dataset file."""
FORMAT_VERSION = 1
"""Bumped when the file layout changes."""
FRAME_SIZE = 64
"""Frame side, pixels (AC §2.1)."""
ARRAYS = ("frames", "positions_mm", "grid_mm", "test_indices")
"""The arrays of a dataset file besides the manifest."""
VIEW_ARRAYS = ("look_mm", "heading_deg")
"""Arrays a dataset file holds since the bodies (where the camera looked, its heading); older files lack them."""
JPEG_NAME = re.compile(r"^x(-?\d+(?:\.\d+)?)_y(-?\d+(?:\.\d+)?)\.jpe?g$", re.IGNORECASE)
"""File names of the authors' layout: ``x{XXX}_y{YYY}.jpeg``, mm (AC §2.1)."""
FRAME_LIKE_NAME = re.compile(r"^x(-?\d+(?:\.\d+)?)_y(-?\d+(?:\.\d+)?)\.(png|bmp|gif|tiff?|webp)$", re.IGNORECASE)
"""Images named like the authors' frames but in another format: never read, so refused rather than skipped."""
LUMA_WEIGHTS = np.array([0.299, 0.587, 0.114])
"""ITU-R BT.601 R, G, B weights (OpenCV's BGR2GRAY, AC §2.1)."""
JPEG_QUALITY = 95
"""Quality of the JPEGs :func:`write_jpeg_folder` writes."""

Progress = Callable[[int, int], None]
"""``progress(done, total)``, called as work proceeds; library code never prints."""


@dataclass
class Dataset:
    """n visuo-motor samples of a body with N actuators, and the fixed test set.

    ``frames`` (n, 64, 64) uint8 grayscale; ``positions_mm`` (n, N) float64 measured settled joint
    positions, joint units (mm on the gantry, degrees on an arm's hinges); ``grid_mm`` (n, N) float64 the
    commanded grid points or poses, likewise; ``test_indices`` (test_size,) int64 into the n samples;
    ``manifest`` describes where the data came from. ``look_mm`` (n, 2) float64, where the camera looked, mm,
    and ``heading_deg`` (n,) float64, its heading: when not given (files and folders from before the bodies,
    all of the gantry or the authors' rig), the carriage position and 0, which is what they were.
    """

    frames: np.ndarray
    positions_mm: np.ndarray
    grid_mm: np.ndarray
    test_indices: np.ndarray
    manifest: dict[str, Any] = field(default_factory=dict)
    look_mm: np.ndarray | None = None
    heading_deg: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.look_mm is None:
            self.look_mm = self.positions_mm[:, :2].copy() if self.positions_mm.shape[1:] == (2,) else None
        if self.heading_deg is None and self.look_mm is not None:
            self.heading_deg = np.zeros(len(self.positions_mm))

    def __len__(self) -> int:
        return len(self.frames)

    def train_indices(self) -> np.ndarray:
        """Indices of the samples not in the test set, (N − distinct test,) int64, ascending."""
        return np.setdiff1d(np.arange(len(self.frames), dtype=np.int64), self.test_indices)

    def places_mm(self) -> np.ndarray:
        """Where each sample is shown on the desk, (n, 2) mm: the grid point of a scan (the gantry's, or the
        authors' file names), where the camera looked for a motor sample (module doc)."""
        return self.look_mm if self.manifest.get("source") == "motor-sample" else self.grid_mm

    @property
    def motor_size(self) -> int:
        """N, the body's actuators."""
        return int(self.positions_mm.shape[1])

    def positions(self, motor_range_mm: float) -> np.ndarray:
        """Measured positions normalised onto the command ranges, (n, N) float64 (not clamped): a slide joint's
        mm / ``motor_range_mm`` (AC §2.2; the gantry's), a hinge's (q − low) / (high − low) with the command
        range the scan recorded (``manifest["body"]``), as :meth:`pemj.world.sim.Body.normalise` does."""
        body = self.manifest.get("body") or {}
        units = body.get("units") or ["mm"] * self.motor_size
        if all(unit == "mm" for unit in units):
            return self.positions_mm / motor_range_mm
        ranges = np.array([(0.0, motor_range_mm) if unit == "mm" else span
                           for unit, span in zip(units, body["command_range"])], dtype=np.float64)
        return (self.positions_mm - ranges[:, 0]) / (ranges[:, 1] - ranges[:, 0])


def grid_axis(dataset_config: DatasetConfig) -> np.ndarray:
    """Grid coordinates of one axis, mm: 0, step, …, max (158 values by default)."""
    count = int(round(dataset_config.grid_max_mm / dataset_config.grid_step_mm)) + 1
    axis = np.arange(count) * dataset_config.grid_step_mm
    if abs(axis[-1] - dataset_config.grid_max_mm) > 1e-9:
        raise PemjError(f"dataset.grid_max_mm ({dataset_config.grid_max_mm}) must be a multiple of "
                        f"dataset.grid_step_mm ({dataset_config.grid_step_mm})")
    return axis


def scan_test_points_mm(dataset_config: DatasetConfig) -> np.ndarray:
    """The grid points of a raster scan's test set, (test_size, 2) mm, from the settings alone (the scan's frame
    ``ix · n + iy`` is the point (axis[ix], axis[iy]), :func:`scan`): what the paper's test set asks the models
    about, whether or not the commands can reach it."""
    axis = grid_axis(dataset_config)
    test = draw_test_indices(len(axis) ** 2, dataset_config)
    return np.stack([axis[test // len(axis)], axis[test % len(axis)]], axis=1)


def draw_test_indices(n: int, dataset_config: DatasetConfig) -> np.ndarray:
    """The fixed test set: ``test_size`` indices in [0, n), (test_size,) int64 (see module doc)."""
    size = dataset_config.test_size
    if dataset_config.test_draw == "authors":  # their load_data: np.random.seed(seed); np.random.choice(range(n), size)
        return np.random.RandomState(dataset_config.test_seed).choice(n, size).astype(np.int64)
    if size > n and not dataset_config.test_with_replacement:
        raise PemjError(f"dataset.test_size ({size}) exceeds the {n} samples; lower it or allow replacement")
    rng = Seeds(dataset_config.test_seed).generator("test_set")
    return rng.choice(n, size=size, replace=dataset_config.test_with_replacement).astype(np.int64)


def _versions() -> dict[str, str]:
    """Versions of mujoco, numpy and pemj (read from the metadata: no mujoco import before the GL choice)."""
    from importlib.metadata import PackageNotFoundError, version

    import pemj

    try:
        mujoco_version = version("mujoco")
    except PackageNotFoundError:
        mujoco_version = "unknown"
    return {"mujoco": mujoco_version, "numpy": np.__version__, "pemj": getattr(pemj, "__version__", "unknown")}


def scan(sim_config: SimConfig, dataset_config: DatasetConfig, progress: Progress | None = None,
         fake_camera: bool = False, scene_hash: str | None = None) -> Dataset:
    """The dataset of ``sim_config``'s body: the raster scan of a two-slide body (the gantry), else the motor
    sample; one settled frame per point (module doc).

    ``fake_camera``: frames from :class:`pemj.world.camera.FakeCamera` (no GL; for tests of other modules).
    ``scene_hash``: the hash of the scene's files for the manifest, as the run resolved it
    (:class:`pemj.world.sources.WorldSources`); hashed here only when the scan is made on its own.
    """
    from pemj.world.assets import scene_hash as files_hash
    from pemj.world.assets import scene_path
    from pemj.world.sim import Body

    scene_hash = scene_hash or files_hash(scene_path(sim_config.scene))

    axis = grid_axis(dataset_config)
    n = len(axis)
    start = time.perf_counter()
    with Body(sim_config, render=not fake_camera, fake_camera=fake_camera) as body:
        grid_scan = body.joint_units == ("mm", "mm")
        if grid_scan:
            reach = body.travel
            if axis[-1] > reach[:, 1].min() + 1e-9:
                raise PemjError(f"dataset.grid_max_mm ({axis[-1]}) lies beyond the gantry's travel "
                                f"({reach[:, 1].min()} mm) in {body.scene_file}")
            order = [(ix * n + iy, (axis[ix], axis[iy])) for iy in range(n)
                     for ix in (range(n) if iy % 2 == 0 else range(n - 1, -1, -1))]
            body.reset((axis[0], axis[0]))
        else:
            commands = motor_sample(body.motor_size, n * n, dataset_config.sample_seed)
            order = [(index, body.command_to_joint(command)) for index, command in enumerate(commands)]
        count = len(order)
        frames = np.empty((count, FRAME_SIZE, FRAME_SIZE), np.uint8)
        positions = np.empty((count, body.motor_size))
        grid = np.empty((count, body.motor_size))
        looks = np.empty((count, 2))
        headings = np.empty(count)
        unsettled = 0
        for done, (index, target) in enumerate(order, start=1):
            unsettled += not body.drive(target)
            frames[index] = body.render()
            positions[index] = body.position
            grid[index] = target
            looks[index] = body.look_mm
            headings[index] = body.heading_deg
            if progress is not None and (done % n == 0 or done == count):
                progress(done, count)
        warnings = body.warnings()
        camera = body.camera
        camera_height_mm = _camera_height_mm(body)
        layout = ({"step_mm": dataset_config.grid_step_mm, "max_mm": dataset_config.grid_max_mm,
                   "points_per_axis": n, "order": "index = ix * points_per_axis + iy"} if grid_scan else
                  {"sample": "scrambled Halton over [0, 1]^N (scipy.stats.qmc)", "seed": dataset_config.sample_seed,
                   "points": count, "order": "sample order", "from_grid_points_per_axis": n})
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "source": "scan" if grid_scan else "motor-sample",
            "scene": str(sim_config.scene),
            "scene_hash": scene_hash,
            "body": {"actuators": list(body.motor_names), "units": list(body.joint_units),
                     "command_range": body.command_range.tolist()},
            "camera": {"name": camera.name, "size": camera.size, "fovy_deg": camera.fovy_deg,
                       "height_mm": camera_height_mm},
            "gl_backend": camera.backend,
            "versions": _versions(),
            "grid": layout,
            "test": {"seed": dataset_config.test_seed, "size": dataset_config.test_size,
                     "with_replacement": dataset_config.test_with_replacement,
                     "draw": dataset_config.test_draw},
            "settle": {"position_mm": sim_config.settle_position_mm,
                       "velocity_mm_s": sim_config.settle_velocity_mm_s,
                       **({} if grid_scan else {"position_deg": sim_config.settle_position_deg,
                                                "velocity_deg_s": sim_config.settle_velocity_deg_s}),
                       "unsettled_points": unsettled},
            "mujoco_warnings": warnings,
            "scan_wall_s": round(time.perf_counter() - start, 2),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
    return Dataset(frames=frames, positions_mm=positions, grid_mm=grid,
                   test_indices=draw_test_indices(count, dataset_config), manifest=manifest,
                   look_mm=looks, heading_deg=headings)


def motor_sample(motor_size: int, count: int, seed: int) -> np.ndarray:
    """``count`` commands filling [0, 1]^``motor_size`` evenly, (count, motor_size) float64: a scrambled Halton
    sequence (:class:`scipy.stats.qmc.Halton`) seeded by ``seed``; the same arguments give the same points."""
    from scipy.stats import qmc

    rng = Seeds(seed).generator("motor_sample")
    return qmc.Halton(d=motor_size, scramble=True, seed=rng).random(count)


def _camera_height_mm(body: Any) -> float:
    """Height of the body's camera above the desk plane z = 0, mm."""
    import mujoco

    mujoco.mj_kinematics(body.model, body.data)
    return round(float(body.data.camera("down").xpos[2]) * 1000.0, 3)


def save_dataset(dataset: Dataset, path: str | Path) -> Path:
    """Write ``dataset`` to one compressed ``.npz`` at ``path`` atomically; return the path."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as stream:
        views = {} if dataset.look_mm is None else {"look_mm": dataset.look_mm, "heading_deg": dataset.heading_deg}
        np.savez_compressed(stream, frames=dataset.frames, positions_mm=dataset.positions_mm,
                            grid_mm=dataset.grid_mm, test_indices=dataset.test_indices, **views,
                            manifest=np.array(json.dumps(dataset.manifest, sort_keys=True)))
    return path


def check_dataset_file(path: str | Path, expected_scene_hash: str | None = None) -> dict[str, Any]:
    """The manifest of a :func:`save_dataset` file, read without its frames: a one-line :class:`PemjError`
    if the file is missing, truncated, not a pemj dataset, of another format version or another scene.
    Cheap (the zip's directory and the manifest member), so that a run refuses such a file before its plan."""
    return _read_dataset(Path(path).expanduser(), expected_scene_hash, arrays=False)[0]


def load_dataset(path: str | Path, expected_scene_hash: str | None = None) -> Dataset:
    """Read a file written by :func:`save_dataset`; one-line :class:`PemjError` if it is unusable.

    ``expected_scene_hash``: refuse a file made from another scene (``manifest["scene_hash"]``).
    """
    path = Path(path).expanduser()
    manifest, arrays = _read_dataset(path, expected_scene_hash, arrays=True)
    views = {name: arrays[name].astype(np.float64) for name in VIEW_ARRAYS if name in arrays}
    return Dataset(frames=arrays["frames"], positions_mm=arrays["positions_mm"].astype(np.float64),
                   grid_mm=arrays["grid_mm"].astype(np.float64),
                   test_indices=arrays["test_indices"].astype(np.int64), manifest=manifest, **views)


def _read_dataset(path: Path, expected_scene_hash: str | None, arrays: bool) -> tuple[dict, dict[str, np.ndarray]]:
    """(manifest, arrays) of a dataset file, checked (:func:`load_dataset`); no arrays unless ``arrays``."""
    fix = "regenerate it with `pemj dataset --force`"
    if not path.is_file():
        raise PemjError(f"dataset file {path} does not exist; create it with `pemj dataset --out {path}`")
    try:
        with np.load(path, allow_pickle=False) as archive:
            names = set(archive.files)
            if "manifest" not in names:
                raise PemjError(f"dataset file {path} is not a pemj dataset (no manifest inside)")
            missing = [name for name in ARRAYS if name not in names]
            if missing:
                raise PemjError(f"dataset file {path} is not a pemj dataset (missing {', '.join(missing)})")
            manifest = json.loads(str(archive["manifest"]))
            loaded = {name: archive[name] for name in (*ARRAYS, *VIEW_ARRAYS) if name in names} if arrays else {}
    except PemjError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as error:
        kind = "truncated" if _looks_truncated(path) else "corrupt"
        raise PemjError(f"dataset file {path} is {kind} or unreadable ({type(error).__name__}); {fix}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise PemjError(f"dataset file {path} is not a pemj dataset (its manifest has no format '{FORMAT}')")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise PemjError(f"dataset file {path} has format version {manifest.get('format_version')}, "
                        f"this pemj reads {FORMAT_VERSION}; {fix}")
    if arrays:
        _check_shapes(path, loaded)
    if expected_scene_hash is not None and manifest.get("scene_hash") != expected_scene_hash:
        raise PemjError(f"dataset file {path} was made from another scene (hash {manifest.get('scene_hash')}, "
                        f"this scene {expected_scene_hash}); {fix}")
    return manifest, loaded


def _looks_truncated(path: Path) -> bool:
    """A zip whose end-of-central-directory record is missing was most likely cut short."""
    with path.open("rb") as stream:
        stream.seek(0, os.SEEK_END)
        size = stream.tell()
        stream.seek(max(0, size - 65_557))
        tail = stream.read()
    return b"PK\x05\x06" not in tail


def _check_shapes(path: Path, arrays: dict[str, np.ndarray]) -> None:
    frames, positions, grid, test = (arrays[name] for name in ARRAYS)
    n = len(frames)
    problems = []
    if frames.dtype != np.uint8 or frames.ndim != 3 or frames.shape[1:] != (FRAME_SIZE, FRAME_SIZE):
        problems.append(f"frames are {frames.dtype} {frames.shape}, not uint8 (N, 64, 64)")
    if positions.ndim != 2 or positions.shape[0] != n or positions.shape[1] < 1 or grid.shape != positions.shape:
        problems.append(f"positions {positions.shape} / grid {grid.shape} do not match {n} frames")
    heading = arrays.get("heading_deg", np.zeros(0))
    if "look_mm" in arrays and (arrays["look_mm"].shape != (n, 2) or heading.shape != (n,)):
        problems.append(f"look_mm {arrays['look_mm'].shape} / heading_deg do not match {n} frames")
    if test.ndim != 1 or (test.size and (test.min() < 0 or test.max() >= n)):
        problems.append("test indices are out of range")
    if problems:
        raise PemjError(f"dataset file {path} is corrupt: {'; '.join(problems)}")


def write_jpeg_folder(dataset: Dataset, folder: str | Path) -> Path:
    """Write every frame as ``folder/x{XXX}_y{YYY}.jpeg`` (grid mm, zero-padded to 3 digits)."""
    folder = Path(folder).expanduser()
    folder.mkdir(parents=True, exist_ok=True)
    for frame, (x, y) in zip(dataset.frames, dataset.grid_mm):
        iio.imwrite(folder / f"x{_mm_text(x)}_y{_mm_text(y)}.jpeg", frame, plugin="pillow",
                    extension=".jpeg", quality=JPEG_QUALITY)
    return folder


AUTHORS_PICKLE_NAME = "compressed_dataset.pkl"
"""The file the authors' program reads from its ``directory_romi_dataset`` (AC §2: their ``romi_dataset_pkl``)."""
AUTHORS_POSITION = ("utils", "Position")
"""The class the authors' pickle holds positions as: their ``scripts/utils.py``'s ``Position`` (x, y, z, speed)."""
AUTHORS_Z_MM, AUTHORS_SPEED = -90, 1400
"""The z and speed their ``Position()`` starts with (the gantry's fixed height and speed): written as they are."""


class _AuthorsPosition:
    """The authors' ``utils.Position``, as this module writes and reads it: attributes x, y (mm), z, speed."""

    def __init__(self, x: float = 0.0, y: float = 0.0) -> None:
        self.x, self.y, self.z, self.speed = x, y, AUTHORS_Z_MM, AUTHORS_SPEED


def write_authors_pickle(dataset: Dataset, path: str | Path) -> Path:
    """Write ``dataset`` in the format the authors' program reads (``compressed_dataset.pkl``: a gzip-compressed
    pickle of a list of ``{"image", "position", "command"}``, the image a (64, 64) uint8 grey frame, position and
    command their ``utils.Position`` with x, y in mm): one entry per frame, in the dataset's order, position and
    command both at its grid point (where a frame of the scan belongs, and what their look-up indexes by
    ``int(x / 5)``). Needs none of their code: the positions are pickled under their class's name
    (:data:`AUTHORS_POSITION`), which their ``scripts/`` folder provides when they load it. Atomic."""
    import gzip
    import pickle
    import sys
    import types

    from pemj.common.files import atomic_writer

    module, name = AUTHORS_POSITION
    stand_in = types.ModuleType(module)
    position_class = type(name, (_AuthorsPosition,), {"__module__": module, "__qualname__": name})
    setattr(stand_in, name, position_class)
    entries = []
    for frame, (x, y) in zip(dataset.frames, np.asarray(dataset.grid_mm, dtype=np.float64)):
        where = position_class(float(x), float(y))
        entries.append({"image": np.ascontiguousarray(frame, dtype=np.uint8), "position": where,
                        "command": position_class(float(x), float(y))})
    Path(path).expanduser().parent.mkdir(parents=True, exist_ok=True)
    previous = sys.modules.get(module)
    sys.modules[module] = stand_in  # pickle looks the class up by its module's name while it writes
    try:
        with atomic_writer(Path(path).expanduser()) as stream, gzip.GzipFile(fileobj=stream, mode="wb",
                                                                              mtime=0) as archive:
            pickle.dump(entries, archive, protocol=4)
    finally:
        if previous is None:
            del sys.modules[module]
        else:
            sys.modules[module] = previous
    return Path(path).expanduser()


class _AuthorsUnpickler:
    """Reads the authors' pickle without their code: their ``utils.Position`` becomes :class:`_AuthorsPosition`,
    plain containers and NumPy arrays load as usual, and any other class is refused (a pickle can run code)."""

    ALLOWED = {("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
               ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
               ("numpy._core.multiarray", "scalar"), ("copyreg", "_reconstructor"), ("builtins", "object")}

    @classmethod
    def load(cls, handle: Any) -> Any:
        import importlib
        import pickle

        class Unpickler(pickle.Unpickler):
            def find_class(self, module: str, name: str) -> Any:
                if (module, name) == AUTHORS_POSITION:
                    return _AuthorsPosition
                if (module, name) in cls.ALLOWED:
                    return getattr(importlib.import_module(module), name)
                raise pickle.UnpicklingError(f"{module}.{name} is not part of the authors' dataset format")

        return Unpickler(handle).load()


def read_authors_pickle(path: str | Path, dataset_config: DatasetConfig) -> Dataset:
    """A :class:`Dataset` from a file in the authors' format (:func:`write_authors_pickle`, or theirs): frames
    (converted to grey where they are colour, with their weights), positions from ``position`` (mm), the grid
    from it rounded to ``dataset.grid_step_mm``, and the test set drawn as pemj draws it; refused in one line
    where it is not such a file."""
    import gzip
    import pickle

    path = Path(path).expanduser()
    try:
        with gzip.open(path, "rb") as handle:
            entries = _AuthorsUnpickler.load(handle)
        frames = np.stack([to_gray(np.asarray(entry["image"])) if np.asarray(entry["image"]).ndim == 3
                           else np.asarray(entry["image"], dtype=np.uint8) for entry in entries])
        positions = np.array([[float(entry["position"].x), float(entry["position"].y)] for entry in entries])
    except (OSError, EOFError, pickle.UnpicklingError, KeyError, TypeError, AttributeError, ValueError) as error:
        raise PemjError(f"{path} is not a dataset in the authors' format ({type(error).__name__}: "
                        f"{str(error).splitlines()[0] if str(error) else 'damaged'})") from None
    step = dataset_config.grid_step_mm
    grid = np.round(positions / step) * step
    manifest = {"source": "authors_pickle", "path": str(path), "frames": int(len(frames)),
                "test": {"size": dataset_config.test_size, "seed": dataset_config.test_seed,
                         "with_replacement": dataset_config.test_with_replacement,
                         "draw": dataset_config.test_draw}}
    return Dataset(frames=frames, positions_mm=positions, grid_mm=grid,
                   test_indices=draw_test_indices(len(frames), dataset_config), manifest=manifest)


def _mm_text(value: float) -> str:
    """Grid mm as in the authors' names: an integer, zero-padded to 3 digits; else a decimal."""
    return f"{int(round(value)):03d}" if abs(value - round(value)) < 1e-9 else f"{value:g}"


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 3) or (H, W, 4) uint8 → (H, W) float64 luma (BT.601; alpha ignored)."""
    if image.ndim == 2:
        return image.astype(np.float64)
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return image[:, :, :3].astype(np.float64) @ LUMA_WEIGHTS
    if image.ndim == 3 and image.shape[2] == 1:
        return image[:, :, 0].astype(np.float64)
    raise ValueError(f"not an image: shape {image.shape}")


def resize_bilinear(image: np.ndarray, size: int = FRAME_SIZE) -> np.ndarray:
    """(H, W) float → (size, size) float, bilinear with half-pixel centres, no antialiasing (cv2 INTER_LINEAR)."""

    def weights(source: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        coordinate = np.clip((np.arange(size) + 0.5) * source / size - 0.5, 0.0, source - 1)
        low = np.floor(coordinate).astype(int)
        high = np.minimum(low + 1, source - 1)
        return low, high, coordinate - low

    r0, r1, fr = weights(image.shape[0])
    c0, c1, fc = weights(image.shape[1])
    rows = image[r0] * (1 - fr)[:, None] + image[r1] * fr[:, None]
    return rows[:, c0] * (1 - fc)[None, :] + rows[:, c1] * fc[None, :]


def check_jpeg_folder(folder: str | Path) -> list[tuple[float, float, Path]]:
    """The frames of a folder in the authors' layout, ``(x mm, y mm, path)`` sorted by (x, y), checked from the
    names and the images' headers alone: a one-line :class:`PemjError` for a missing or empty folder, a JPEG
    named otherwise, an image named like a frame in another format (it would be left out), or images of more
    than one size; a warning when they are not square (each is squashed to 64×64, as the authors' code does)."""
    folder = Path(folder).expanduser()
    if not folder.is_dir():
        raise PemjError(f"JPEG folder {folder} does not exist; point dataset.authors_folder at the "
                        "folder of x{XXX}_y{YYY}.jpeg files")
    entries = []
    for path in folder.iterdir():
        match = JPEG_NAME.match(path.name)
        if match:
            entries.append((float(match.group(1)), float(match.group(2)), path))
        elif path.suffix.lower() in (".jpg", ".jpeg"):
            raise PemjError(f"JPEG file {path} is not named x{{XXX}}_y{{YYY}}.jpeg (positions in mm), so its "
                            "position is unknown; rename or remove it")
        elif FRAME_LIKE_NAME.match(path.name):
            raise PemjError(f"{path} is named like a frame of the authors' layout but is not a JPEG, so it would be "
                            "left out; convert it to .jpeg or remove it")
    if not entries:
        raise PemjError(f"JPEG folder {folder} holds no x{{XXX}}_y{{YYY}}.jpeg files")
    entries.sort(key=lambda entry: (entry[0], entry[1]))
    first: tuple[tuple[int, ...], Path] | None = None
    for _, _, path in entries:
        try:
            shape = tuple(iio.improps(path, plugin="pillow").shape[:2])
        except Exception as error:
            raise PemjError(f"JPEG file {path} cannot be read ({type(error).__name__}); "
                            "remove or replace it") from None
        if first is None:
            first = (shape, path)
        elif shape != first[0]:
            (h0, w0), (h, w) = first[0], shape
            raise PemjError(f"JPEG folder {folder} mixes image sizes: {first[1].name} is {w0}x{h0}, {path.name} is "
                            f"{w}x{h}; a dataset's frames are all one size: remove or resize the odd ones")
    (height, width), sample = first
    if height != width:
        warnings.warn(f"the JPEGs of {folder} are {width}x{height}, not square (e.g. {sample.name}): each is squashed "
                      f"to {FRAME_SIZE}x{FRAME_SIZE}, as the authors' code does", stacklevel=2)
    return entries


def read_jpeg_folder(folder: str | Path, dataset_config: DatasetConfig) -> Dataset:
    """Read the authors' layout: every ``x{XXX}_y{YYY}.jpeg`` in ``folder``, sorted by (x, y), checked by
    :func:`check_jpeg_folder` first.

    Each image is converted to gray and resized to 64×64 as the authors did (module doc);
    positions and grid points are the coordinates in the names, mm. The test set is drawn as
    for a scan, from the files found.
    """
    folder = Path(folder).expanduser()
    entries = check_jpeg_folder(folder)
    frames = np.empty((len(entries), FRAME_SIZE, FRAME_SIZE), np.uint8)
    for k, (_, _, path) in enumerate(entries):
        try:
            image = iio.imread(path, plugin="pillow")
        except Exception as error:
            raise PemjError(f"JPEG file {path} cannot be read ({type(error).__name__}); "
                            "remove or replace it") from None
        gray = to_gray(image)
        source_size = [int(gray.shape[1]), int(gray.shape[0])]
        if gray.shape != (FRAME_SIZE, FRAME_SIZE):
            gray = resize_bilinear(gray)
        frames[k] = np.clip(np.rint(gray), 0, 255).astype(np.uint8)
    grid = np.array([(x, y) for x, y, _ in entries], dtype=np.float64)
    manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, "source": "jpeg-folder",
                "folder": str(folder), "scene_hash": None, "versions": _versions(), "source_size": source_size,
                "test": {"seed": dataset_config.test_seed, "size": dataset_config.test_size,
                         "with_replacement": dataset_config.test_with_replacement,
                         "draw": dataset_config.test_draw},
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    return Dataset(frames=frames, positions_mm=grid.copy(), grid_mm=grid,
                   test_indices=draw_test_indices(len(entries), dataset_config), manifest=manifest)


def scan_cache_file(dataset_config: DatasetConfig, scene_hash: str) -> Path:
    """Where :func:`ensure_dataset` keeps the scan of the scene whose files hash to ``scene_hash``, with this grid,
    motor sample and test set (named by :func:`pemj.world.sources.resolve_world`, once per run)."""
    d = dataset_config
    replacement = "a" if d.test_draw == "authors" else "r" if d.test_with_replacement else ""
    sample = f"-sample{d.sample_seed}" if d.sample_seed != DatasetConfig.sample_seed else ""
    name = (f"dataset-{scene_hash}-grid{d.grid_step_mm:g}x{d.grid_max_mm:g}"
            f"-test{d.test_size}s{d.test_seed}{replacement}{sample}.npz")
    return cache_dir() / name


TEST_SET_PREFIX = "testset-"
"""A test-set file is named as the scan it comes from, with this prefix for ``dataset-``."""


def test_set_file_name(scan_file: Path) -> str:
    """The name of the test-set file of the scan cached as ``scan_file`` (``dataset-…npz`` → ``testset-…npz``)."""
    return TEST_SET_PREFIX + scan_file.name.removeprefix("dataset-")


def test_set_only(dataset: Dataset) -> Dataset:
    """The test rows of ``dataset`` as a dataset of their own, in test order (duplicates kept), with
    ``test_indices`` 0…k−1: what a run reads of a scan apart from its CAE, its reference levels and (with fixed
    goals) its training frames. Its manifest records the whole scan's fingerprint, size and test indices
    (``test_set_of``), so that it names the scan's CAE (:func:`pemj.learning.cae.dataset_fingerprint`)."""
    test = np.asarray(dataset.test_indices, dtype=np.int64)
    views = ({} if dataset.look_mm is None else
             {"look_mm": dataset.look_mm[test], "heading_deg": dataset.heading_deg[test]})
    manifest = dict(dataset.manifest, test_set_of={"fingerprint": frames_fingerprint(dataset.frames, test),
                                                   "frames": len(dataset.frames), "test_indices": test.tolist()})
    return Dataset(frames=dataset.frames[test], positions_mm=dataset.positions_mm[test], grid_mm=dataset.grid_mm[test],
                   test_indices=np.arange(len(test), dtype=np.int64), manifest=manifest, **views)


def save_test_set(dataset: Dataset, scan_file: Path) -> Path:
    """Write :func:`test_set_only` of the scan cached as ``scan_file`` beside it (:func:`test_set_file_name`);
    200 frames, 0.3–0.7 MB."""
    return save_dataset(test_set_only(dataset), scan_file.with_name(test_set_file_name(scan_file)))


def refresh_test_set(dataset: Dataset, scan_file: Path) -> None:
    """Write the test-set file of the scan ``dataset`` cached as ``scan_file`` where there is none (a scan cached
    before test-set files) or where it is another scan's (a rescan, ``pemj dataset --force``: its manifest, which
    the test-set file copies, differs at least in ``created``). Reads one manifest; hashes nothing unless it writes."""
    target = scan_file.with_name(test_set_file_name(scan_file))
    if target.is_file():
        recorded = dict(check_dataset_file(target))
        recorded.pop("test_set_of", None)
        if recorded == dataset.manifest:
            return
    save_test_set(dataset, scan_file)


def find_test_set(scan_file: Path, scene_hash: str) -> Dataset | None:
    """The test-set file of the scan ``scan_file`` names, from the cache beside it or shipped with pemj
    (:func:`pemj.world.assets.shipped_data_dir`), checked against ``scene_hash``; None where there is none."""
    from pemj.world.assets import shipped_data_dir

    name = test_set_file_name(scan_file)
    for candidate in (scan_file.with_name(name), shipped_data_dir() / name):
        if candidate.is_file():
            return load_dataset(candidate, expected_scene_hash=scene_hash)
    return None


def ensure_dataset(config: Config, sources: Any, progress: Progress | None = None) -> Dataset:
    """The dataset a run uses: the given file, the authors' photographs, or the cached scan, scanned and written
    first when missing. ``sources``: the run's :class:`pemj.world.sources.WorldSources`, which name the file and
    the scene's hash (a run resolves them once, before its plan; :func:`pemj.world.sources.dataset_of` resolves
    and reads in one call, for a caller outside a run)."""
    if sources.dataset == "file":
        return load_dataset(sources.dataset_path)
    if sources.dataset == "photographs":
        return read_jpeg_folder(sources.dataset_path, config.dataset)
    path, expected = sources.dataset_path, sources.scene_hash
    if path.is_file():
        dataset = load_dataset(path, expected_scene_hash=expected)
        with contextlib.suppress(OSError):  # a read-only shared cache is still read
            refresh_test_set(dataset, path)
        return dataset
    sibling = _same_scan_other_test_set(path)
    if sibling is not None:  # the frames do not depend on the test set: draw it anew, no rescan
        dataset = load_dataset(sibling, expected_scene_hash=expected)
        manifest = dict(dataset.manifest, test={"seed": config.dataset.test_seed, "size": config.dataset.test_size,
                                                "with_replacement": config.dataset.test_with_replacement,
                                                "draw": config.dataset.test_draw},
                        test_set_redrawn_from=sibling.name)
        dataset = dataclasses.replace(dataset, test_indices=draw_test_indices(len(dataset.frames), config.dataset),
                                      manifest=manifest)
    else:
        dataset = scan(config.sim, config.dataset, progress=progress, scene_hash=expected)
    save_dataset(dataset, path)
    save_test_set(dataset, path)
    return dataset


def _same_scan_other_test_set(path: Path) -> Path | None:
    """A cached scan of the same scene, grid and motor sample as the cache file ``path`` names, with another test
    set (the first by name), or None."""
    pattern = re.compile(r"(dataset-[0-9a-f]+-grid[^-]+)-test\d+s\d+[ar]?((?:-sample\d+)?)\.npz")
    wanted = pattern.fullmatch(path.name)
    if wanted is None:
        return None
    for other in sorted(path.parent.glob(f"{wanted.group(1)}-test*.npz")):
        found = pattern.fullmatch(other.name)
        if other != path and found is not None and found.group(2) == wanted.group(2):
            return other
    return None


def contact_sheet(dataset: Dataset, path: str | Path, cells: int = 16, gap: int = 2) -> Path:
    """A PNG of ``cells`` × ``cells`` frames laid out on the desk (:meth:`Dataset.places_mm`: x → right, y → up);
    returns the path.

    Each cell shows the sample nearest to an evenly spaced point of the covered area;
    ``gap`` white pixels separate the frames.
    """
    path = Path(path).expanduser()
    places = dataset.places_mm()
    low, high = places.min(axis=0), places.max(axis=0)
    size = dataset.frames.shape[1]
    sheet = np.full((cells * (size + gap) - gap, cells * (size + gap) - gap), 255, np.uint8)
    targets = np.linspace(0.0, 1.0, cells)
    for column, fx in enumerate(targets):
        for row, fy in enumerate(targets[::-1]):
            point = low + np.array([fx, fy]) * (high - low)
            nearest = int(np.argmin(np.sum((places - point) ** 2, axis=1)))
            top, left = row * (size + gap), column * (size + gap)
            sheet[top:top + size, left:left + size] = dataset.frames[nearest]
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, sheet)
    return path


def save_frame_png(frame: np.ndarray, path: str | Path, scale: int = 8) -> Path:
    """One (H, W) uint8 frame as a PNG, enlarged ``scale`` times by pixel repetition (nearest)."""
    path = Path(path).expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.kron(frame, np.ones((scale, scale), np.uint8)))
    return path
