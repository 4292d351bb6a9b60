"""What a run reads and never changes: resolved and checked once, then built (or taken from the cache) before the
run is assembled.

:func:`resolve` is the fast part, before a run's plan is printed: where each input comes from (the world, the
scene file and its hash, the dataset, the CAE file), with every check that needs no frames, into a
:class:`ResolvedRun` that is handed down. :func:`prepare` is the slow, cached part of starting a run: the dataset
(a scan of the scene), the frozen CAE encoder, and the reference levels that the run's MSE figures are read
against. An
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
from pemj.world.sources import WorldSources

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
    initial_goals: Any = None
    """With fixed goals, the goal SOM's weights at iteration 0 ((grid², code_size) float64, a run's ``goals.npz``
    first row) to start from instead of pretraining on the scan's training frames: how a run is rerun from its
    scan's test-set file alone (:func:`prepare_from_test_set`); None: pretrain."""


def world_key(dataset: Any, encoder: Any) -> str:
    """16 hex digits naming a (dataset, encoder) pair: the dataset's fingerprint and the weights' bytes."""
    import torch

    from pemj.learning.cae import dataset_fingerprint

    digest = hashlib.sha256(dataset_fingerprint(dataset).encode())
    for tensor in encoder.model.state_dict().values():
        digest.update(tensor.detach().to(torch.float32).contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


@dataclass(frozen=True)
class ResolvedRun:
    """A run's inputs, resolved once from its config before its plan is printed, and handed down.

    ``config``: the run's :class:`~pemj.common.config.Config`. ``world``:
    :class:`pemj.world.sources.WorldSources` (the world, the scene file and its hash, the dataset: a file, the
    photographs or the scan and its cache file). ``cae_weights``: the CAE file ``cae.weights`` names (a path,
    or a shipped CAE's file name: :func:`pemj.learning.cae.weights_file`), absolute (checked: it loads, with this
    architecture and code size), or None: the run takes the CAE
    cached, shipped or trained for its dataset (:func:`pemj.learning.cae.ensure_cae`), whose name holds the
    dataset's fingerprint and so is known once the frames are read. The reference levels and the outcome test
    goals are likewise cached by what they are computed from (the dataset and the CAE), so :func:`prepare`
    finds them from the dataset and encoder it builds.
    """

    config: Config
    world: WorldSources
    cae_weights: Path | None


def check_requirements(config: Config) -> None:
    """Fail at once, before any work or file, where this machine or this version cannot run ``config``:
    ``cae.device`` is cuda and torch sees no GPU, ``run.tensorboard`` is on and the tensorboard package is missing,
    or the config (an archived run's) asks for the torch-ops update path, which this version no longer has."""
    from pemj.common.config import REMOVED_PATH_MESSAGE
    from pemj.learning.cae import resolve_device

    if config.models.gradients == "hand" and not config.models.compiled_epoch:
        raise PemjError(REMOVED_PATH_MESSAGE)
    resolve_device(config.cae.device)
    if config.run.tensorboard:
        from pemj.experiment.tensorboard import require_tensorboard

        require_tensorboard()


def check_recorded_update_path(info: dict[str, Any]) -> None:
    """Refuse, in one line, to go on with a recorded run (run.json ``info``) whose update arithmetic this version no
    longer has: the C Adadelta kernel (``update_path.kind`` ``c-kernel``), which any config could have used before
    tag ``last-torch-ops-path``. The torch-ops path without it is refused from the config (:func:`check_requirements`);
    an autograd run without it (``torch``) is the autograd path of today."""
    from pemj.common.config import REMOVED_KERNEL_MESSAGE

    if (info.get("update_path") or {}).get("kind") == "c-kernel":
        raise PemjError(REMOVED_KERNEL_MESSAGE)


def resolve(config: Config) -> ResolvedRun:
    """The :class:`ResolvedRun` of ``config``, with every check of its inputs that needs no frames, in one line
    each, before any work or file: what this machine can run (:func:`check_requirements`), the frames fit the
    world (photographs only in the look-up world, which shows them), the world and its data
    (:func:`pemj.world.sources.resolve_world`), the given CAE weights (they exist and parse, with this
    architecture, code size and, for a scan, this scene), and the cached CAEs of this scene and these settings
    (one of them is the run's)."""
    from pemj.learning.cae import load_cae, weights_file
    from pemj.world.sources import resolve_world

    check_requirements(config)
    if config.dataset.authors_folder and config.sim.world != "lookup":  # a run's world must show its frames
        raise PemjError(f"dataset.authors_folder ({config.dataset.authors_folder}) holds photographs, which the "
                        f"{config.sim.world} world cannot render; add --set sim.world=lookup to run the authors' "
                        "look-up world on them, or clear dataset.authors_folder to run on the scan")
    world = resolve_world(config)
    c = config.cae
    weights = None
    if c.weights:
        weights = weights_file(c.weights)
        expected: dict[str, Any] = {"architecture": c.architecture, "code_size": c.code_size}
        if world.scanned:  # the scan's scene is known now; a given dataset's is checked once it is read
            expected["scene_hash"] = world.scene_hash
        load_cae(weights, expected)
    elif world.scanned:
        from pemj.common.cache import cache_dir

        pattern = f"cae-{c.architecture}-e{c.epochs}-s{c.seed}-{world.scene_hash}-*.pt"
        for cached_cae in sorted((cache_dir() / "cae").glob(pattern)):  # the candidates the run may take
            load_cae(cached_cae)
    return ResolvedRun(config, world, weights)


def prepare(resolved: ResolvedRun, preparation: Preparation | None = None) -> RunInputs:
    """The dataset, encoder and reference levels of a resolved run's world (:func:`resolve`), from the cache where
    it has them.

    Scans the scene when its dataset is not cached (needs GL), pretrains the CAE when no cached or
    shipped weights match, and trains the offline reference F for ``run.reference_updates`` updates
    when its levels are not cached; ``preparation(stage)`` gives each such stage a progress callback.
    """
    from pemj.learning.cae import ensure_cae
    from pemj.world.dataset import ensure_dataset
    from pemj.experiment.diagnose import World, cached_run_references, references_path

    config = resolved.config
    stage = preparation or (lambda name: None)
    seconds: dict[str, float] = {}
    began = time.perf_counter()
    dataset = ensure_dataset(config, resolved.world, stage("dataset"))
    seconds["dataset"] = time.perf_counter() - began
    encoder = ensure_cae(config, dataset, stage("cae"), weights=resolved.cae_weights)
    key = world_key(dataset, encoder)
    seconds["cae"] = time.perf_counter() - began - seconds["dataset"]
    settings = (config.models, config.memory.capacity, config.run.reference_updates)

    def world() -> World:
        return World.of(dataset, encoder.encode, config.sim.motor_range_mm)

    stage("references")
    reference = cached_run_references(world, *settings, key)
    seconds["references"] = time.perf_counter() - began - seconds["dataset"] - seconds["cae"]
    candidates = ((resolved.world.dataset_path,) if resolved.world.scanned else ()) + (
        Path(encoder.metadata["cae_file"]), references_path(*settings, key))  # ensure_cae names the file it took
    goals = None
    if config.evaluation.competence:
        stage("test_goals")
        began_goals = time.perf_counter()
        goals, goals_file = prepare_test_goals(resolved, dataset)
        candidates += (goals_file,)
        seconds["test_goals"] = time.perf_counter() - began_goals
    return RunInputs(dataset, encoder, reference, tuple(path for path in candidates if path.is_file()),
                     {name: round(value, 3) for name, value in seconds.items()}, goals)


def prepare_from_test_set(resolved: ResolvedRun, test_set: Any, reference: dict[str, Any], initial_goals: Any,
                          preparation: Preparation | None = None) -> RunInputs:
    """The inputs of a rerun of a recorded run of the gantry world, from its scan's test-set file
    (:func:`pemj.world.dataset.find_test_set`) instead of the whole scan: the test frames, the CAE the scan names
    (cached or shipped; never trained here), the run's recorded ``reference`` levels (run.json; no offline F) and,
    with fixed goals, its recorded ``initial_goals``. What the run computes from them is what it computes from the
    scan: the test codes, the goals, the outcome test goals (built from the body). For :func:`pemj.experiment.verify
    .verify_run`, which checks the rerun's metrics against the recorded ones."""
    from pemj.learning.cae import ensure_cae

    config = resolved.config
    if config.sim.world != "gantry":
        raise PemjError("a test-set file stands in for the scan only in the gantry world (the look-up world shows the "
                        "scan's frames themselves)")
    if config.goals.fixed and initial_goals is None:
        raise PemjError("a fixed-goal run rerun from a test-set file needs its recorded goals (goals.npz)")
    from pemj.world.gl import ensure_backend

    ensure_backend()  # the outcome test goals and the run render (MUJOCO_GL chosen before mujoco loads)
    stage = preparation or (lambda name: None)
    began = time.perf_counter()
    encoder = ensure_cae(config, test_set, stage("cae"), weights=resolved.cae_weights)
    seconds = {"dataset": 0.0, "cae": round(time.perf_counter() - began, 3), "references": 0.0}
    goals, files = None, (Path(encoder.metadata["cae_file"]),)
    if config.evaluation.competence:
        stage("test_goals")
        began = time.perf_counter()
        goals, goals_file = prepare_test_goals(resolved, test_set)
        files += (goals_file,)
        seconds["test_goals"] = round(time.perf_counter() - began, 3)
    return RunInputs(test_set, encoder, dict(reference), tuple(path for path in files if path.is_file()), seconds,
                     goals, initial_goals)


def prepare_test_goals(resolved: ResolvedRun, dataset: Any) -> tuple[Any, Path]:
    """The outcome test goals of a resolved run's world (:mod:`pemj.world.outcome_goals`) and their cache file: in
    the gantry world, the body's (keyed by its scene files' hash; built on a body of its own, which needs GL); in
    the look-up world, those of a :class:`~pemj.world.lookup.LookupWorld` over ``dataset`` (keyed by its
    fingerprint)."""
    from pemj.world import outcome_goals

    config = resolved.config
    if config.sim.world == "lookup":
        from pemj.learning.cae import dataset_fingerprint
        from pemj.world.lookup import LookupWorld

        return outcome_goals.ensure_test_goals(
            config, lambda: LookupWorld(config.sim, dataset, config.dataset.grid_step_mm), dataset_fingerprint(dataset))
    from pemj.world.sim import Body

    return outcome_goals.ensure_test_goals(config, lambda: Body(config.sim, render=True), resolved.world.scene_hash)
