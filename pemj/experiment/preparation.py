"""What a run reads and never changes, built (or taken from the cache) before the run is assembled.

:func:`prepare` is the slow, cached part of starting a run: the dataset (a scan of the scene), the
frozen CAE encoder, and the reference levels that the run's MSE figures are read against. An
:class:`~pemj.experiment.loop.Experiment` is then assembled from these inputs and a gantry, and does no hidden
work of its own, so that tests can hand it a small dataset and a gantry with a fake camera.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pemj.common.config import Config
from pemj.common.errors import PemjError

Preparation = Callable[[str], Callable[[int, int], None] | None]
"""``preparation(stage)`` → a ``progress(done, total)`` callback for building the dataset or the
CAE when they are not cached yet (stages ``dataset``, ``cae``), or None."""


@dataclass(frozen=True)
class RunInputs:
    """The inputs of a run: read-only for the run.

    ``dataset``: :class:`pemj.world.dataset.Dataset` (frames (N, 64, 64) uint8, positions in mm, test indices);
    ``encoder``: :class:`pemj.learning.cae.FrozenEncoder` (frames → codes (N, code_size) float32);
    ``reference``: :func:`pemj.experiment.diagnose.run_references` of this world (MSE units of the run);
    ``files``: the cache files these came from (dataset, CAE, references, outcome test goals), those that exist,
    for shipping to workers on other machines; ``stage_seconds``: wall seconds :func:`prepare` spent on each
    stage (``dataset``: loading or scanning, ``cae``: finding, loading or training, ``references``: loading or
    computing, ``test_goals``: loading or building), empty for inputs given from outside.
    """

    dataset: Any
    encoder: Any
    reference: dict[str, Any]
    files: tuple[Path, ...] = ()
    stage_seconds: dict[str, float] = field(default_factory=dict)
    test_goals: Any = None
    """:class:`pemj.world.outcome_goals.TestGoals` of the world, with ``evaluation.competence`` (None: the experiment
    builds them from the world it is given, uncached)."""


def world_key(dataset: Any, encoder: Any) -> str:
    """16 hex digits naming a (dataset, encoder) pair: the dataset's fingerprint and the weights' bytes."""
    import torch

    from pemj.learning.cae import dataset_fingerprint

    digest = hashlib.sha256(dataset_fingerprint(dataset).encode())
    for tensor in encoder.model.state_dict().values():
        digest.update(tensor.detach().to(torch.float32).contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def check_inputs(config: Config) -> None:
    """Fail in one line, before a run's plan and before any work, on each input that can be checked without
    building anything: the scene file and its body (for the gantry world or a scan), the test set against the
    scan's size, a given dataset file and CAE weights file (they exist and parse), the cached scan when there is
    one, and the cached CAEs of this scene and these settings (one of them is the run's)."""
    from pemj.world import dataset as ds
    from pemj.world.assets import scene_path

    d, c = config.dataset, config.cae
    scanning = not d.path and not d.authors_folder
    if config.sim.world == "gantry" or scanning:
        scene = scene_path(config.sim.scene)
        if not scene.is_file():
            raise PemjError(f"scene file {scene} does not exist; set sim.scene to a file in mjcf/ (the default is "
                            f"scene_v3.xml) or to a path")
        from pemj.world.sim import Body

        with Body(config.sim, render=False):  # a body that breaks the convention is refused here (docs/bodies.md)
            pass
    if scanning:
        points = len(ds.grid_axis(d)) ** 2
        if d.test_size >= points:
            raise PemjError(f"dataset.test_size {d.test_size:,} must be smaller than the scan's {points:,} frames "
                            f"(a {d.grid_step_mm:g} mm grid up to {d.grid_max_mm:g} mm)")
        cached = ds.cache_path(config)
        if cached.is_file():
            ds.check_dataset_file(cached, ds.scene_hash(config.sim))
    from pemj.learning.cae import load_cae

    if d.path:
        ds.check_dataset_file(d.path)
    elif d.authors_folder:
        import warnings

        with warnings.catch_warnings():  # the read says it again, once, when the frames are loaded
            warnings.simplefilter("ignore")
            ds.check_jpeg_folder(d.authors_folder)
    if c.weights:
        expected: dict[str, Any] = {"architecture": c.architecture, "code_size": c.code_size}
        if scanning:  # the scan's scene is known now; a given dataset's is checked once it is read
            expected["scene_hash"] = ds.scene_hash(config.sim)
        load_cae(c.weights, expected)
    elif scanning:
        from pemj.common.cache import cache_dir

        pattern = f"cae-{c.architecture}-e{c.epochs}-s{c.seed}-{ds.scene_hash(config.sim)}-*.pt"
        for cached_cae in sorted((cache_dir() / "cae").glob(pattern)):  # the candidates the run may take
            load_cae(cached_cae)


def prepare(config: Config, preparation: Preparation | None = None) -> RunInputs:
    """The dataset, encoder and reference levels of ``config``'s world, from the cache where it has them.

    Scans the scene when its dataset is not cached (needs GL), pretrains the CAE when no cached or
    shipped weights match, and trains the offline reference F for ``run.reference_updates`` updates
    when its levels are not cached; ``preparation(stage)`` gives each such stage a progress callback.
    """
    from pemj.learning.cae import cae_cache_path, ensure_cae
    from pemj.world.dataset import cache_path, ensure_dataset
    from pemj.experiment.diagnose import World, cached_run_references, references_path

    stage = preparation or (lambda name: None)
    seconds: dict[str, float] = {}
    began = time.perf_counter()
    dataset = ensure_dataset(config, stage("dataset"))
    seconds["dataset"] = time.perf_counter() - began
    encoder = ensure_cae(config, dataset, stage("cae"))
    key = world_key(dataset, encoder)
    seconds["cae"] = time.perf_counter() - began - seconds["dataset"]
    settings = (config.models, config.memory.capacity, config.run.reference_updates)

    def world() -> World:
        return World.of(dataset, encoder.encode, config.sim.motor_range_mm)

    stage("references")
    reference = cached_run_references(world, *settings, key)
    seconds["references"] = time.perf_counter() - began - seconds["dataset"] - seconds["cae"]
    scanned = not (config.dataset.path or config.dataset.authors_folder)
    candidates = ((cache_path(config),) if scanned else ()) + (
        Path(encoder.metadata.get("cae_file") or cae_cache_path(config, dataset)), references_path(*settings, key))
    goals = None
    if config.evaluation.competence:
        stage("test_goals")
        began_goals = time.perf_counter()
        goals, goals_file = prepare_test_goals(config, dataset)
        candidates += (goals_file,)
        seconds["test_goals"] = time.perf_counter() - began_goals
    return RunInputs(dataset, encoder, reference, tuple(path for path in candidates if path.is_file()),
                     {name: round(value, 3) for name, value in seconds.items()}, goals)


def prepare_test_goals(config: Config, dataset: Any) -> tuple[Any, Path]:
    """The outcome test goals of ``config``'s world (:mod:`pemj.world.outcome_goals`) and their cache file: in the
    gantry world, the body's (keyed by its scene files' hash; built on a body of its own, which needs GL); in
    the look-up world, those of a :class:`~pemj.world.lookup.LookupWorld` over ``dataset`` (keyed by its
    fingerprint)."""
    from pemj.world import outcome_goals
    if config.sim.world == "lookup":
        from pemj.learning.cae import dataset_fingerprint
        from pemj.world.lookup import LookupWorld

        return outcome_goals.ensure_test_goals(
            config, lambda: LookupWorld(config.sim, dataset, config.dataset.grid_step_mm), dataset_fingerprint(dataset))
    from pemj.world.dataset import scene_hash
    from pemj.world.sim import Body

    return outcome_goals.ensure_test_goals(config, lambda: Body(config.sim, render=True), scene_hash(config.sim))
