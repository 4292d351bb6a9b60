"""Outcome test goals: a fixed, seeded set of goal views spread evenly over what a body can see (docs/competence.md).

The paper grades its models on 200 commands drawn from the scan, which is the motor babbler's own
distribution. The field grades exploration in the outcome space (Rolf, Steil & Gienger 2010; Baranes &
Oudeyer 2013): targets spread over the reachable part of the task space. Here the task space is where the
camera looks on the desk, so the goals are built as follows.

1. ``evaluation.candidates`` uniform random commands in [0, 1]^N (seeded) are placed at their settled poses
   (:meth:`pemj.world.sim.Body.views_at`); their look points say which desk cells of ``evaluation.cell_mm`` the body
   can look into. A cell is reachable when at least one candidate looks into it.
2. ``evaluation.goals`` reachable cells are chosen by farthest-point sampling over the cell centres, from a
   seeded first cell, so that the chosen cells cover the reachable region evenly (no clumps, no holes).
3. In each chosen cell one candidate pose is drawn uniformly among those that look into it; its frame is
   rendered at its settled pose (:meth:`pemj.world.sim.Body.render_commands`) and kept with its command, look point
   and heading.

On the gantry every goal is then inside the commanded range by construction (a command is in [0, 1]^N), and
every goal's own command reaches it exactly: an inverse model that returned it would score 0 mm.

The set depends on the body (its scene files' hash), the world and these settings only, not on a run's seed;
:func:`ensure_test_goals` builds it once and caches it beside the dataset in pemj's cache folder.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pemj.common.cache import cache_dir
from pemj.common.config import Config, EvaluationConfig
from pemj.common.errors import PemjError
from pemj.common.files import atomic_write_bytes

FORMAT = "pemj-outcome-goals"
FORMAT_VERSION = 1
CANDIDATE_BATCH = 4096
"""Candidates placed per call of the body's kinematics (bounds the memory of the (k, nq) poses)."""


@dataclass(frozen=True, eq=False)
class TestGoals:
    """The outcome test goals of one body (module doc), n of them.

    ``commands`` (n, N) float64 in [0, 1]: each goal's own command; ``look_mm`` (n, 2) float64: where the camera
    looks at its settled pose, mm; ``heading_deg`` (n,) float64: the camera's heading there; ``frames``
    (n, 64, 64) uint8: the goal views; ``cells`` (n, 2) int64: each goal's desk cell (index = floor(look / cell));
    ``reachable_cells`` (m, 2) int64: every cell some candidate looked into; ``cell_mm``: the cells' side;
    ``baseline_mm``: the mean look-point error of trivial policies over these goals, for the figures
    (``centre``: the command 0.5 for every goal; ``random``: a uniform random command, averaged over the
    candidates); ``manifest``: how it was made.
    """

    commands: np.ndarray
    look_mm: np.ndarray
    heading_deg: np.ndarray
    frames: np.ndarray
    cells: np.ndarray
    reachable_cells: np.ndarray
    cell_mm: float
    baseline_mm: dict[str, float]
    manifest: dict[str, Any]

    def __len__(self) -> int:
        return len(self.commands)


def farthest_point_order(points: np.ndarray, count: int, first: int) -> np.ndarray:
    """Indices of ``count`` of ``points`` (m, 2), each the farthest from those already chosen, from ``first``
    (ties go to the lowest index): an even cover of the points' region. (count,) int64."""
    points = np.asarray(points, dtype=np.float64)
    count = min(count, len(points))
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = first
    distance = np.linalg.norm(points - points[first], axis=1)
    for k in range(1, count):
        chosen[k] = int(np.argmax(distance))
        distance = np.minimum(distance, np.linalg.norm(points - points[chosen[k]], axis=1))
    return chosen


