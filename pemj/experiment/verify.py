"""``pemj verify``: rerun the first iterations of a run with its own settings and compare the metrics row by row.

A run folder (committed, finished, or still going) holds its resolved ``config.yaml``; :func:`verify_run`
reruns its first ``iterations`` iterations from that config into a temporary folder, which it removes
afterwards, and compares metrics.csv (or metrics.csv.gz) as text, cell by cell: each cell holds the
shortest repr that round-trips its float, so equal text is equal bits. A difference is reported as
the first differing row and column with both values, and the largest relative difference over every
numeric cell compared. Runs made on other library versions, or on other numerics (:mod:`pemj.common.numerics`),
are expected to differ; :func:`version_differences` and the two runs' ``numerics`` records say where.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from pemj.common import numerics
from pemj.common.errors import PemjError

DEFAULT_ITERATIONS = 200
"""Iterations :func:`verify_run` reruns unless told (a few minutes on a laptop CPU)."""


@dataclass
class Verification:
    """The outcome of :func:`verify_run`.

    ``rows``: metrics rows compared; ``identical``: every one equal as text. When not, ``first`` is
    ``(row, column, run's value, rerun's value)`` of the first differing cell (row = its iteration) and
    ``largest_relative`` the largest |a − b| / max(|a|, |b|) over every numeric cell compared.
    ``recorded`` and ``rerun``: the two runs' run.json (``numerics``, ``versions``…)."""

    folder: Path
    rows: int
    identical: bool
    first: tuple[int, str, str, str] | None
    largest_relative: float
    recorded: dict[str, Any]
    rerun: dict[str, Any]
    competence_rows: int = 0
    """competence.csv rows compared (0: the run has none, made before the evaluation or with it off)."""
    competence_first: tuple[int, str, str, str] | None = None
    """The first differing competence cell: (iteration, column, run's value, rerun's value)."""
    test_set_file: str | None = None
    """The name of the scan's test-set file the rerun read instead of the whole scan (a gantry-world run whose
    scan is not cached here: :func:`inputs_from_test_set`); None: the rerun read the scan."""


def _metrics_text(folder: Path) -> tuple[list[str], list[list[str]]]:
    """(header, complete rows) of a run folder's metrics.csv or metrics.csv.gz, as text cells."""
    from pemj.experiment.runlog import RunLog

    log = RunLog(folder)
    if not log.metrics_path().is_file():
        raise PemjError(f"{folder} holds no metrics.csv or metrics.csv.gz; there is nothing to verify")
    path, rows = log.metrics_rows()
    if not rows:
        raise PemjError(f"{path} is empty; it is damaged")
    header, body = rows[0], rows[1:]
    return header, [row for row in body if len(row) == len(header)]


def _relative(a: str, b: str) -> float:
    """|a − b| / max(|a|, |b|) of two cells (0 for equal text; inf where only one is a number or empty)."""
    if a == b:
        return 0.0
    try:
        x, y = float(a), float(b)
    except ValueError:
        return math.inf
    if math.isnan(x) or math.isnan(y):
        return math.inf
    scale = max(abs(x), abs(y))
    return abs(x - y) / scale if scale else 0.0


def compare_metrics(recorded: Path, rerun: Path, rows: int) -> tuple[bool, tuple[int, str, str, str] | None, float]:
    """Compare the first ``rows`` metrics rows of two run folders: (identical, first difference, largest
    relative difference); see :class:`Verification`."""
    header, ours = _metrics_text(recorded)
    other_header, theirs = _metrics_text(rerun)
    if other_header[:len(header)] != header:
        raise PemjError(f"the rerun's metrics columns differ from {recorded}'s; it was written by another pemj version")
    # A run recorded before columns were added (they come last: the view columns of the bodies) is compared on
    # its own columns; zip stops at the recorded row's end.
    first, largest = None, 0.0
    for index in range(rows):
        for column, a, b in zip(header, ours[index], theirs[index]):
            if a != b:
                first = first or (index, column, a, b)
                largest = max(largest, _relative(a, b))
    return first is None, first, largest


def compare_competence(recorded: Path, rerun: Path, iterations: int) -> tuple[int, tuple[int, str, str, str] | None]:
    """Compare the competence rows of the run in ``recorded`` made within its first ``iterations`` iterations with
    the rerun's (:mod:`pemj.experiment.competence`), as text: (rows compared, first difference or None). A rerun cut at
    a
    point off the iteration schedule has one more row (its final evaluation), which the run cannot have."""
    from pemj.experiment.competence import COLUMNS, read_competence_rows

    ours = read_competence_rows(recorded)
    if ours is None:
        return 0, None
    theirs = read_competence_rows(rerun) or [list(COLUMNS)]
    keyed = {tuple(row[:3]): row for row in theirs[1:]}
    compared = 0
    for row in ours[1:]:
        if float(row[0]) > iterations:
            continue
        compared += 1
        other = keyed.get(tuple(row[:3]))
        if other is None:
            return compared, (int(float(row[0])), "schedule", f"{row[1]} {row[2]}", "no such evaluation")
        for column, a, b in zip(COLUMNS, row, other):
            if a != b:
                return compared, (int(float(row[0])), column, a, b)
    return compared, None


