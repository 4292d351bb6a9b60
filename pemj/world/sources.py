"""Where a run's world and its frames come from, resolved once from the config and checked there.

:func:`resolve_world` turns the ``sim`` and ``dataset`` sections into a :class:`WorldSources`: the world, the
scene file and the hash of its files (computed once), and the dataset (a file, the authors' photographs, or the
scan and its cache file). Every check of these inputs that needs no frames happens there, in one line each,
before a run's plan is printed: the scene exists and its body keeps the convention
(docs/bodies.md), the look-up world gets a 2-axis body, the test set fits the scan, a given or cached file is a
pemj dataset of this scene. The modules below take the resolved facts from it and re-derive none of them:
:func:`pemj.world.dataset.ensure_dataset` reads and writes ``dataset_path``, the scan's manifest and the run's
records carry ``scene_hash``.

:func:`pemj.experiment.preparation.resolve` builds on it for a whole run (the CAE, this machine's
requirements); the Gymnasium environment uses it alone. The cache file is named from the cache folder of the
process that resolves, so a grid worker on another machine resolves its run there.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from pemj.common.config import Config
from pemj.common.errors import PemjError

LOOKUP_MOTOR_SIZE = 2
"""The look-up world is the authors' 2-axis rig (:class:`pemj.world.lookup.LookupWorld`)."""


@dataclass(frozen=True)
class WorldSources:
    """A run's world and frames, resolved (module doc).

    ``world``: ``sim.world`` (``gantry`` or ``lookup``). ``scene_file``: the scene ``sim.scene`` names, as an
    absolute path. ``scene_hash``: 16 hex digits over the scene's files (:func:`pemj.world.assets.scene_hash`)
    where the scene matters (the gantry world renders it, or the dataset is its scan); None where it does not (the
    look-up world over given frames). ``dataset``: ``file`` (``dataset.path``), ``photographs``
    (``dataset.authors_folder``) or ``scan``; ``dataset_path``: that file or folder, or the scan's cache file
    (which may not exist yet: :attr:`scan_cached`).
    """

    world: str
    scene_file: Path
    scene_hash: str | None
    dataset: str
    dataset_path: Path

    @property
    def scanned(self) -> bool:
        """True when the frames are the scan of the scene (made now, or cached)."""
        return self.dataset == "scan"

    @property
    def scan_cached(self) -> bool:
        """True when the frames need no scan: given, or the scan's cache file exists."""
        return not self.scanned or self.dataset_path.is_file()


def existing_scene(scene: str) -> Path:
    """The scene file ``sim.scene`` names (:func:`pemj.world.assets.scene_path`), absolute; a one-line
    :class:`~pemj.common.errors.PemjError` when there is none."""
    from pemj.world.assets import scene_path

    path = scene_path(scene)
    if not path.is_file():
        raise PemjError(f"scene file {path} does not exist; set sim.scene to a file in mjcf/ (the default is "
                        f"scene_v3.xml) or to a path")
    return path.resolve()


def resolve_world(config: Config) -> WorldSources:
    """The :class:`WorldSources` of ``config``, every check of them made (module doc); one-line
    :class:`~pemj.common.errors.PemjError` on the first that fails. Opens the scene's body without GL when the
    scene matters (a few ms), never renders."""
    from pemj.world import dataset as ds
    from pemj.world.assets import scene_hash, scene_path

    sim, d = config.sim, config.dataset
    kind = "file" if d.path else "photographs" if d.authors_folder else "scan"
    scene = scene_path(sim.scene)
    hashed = None
    if sim.world == "gantry" or kind == "scan":
        scene = existing_scene(sim.scene)
        from pemj.world.sim import Body

        with Body(sim, render=False) as body:  # a body that breaks the convention is refused here (docs/bodies.md)
            motor_size = body.motor_size
        if sim.world == "lookup" and motor_size != LOOKUP_MOTOR_SIZE:
            raise PemjError(f"the look-up world is the authors' 2-axis rig; the body of {sim.scene} has {motor_size} "
                            "actuators: set sim.world=gantry (the MuJoCo world runs every body)")
        hashed = scene_hash(scene)
    if kind == "scan":
        points = len(ds.grid_axis(d)) ** 2
        if d.test_size >= points:
            raise PemjError(f"dataset.test_size {d.test_size:,} must be smaller than the scan's {points:,} frames "
                            f"(a {d.grid_step_mm:g} mm grid up to {d.grid_max_mm:g} mm)")
        path = ds.scan_cache_file(d, hashed)
        if path.is_file():
            ds.check_dataset_file(path, hashed)
    elif kind == "file":
        path = Path(d.path).expanduser().resolve()
        if ds.check_dataset_file(path).get("test_set_of"):
            raise PemjError(f"dataset.path {path} is a scan's test-set file (its 200 test frames, which pemj verify "
                            "reads); give the scan itself, or clear dataset.path to use the cached scan")
    else:
        path = Path(d.authors_folder).expanduser().resolve()
        with warnings.catch_warnings():  # the read says it again, once, when the frames are loaded
            warnings.simplefilter("ignore")
            ds.check_jpeg_folder(path)
    return WorldSources(sim.world, scene.resolve(), hashed, kind, path)


def dataset_of(config: Config, progress: Callable[[int, int], None] | None = None) -> Any:
    """The dataset of ``config``'s world, resolved and read in one call (:func:`resolve_world`, then
    :func:`pemj.world.dataset.ensure_dataset`): for a command or script outside a run (``pemj diagnose``, ``pemj
    train-cae``), which uses the frames and nothing else of the resolution."""
    from pemj.world.dataset import ensure_dataset

    return ensure_dataset(config, resolve_world(config), progress)