def build_test_goals(world: Any, settings: EvaluationConfig) -> TestGoals:
    """The outcome test goals of ``world`` (a :class:`pemj.world.sim.Body` that renders, or a
    :class:`pemj.world.lookup.LookupWorld`), made as the module doc says; refuses in one line a world that can look
    into fewer cells than it needs."""
    rng = np.random.default_rng(settings.seed)
    motor_size = len(world.motor_names)
    candidates = rng.random((settings.candidates, motor_size))
    looks, headings = [], []
    for start in range(0, len(candidates), CANDIDATE_BATCH):
        look, heading = world.views_at(candidates[start:start + CANDIDATE_BATCH])
        looks.append(look)
        headings.append(heading)
    look_mm, heading_deg = np.concatenate(looks), np.concatenate(headings)
    cell_of = np.floor(look_mm / settings.cell_mm).astype(np.int64)
    reachable, inverse = np.unique(cell_of, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    if len(reachable) < 2:
        raise PemjError(f"the body's camera looks into {len(reachable)} desk cell of {settings.cell_mm:g} mm; "
                        "lower evaluation.cell_mm or check the scene (docs/bodies.md)")
    centres = (reachable + 0.5) * settings.cell_mm
    order = farthest_point_order(centres, settings.goals, int(rng.integers(len(reachable))))
    members = np.argsort(inverse, kind="stable")
    starts = np.searchsorted(inverse[members], np.arange(len(reachable)))
    ends = np.searchsorted(inverse[members], np.arange(len(reachable)), side="right")
    picks = np.array([members[starts[c] + rng.integers(ends[c] - starts[c])] for c in order], dtype=np.int64)
    commands = candidates[picks]
    frames = world.render_commands(commands)
    centre_look = world.views_at(np.full((1, motor_size), 0.5))[0][0]
    goal_look = look_mm[picks]
    random_error = np.mean([np.linalg.norm(look_mm[rng.integers(len(look_mm), size=len(goal_look))] - goal_look,
                                           axis=1).mean() for _ in range(16)])
    baseline = {"centre": float(np.linalg.norm(goal_look - centre_look, axis=1).mean()),
                "random": float(random_error)}
    manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, "cell_mm": settings.cell_mm,
                "goals_asked": settings.goals, "candidates": settings.candidates, "seed": settings.seed,
                "reachable_cells": int(len(reachable)), "goals": int(len(commands))}
    return TestGoals(commands=commands, look_mm=goal_look, heading_deg=heading_deg[picks], frames=frames,
                     cells=reachable[order], reachable_cells=reachable, cell_mm=float(settings.cell_mm),
                     baseline_mm=baseline, manifest=manifest)


def cache_path(config: Config, world_key: str) -> Path:
    """Where :func:`ensure_test_goals` keeps the goals of ``world_key`` (the scene's hash, or for the look-up
    world the dataset's fingerprint) and these settings."""
    e = config.evaluation
    settings = f"c{e.cell_mm:g}-n{e.goals}-k{e.candidates}-s{e.seed}"
    digest = hashlib.sha256(f"{config.sim.world}/{world_key}/{settings}".encode()).hexdigest()[:12]
    return cache_dir() / f"outcome-goals-{config.sim.world}-{digest}-{settings}.npz"


def save_test_goals(goals: TestGoals, path: str | Path) -> Path:
    """Write ``goals`` as one .npz (atomic)."""
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, commands=goals.commands, look_mm=goals.look_mm, heading_deg=goals.heading_deg,
                        frames=goals.frames, cells=goals.cells, reachable_cells=goals.reachable_cells,
                        meta=np.array(json.dumps({"cell_mm": goals.cell_mm, "baseline_mm": goals.baseline_mm,
                                                  "manifest": goals.manifest})))
    atomic_write_bytes(Path(path), buffer.getvalue())
    return Path(path)


def load_test_goals(path: str | Path) -> TestGoals:
    """Read a file of :func:`save_test_goals`; a damaged one is refused in one line."""
    path = Path(path)
    try:
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            goals = TestGoals(commands=data["commands"], look_mm=data["look_mm"], heading_deg=data["heading_deg"],
                              frames=data["frames"], cells=data["cells"], reachable_cells=data["reachable_cells"],
                              cell_mm=float(meta["cell_mm"]), baseline_mm=dict(meta["baseline_mm"]),
                              manifest=dict(meta["manifest"]))
    except (OSError, KeyError, ValueError, EOFError) as error:
        raise PemjError(f"{path} is damaged ({type(error).__name__}); delete it and pemj makes it again") from None
    if goals.manifest.get("format") != FORMAT:
        raise PemjError(f"{path} is not a file of outcome test goals; delete it and pemj makes it again")
    return goals


def ensure_test_goals(config: Config, open_world: Callable[[], Any], world_key: str) -> tuple[TestGoals, Path]:
    """The cached goals of this world and these settings and their file (:func:`cache_path`), built
    (:func:`build_test_goals`) on the world ``open_world()`` gives (a context manager: a body with its camera is
    opened only when the goals are not cached) and cached first when missing."""
    path = cache_path(config, world_key)
    if path.is_file():
        return load_test_goals(path), path
    with open_world() as world:
        goals = build_test_goals(world, config.evaluation)
    save_test_goals(goals, path)
    return goals, path