def version_differences(recorded: dict[str, Any]) -> list[str]:
    """``"mujoco 4.0.1 -> 4.1.0"`` for each library whose version here differs from the run's record."""
    then = {**(recorded.get("versions") or {}), **((recorded.get("numerics") or {}).get("versions") or {})}
    now = numerics.library_versions()
    return [f"{name} {then[name]} -> {now[name]}" for name in sorted(set(then) & set(now)) if then[name] != now[name]]


def rows_to_verify(folder: str | Path, iterations: int = DEFAULT_ITERATIONS) -> int:
    """How many rows :func:`verify_run` compares: ``iterations``, at most the complete rows ``folder`` holds
    and its run's iterations; refuses a run with nothing to compare."""
    from pemj.common.config import config_from_dict
    from pemj.experiment.runlog import RunLog

    folder = Path(folder)
    if iterations < 1:
        raise PemjError(f"--iterations must be at least 1, not {iterations}")
    config = config_from_dict(RunLog(folder).read_config(), str(folder / "config.yaml"))
    _, rows = _metrics_text(folder)
    if not rows:
        raise PemjError(f"{folder} has no complete metrics row yet; there is nothing to verify")
    return min(int(iterations), len(rows), config.run.iterations)


def rerun_config(folder: str | Path, rows: int) -> Any:
    """The config that reruns the first ``rows`` iterations of the run in ``folder``: its own config.yaml, with
    ``run.iterations`` = ``rows`` and no TensorBoard events."""
    from pemj.common.config import config_from_dict
    from pemj.experiment.runlog import RunLog

    folder = Path(folder)
    config = config_from_dict(RunLog(folder).read_config(), str(folder / "config.yaml"))
    return dataclasses.replace(config, run=dataclasses.replace(config.run, iterations=rows, tensorboard=False))


def inputs_from_test_set(folder: Path, resolved: Any, preparation: Any | None = None) -> Any | None:
    """The rerun's inputs from its scan's test-set file (:func:`pemj.world.dataset.find_test_set`, cached or shipped)
    and the run's own records, where its world is the gantry's, its frames a scan that is not cached here, and the
    file exists: the 200 test frames instead of the 24,964-frame scan (a 1.6 h scan of an arm on a loaded 2-core
    machine), the CAE named by the scan's fingerprint, the reference levels of run.json and, with fixed goals,
    the goals of goals.npz at iteration 0. None: the rerun prepares from the scan as a run does."""
    import numpy as np

    from pemj.experiment.preparation import prepare_from_test_set
    from pemj.experiment.runlog import GOALS_FILE, RunLog
    from pemj.world.dataset import find_test_set

    world = resolved.world
    if world.world != "gantry" or not world.scanned or world.scan_cached:
        return None
    test_set = find_test_set(world.dataset_path, world.scene_hash)
    if test_set is None:
        return None
    from pemj.learning.cae import SHIPPED_DIR, cae_cache_path, dataset_fingerprint

    info = RunLog(folder).read_info()
    cae = info.get("cae") or {}
    if cae.get("cae_source") != "given" and cae.get("dataset_fingerprint") not in (None, dataset_fingerprint(test_set)):
        return None  # another scan's test set (a rescan since): the run's own scan is needed
    if resolved.cae_weights is None:
        named = cae_cache_path(resolved.config, test_set)
        if not (named.is_file() or (SHIPPED_DIR / named.name).is_file()):
            return None  # no CAE to take without the scan: scanning (and training) is the way
    initial_goals = None
    if resolved.config.goals.fixed:
        goals_file = folder / GOALS_FILE
        if not goals_file.is_file():
            return None
        with np.load(goals_file) as recorded_goals:
            if len(recorded_goals["iterations"]) == 0 or recorded_goals["iterations"][0] != 0:
                return None
            initial_goals = recorded_goals["goals"][0].copy()
    reference = info.get("reference") or {}
    return prepare_from_test_set(resolved, test_set, reference, initial_goals, preparation)


def verify_run(folder: str | Path, iterations: int = DEFAULT_ITERATIONS,
               progress: Callable[[int, dict], None] | None = None, preparation: Any | None = None,
               workdir: str | Path | None = None, goal_selector: Any | None = None,
               resolved: Any | None = None) -> Verification:
    """Rerun the first ``iterations`` iterations of the run in ``folder`` (at most as many as it holds rows)
    with its own settings, in a temporary folder under ``workdir`` (default: the system's), and compare the
    metrics row by row. ``progress``, ``preparation`` and ``goal_selector`` are
    :func:`pemj.experiment.loop.start_run`'s:
    a run made with a Python goal selector is verified with the same factory (run.json's ``goal_selector``).
    ``resolved``: :func:`pemj.experiment.preparation.resolve` of :func:`rerun_config` (a caller that checked the
    inputs before saying what it does hands them down); None resolves them here. A gantry-world run whose scan is
    not cached here is rerun from the scan's test-set file where there is one (:func:`inputs_from_test_set`)."""
    from pemj.experiment.loop import goal_selector_name, start_run
    from pemj.experiment.preparation import check_recorded_update_path, resolve
    from pemj.experiment.runlog import RunLog

    folder = Path(folder)
    log = RunLog(folder)
    recorded = log.read_info()
    if recorded.get("goal_selector") != goal_selector_name(goal_selector):
        if recorded.get("goal_selector") is None:
            raise PemjError(f"{folder} was run with the paper's goal selection; verify it without goal_selector")
        raise PemjError(f"{folder} was run with the Python goal selector {recorded['goal_selector']}; verify it "
                        "from Python with pemj.experiment.verify.verify_run(folder, goal_selector=<that factory>)")
    count = rows_to_verify(folder, iterations)
    check_recorded_update_path(recorded)
    resolved = resolved if resolved is not None else resolve(rerun_config(folder, count))
    inputs = inputs_from_test_set(folder, resolved, preparation)
    scratch = Path(tempfile.mkdtemp(prefix="pemj-verify-", dir=workdir))
    try:
        rerun = start_run(resolved.config, scratch / "run", progress, preparation, goal_selector=goal_selector,
                          resolved=resolved, inputs=inputs)
        identical, first, largest = compare_metrics(folder, scratch / "run", count)
        competence_rows, competence_first = compare_competence(folder, scratch / "run", count)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    test_set_file = None
    if inputs is not None:
        from pemj.world.dataset import test_set_file_name

        test_set_file = test_set_file_name(resolved.world.dataset_path)
    return Verification(folder, count, identical and competence_first is None, first, largest, recorded, rerun,
                        competence_rows, competence_first, test_set_file)


def numerics_side_by_side(recorded: dict[str, Any], rerun: dict[str, Any]) -> list[str]:
    """Lines of a two-column table: what each run's ``numerics`` and versions say (run | rerun)."""
    def facts(info: dict[str, Any]) -> dict[str, str]:
        record = info.get("numerics")
        found = {f"version {k}": str(v) for k, v in (info.get("versions") or {}).items() if k != "platform"}
        scene = info.get("scene_hash") or info.get("dataset_scene_hash")  # an edited MJCF is another world
        if scene:
            found["scene files (hash)"] = str(scene)
        if not record:
            found["numerics"] = "not recorded (made before pemj recorded its numerics)"
            cpu = (info.get("update_path") or {}).get("cpu")
            if cpu:
                found["cpu"] = cpu
            return found
        problems = "; ".join(record.get("problems", []))
        found["numerics"] = "portable" if record.get("pinned") else f"not portable: {problems}"
        found["cpu"] = f"{record['cpu'].get('model')} ({', '.join(record['cpu'].get('isa', []))})"
        kernels = record.get("kernels", {})
        for blas in kernels.get("openblas", []):
            found[f"openblas {blas.get('version')}"] = f"{blas.get('family')}, {blas.get('threads')} thread(s)"
        found["numpy simd"] = ", ".join(kernels.get("numpy_simd", [])) or "baseline"
        found["numba target"] = str((kernels.get("numba") or {}).get("cpu"))
        torch_kernels = kernels.get("torch") or {}
        found["torch capability"] = str(torch_kernels.get("capability"))
        found["mkl"] = f"{torch_kernels.get('mkl_path')}, CNR {torch_kernels.get('mkl_cnr')}"
        found.update({f"version {k}": str(v) for k, v in (record.get("versions") or {}).items()})
        return found

    ours, theirs = facts(recorded), facts(rerun)
    keys = list(dict.fromkeys([*ours, *theirs]))
    width = max(len(key) for key in keys)
    left = max(len(ours.get(key, "-")) for key in keys)
    lines = [f"  {'':{width}}  {'the run':{left}}  this machine's rerun"]
    for key in keys:
        a, b = ours.get(key, "-"), theirs.get(key, "-")
        lines.append(f"  {key:{width}}  {a:{left}}  {b}{'' if a == b else '   <- differs'}")
    return lines
