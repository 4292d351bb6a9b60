"""Learnability diagnostics of a world: can the paper's models learn it at all?

A world is a set of N visuo-motor samples (frames with the positions they were taken at) and
an encoder that turns frames into codes. The three measurements below need nothing else, so they
work on a scan of any scene, on a ``.npz`` dataset or on a folder of the authors' jpegs.

1. **Code distance against displacement.** For pairs of samples a given distance apart on the
   desk (random direction; where the camera looks), the mean Euclidean distance between their codes, beside
   the mean distance of random pairs; on a body whose view turns, pairs of nearly the same heading
   (:data:`HEADING_TOLERANCE_DEG`). The *decorrelation length* is the displacement at which the pair
   distance first reaches :data:`DECORRELATED_FRACTION` of the random-pair distance.
2. **Affine inverse map.** The least-squares affine map code → position (with a bias), fitted on
   every training sample and scored on the test set: R² is the share of the test positions'
   variance it explains (1 − SSE / SST, all axes together); a constant (the training mean) has
   R² ≈ 0. The same map to *where the camera looks* (the point of the desk under the camera's
   centre, mm) and to its heading ((cos, sin)) says what the codes tell of the view on any body
   (:func:`affine_view`); on the gantry the look point is the position, so the two R² agree, and on a
   redundant arm the joints cannot all be read from the view while the look point can.
3. **Offline forward model.** The paper's F, with the run's optimiser (the same
   :class:`~pemj.learning.training.OnlineLearner`, Adadelta, batch 16), trained outside the loop on a
   memory of ``memory_size`` samples drawn uniformly over the commanded range plus 16 fresh
   uniform samples per update (the loop's "recent" window), one epoch per update, and scored on
   the test set every ``eval_every`` updates. Its references: predicting the training mean code
   (*predict-the-mean*) and the untrained F (update 0). I is trained alongside, as in the loop,
   and scored against predicting the mean position.

MSEs are the loop's (AC §8.2): squared error summed over the 32 code dimensions (F) or the N motor
axes (I, normalised units; N = 2 on the gantry), averaged over the test samples.

**Learnable** means both :data:`MAX_FORWARD_RATIO` and :data:`MIN_AFFINE_R2` hold (see
``docs/world.md`` for why these numbers); the R² criterion is the look point's (docs/bodies.md), which on the
gantry is the position's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pemj.common.config import ModelsConfig
from pemj.common.seeding import Seeds

DISPLACEMENTS_MM = (5.0, 10.0, 20.0, 35.0, 50.0, 75.0, 100.0, 150.0, 200.0, 300.0, 400.0)
"""Displacements at which the code distance is measured, mm."""
PAIRS_PER_DISPLACEMENT = 2000
"""Random pairs per displacement (and of the random-pair reference)."""
HEADING_TOLERANCE_DEG = 3.0
"""On a body whose view turns (the arms), a pair counts only if the two headings differ by at most this much: the
profile is then of the codes' distance against the look point's displacement at (nearly) the same heading."""
HEADING_LEVER_MM = 1000.0
"""How a heading difference weighs in the nearest-neighbour search of such pairs: as a chord of a circle of this
radius (1° ≈ 17 mm), so that the nearest sample to a target is one of nearly the same heading."""
DISPLACEMENT_TOLERANCE_MM = 3.0
"""A pair counts for displacement d when its true distance lies within d ± this (the grid is 5 mm)."""
DECORRELATED_FRACTION = 1.0 - np.exp(-1.0)
"""Pair distance, as a fraction of the random-pair distance, at which codes count as decorrelated."""
MAX_FORWARD_RATIO = 0.5
"""Learnable: offline F's final test MSE is at most this fraction of predict-the-mean's."""
MIN_AFFINE_R2 = 0.7
"""Learnable: an affine code → position map explains at least this share of the position variance."""
RECENT_SAMPLES = 16
"""Fresh samples added to the memory at each offline update (the loop's window, AC §3.6)."""

Progress = Callable[[int, int], None]
"""``progress(done_updates, total_updates)``; library code never prints."""


@dataclass(frozen=True)
class World:
    """What the diagnostics measure: ``codes`` (n, C) float, ``positions`` (n, N) normalised motor
    units (the body's N actuators; mm / motor range on the gantry), the training and test index arrays, the
    motor range in mm, and where the camera looked, ``look_mm`` (n, 2) mm, with its heading ``heading_deg``
    (n,) degrees (None: the gantry's, ``positions`` × motor range and 0)."""

    codes: np.ndarray
    positions: np.ndarray
    train: np.ndarray
    test: np.ndarray
    motor_range_mm: float
    look_mm: np.ndarray | None = None
    heading_deg: np.ndarray | None = None

    @classmethod
    def of(cls, dataset: Any, encode: Callable[[np.ndarray], np.ndarray], motor_range_mm: float) -> "World":
        """A :class:`pemj.world.dataset.Dataset` with every frame encoded by ``encode`` ((n, 64, 64) uint8 → codes)."""
        return cls(codes=np.asarray(encode(dataset.frames), dtype=np.float64),
                   positions=dataset.positions(motor_range_mm), train=dataset.train_indices(),
                   test=np.unique(dataset.test_indices), motor_range_mm=motor_range_mm,
                   look_mm=dataset.look_mm, heading_deg=dataset.heading_deg)

    def views_mm(self) -> np.ndarray:
        """Where the camera looked, (n, 2) mm (the gantry's carriage position when ``look_mm`` is None)."""
        return self.look_mm if self.look_mm is not None else self.positions[:, :2] * self.motor_range_mm


def code_distance_profile(world: World, rng: np.random.Generator,
                          displacements_mm: tuple[float, ...] = DISPLACEMENTS_MM,
                          pairs: int = PAIRS_PER_DISPLACEMENT) -> dict[str, Any]:
    """Mean code distance of sample pairs ``d`` mm apart, for each ``d``, and of random pairs.

    Returns ``{"displacement_mm": [...], "mean": [...], "std": [...], "pairs": [...],
    "random_pairs": float, "decorrelation_mm": float or None}``; a displacement with no pair
    within :data:`DISPLACEMENT_TOLERANCE_MM` (a small world) gets NaN.
    """
    from scipy.spatial import cKDTree

    points_mm = world.views_mm()
    heading = None if world.heading_deg is None else np.asarray(world.heading_deg, dtype=np.float64)
    turning = heading is not None and np.ptp(heading) > 0.0
    if turning:  # search in (x, y, lever·cos h, lever·sin h): the nearest sample has nearly the start's heading
        angle_h = np.radians(heading)
        lever = HEADING_LEVER_MM * np.stack([np.cos(angle_h), np.sin(angle_h)], axis=1)
        tree = cKDTree(np.hstack([points_mm, lever]))
    else:
        tree = cKDTree(points_mm)
    n = len(points_mm)
    means, stds, counts = [], [], []
    for d in displacements_mm:
        start = rng.integers(n, size=pairs)
        angle = rng.uniform(0.0, 2.0 * np.pi, size=pairs)
        target = points_mm[start] + d * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        _, end = tree.query(np.hstack([target, lever[start]]) if turning else target)
        true = np.linalg.norm(points_mm[end] - points_mm[start], axis=1)
        keep = np.abs(true - d) <= DISPLACEMENT_TOLERANCE_MM
        if turning:
            turned = np.abs((heading[end] - heading[start] + 180.0) % 360.0 - 180.0)
            keep &= turned <= HEADING_TOLERANCE_DEG
        distance = np.linalg.norm(world.codes[end[keep]] - world.codes[start[keep]], axis=1)
        counts.append(int(keep.sum()))
        means.append(float(distance.mean()) if keep.any() else float("nan"))
        stds.append(float(distance.std()) if keep.any() else float("nan"))
    a, b = rng.integers(n, size=pairs), rng.integers(n, size=pairs)
    random_pairs = float(np.linalg.norm(world.codes[a] - world.codes[b], axis=1).mean())
    return {"displacement_mm": list(displacements_mm), "mean": means, "std": stds, "pairs": counts,
            "random_pairs": random_pairs,
            "decorrelation_mm": _crossing(displacements_mm, means, DECORRELATED_FRACTION * random_pairs)}


def _crossing(x: tuple[float, ...], y: list[float], level: float) -> float | None:
    """The first x where y reaches ``level``, linearly interpolated; None if it never does."""
    previous = (0.0, 0.0)
    for xi, yi in zip(x, y):
        if np.isfinite(yi) and yi >= level:
            x0, y0 = previous
            return float(x0 + (level - y0) * (xi - x0) / (yi - y0)) if yi > y0 else float(xi)
        if np.isfinite(yi):
            previous = (xi, yi)
    return None


def affine_inverse(world: World) -> dict[str, Any]:
    """Least-squares affine map code → position on the training samples, scored on the test set.

    Returns ``{"r2", "r2_axes", "test_mse", "constant_mse"}`` (and ``r2_x``, ``r2_y`` for N = 2): ``r2_axes`` per
    actuator; MSEs are squared N-D errors in normalised motor units averaged over the test samples (the loop's
    inverse MSE); the constant predicts the training mean position.
    """
    design = np.hstack([world.codes[world.train], np.ones((len(world.train), 1))])
    coefficients, *_ = np.linalg.lstsq(design, world.positions[world.train], rcond=None)
    test_design = np.hstack([world.codes[world.test], np.ones((len(world.test), 1))])
    predicted = test_design @ coefficients
    truth = world.positions[world.test]
    mean = world.positions[world.train].mean(axis=0)
    residual = ((predicted - truth) ** 2).sum(axis=0)
    spread = ((truth - mean) ** 2).sum(axis=0)
    per_axis = [float(1.0 - r / s) for r, s in zip(residual, spread)]
    return {"r2": float(1.0 - residual.sum() / spread.sum()), "r2_axes": per_axis,
            **({"r2_x": per_axis[0], "r2_y": per_axis[1]} if len(per_axis) == 2 else {}),
            "test_mse": float(residual.sum() / len(truth)), "constant_mse": float(spread.sum() / len(truth))}


def affine_view(world: World) -> dict[str, Any]:
    """How well the codes tell where the camera looks and where it points: least-squares affine maps code →
    look point (mm) and code → (cos, sin) of the heading, fitted on the training samples, R² on the test set.

    Returns ``{"r2_look", "r2_look_x", "r2_look_y", "look_rmse_mm", "r2_heading", "heading_spread_deg"}``;
    ``r2_heading`` is None when the heading never varies (the gantry), and ``heading_spread_deg`` is the test
    set's heading range."""
    look = world.views_mm()
    heading = np.zeros(len(look)) if world.heading_deg is None else np.asarray(world.heading_deg, dtype=np.float64)
    design = np.hstack([world.codes, np.ones((len(world.codes), 1))])

    def fit(target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        coefficients, *_ = np.linalg.lstsq(design[world.train], target[world.train], rcond=None)
        predicted, truth = design[world.test] @ coefficients, target[world.test]
        residual = ((predicted - truth) ** 2).sum(axis=0)
        spread = ((truth - target[world.train].mean(axis=0)) ** 2).sum(axis=0)
        return residual, spread

    residual, spread = fit(look)
    turning = np.ptp(heading[world.test]) > 0.0
    angle = np.radians(heading)
    heading_residual, heading_spread = fit(np.stack([np.cos(angle), np.sin(angle)], axis=1))
    return {"r2_look": float(1.0 - residual.sum() / spread.sum()),
            "r2_look_x": float(1.0 - residual[0] / spread[0]), "r2_look_y": float(1.0 - residual[1] / spread[1]),
            "look_rmse_mm": float(np.sqrt(residual.sum() / len(world.test))),
            "r2_heading": float(1.0 - heading_residual.sum() / heading_spread.sum()) if turning else None,
            "heading_spread_deg": float(np.ptp(heading[world.test]))}


def reference_levels(world: World) -> dict[str, float]:
    """Trivial baselines on the test set: predict the training mean code (forward MSE) and the
    training mean position (inverse MSE), in the loop's MSE units."""
    codes, positions = world.codes, world.positions
    mean_code = codes[world.train].mean(axis=0)
    mean_position = positions[world.train].mean(axis=0)
    return {"forward_mean": float(((codes[world.test] - mean_code) ** 2).sum(axis=1).mean()),
            "inverse_mean": float(((positions[world.test] - mean_position) ** 2).sum(axis=1).mean())}


FINAL_SCORES = 3
"""How many of the offline models' last test scores make their final MSE (their mean: the score of one evaluation
wobbles with the last minibatches)."""
EVAL_EVERY = 50
"""Updates between the offline models' test scores, by default."""


def offline_forward(world: World, models_config: ModelsConfig, seed: int, memory_size: int = 1000,
                    updates: int = 1500, eval_every: int = EVAL_EVERY,
                    progress: Progress | None = None) -> dict[str, Any]:
    """Train F and I offline on a uniform memory (module doc); their test MSE every ``eval_every``.

    The memory holds ``memory_size`` distinct training samples whose positions lie in the
    commanded range [0, 1]^N; each update adds 16 more, drawn afresh. Returns ``{"updates": [...],
    "forward_mse": [...], "inverse_mse": [...], "untrained_forward", "final_forward",
    "final_inverse", "memory_size", "seconds"}``; "final" is the mean of the last :data:`FINAL_SCORES` scores of
    trained models (the untrained one at update 0 is left out, which matters only for fewer than
    ``FINAL_SCORES × eval_every`` updates; with none, the untrained score).
    """
    from pemj.learning.training import OnlineLearner

    seeds = Seeds(seed)
    rng = seeds.generator("diagnose.memory")
    reachable = world.train[np.all((world.positions[world.train] >= 0.0)
                                   & (world.positions[world.train] <= 1.0), axis=1)]
    if len(reachable) < memory_size + RECENT_SAMPLES:
        memory_size = max(len(reachable) - RECENT_SAMPLES, 1)
    memory = rng.choice(reachable, size=memory_size, replace=False)
    learner = OnlineLearner(models_config, seeds.torch_seed("diagnose.models"), world.codes.shape[1],
                            motor_size=world.positions.shape[1])
    test_motor, test_codes = world.positions[world.test], world.codes[world.test]
    steps, forward, inverse = [], [], []
    began = time.perf_counter()
    for update in range(updates + 1):
        if update % eval_every == 0 or update == updates:
            fw, inv = learner.evaluate(test_motor, test_codes)
            steps.append(update)
            forward.append(fw)
            inverse.append(inv)
        if update == updates:
            break
        batch = np.concatenate([rng.choice(reachable, size=RECENT_SAMPLES), memory])
        learner.update(world.positions[batch], world.codes[batch])
        if progress is not None:
            progress(update + 1, updates)
    last = slice(0 if len(steps) == 1 else max(1, len(steps) - FINAL_SCORES), None)  # trained scores, if any
    return {"updates": steps, "forward_mse": forward, "inverse_mse": inverse,
            "untrained_forward": forward[0], "final_forward": float(np.mean(forward[last])),
            "final_inverse": float(np.mean(inverse[last])), "memory_size": int(memory_size),
            "seconds": round(time.perf_counter() - began, 2)}


def diagnose(world: World, models_config: ModelsConfig, seed: int = 0, memory_size: int = 1000,
             updates: int = 1500, eval_every: int = EVAL_EVERY, progress: Progress | None = None) -> dict[str, Any]:
    """All three measurements, the references and the verdict (module doc) as one JSON-able dict."""
    seeds = Seeds(seed)
    profile = code_distance_profile(world, seeds.generator("diagnose.pairs"))
    affine = affine_inverse(world)
    view = affine_view(world)
    references = reference_levels(world)
    offline = offline_forward(world, models_config, seed, memory_size, updates, eval_every, progress)
    # codes that never vary (a camera that sees the same thing everywhere) have no mean to beat
    ratio = offline["final_forward"] / references["forward_mean"] if references["forward_mean"] > 0 else float("inf")
    criteria = {
        "forward_ratio": {"value": ratio, "limit": MAX_FORWARD_RATIO, "holds": bool(ratio <= MAX_FORWARD_RATIO),
                          "meaning": "offline F final test MSE / predict-the-mean MSE, at most"},
        "affine_r2": {"value": view["r2_look"], "limit": MIN_AFFINE_R2, "holds": bool(view["r2_look"] >= MIN_AFFINE_R2),
                      "meaning": "variance of where the camera looks explained by an affine code -> look point map "
                                 "(on the gantry: its position), at least"},
    }
    return {"samples": int(len(world.codes)), "test_samples": int(len(world.test)),
            "code_size": int(world.codes.shape[1]), "motor_range_mm": world.motor_range_mm,
            "motor_size": int(world.positions.shape[1]),
            "code_distance": profile, "affine_inverse": affine, "affine_view": view, "references": references,
            "offline": offline, "criteria": criteria,
            "learnable": all(c["holds"] for c in criteria.values())}


def markdown_table(result: dict[str, Any], title: str) -> str:
    """The diagnostics as a short markdown section (what ``pemj diagnose`` writes as diagnostics.md)."""
    profile, affine, refs, offline = (result[k] for k in ("code_distance", "affine_inverse", "references",
                                                          "offline"))
    lines = [f"# Learnability: {title}", "",
             f"{result['samples']:,} samples, {result['test_samples']} in the test set, "
             f"{result['code_size']}-D codes; MSEs as in a run (summed over dimensions, mean over test samples).",
             "", "| measure | value | reference |", "|---|---|---|"]
    decorrelation = profile["decorrelation_mm"]
    lines.append(f"| decorrelation length | {decorrelation:.0f} mm |" if decorrelation is not None
                 else "| decorrelation length | beyond the largest displacement |")
    lines[-1] += f" pair distance reaches {DECORRELATED_FRACTION:.2f} × random pairs ({profile['random_pairs']:.3f}) |"
    for d, mean in zip(profile["displacement_mm"], profile["mean"]):
        if d in (5.0, 20.0, 50.0, 100.0, 200.0):
            lines.append(f"| code distance at {d:.0f} mm | {mean:.3f} | random pairs {profile['random_pairs']:.3f} |")
    view = result.get("affine_view")
    per_axis = affine["r2_axes"] if "r2_axes" in affine else [affine["r2_x"], affine["r2_y"]]
    axes = ", ".join(f"{r2:.3f}" for r2 in per_axis)
    lines.append(f"| affine inverse R² (test) | {affine['r2']:.3f} (per actuator {axes}) | "
                 + ("|" if view is not None else f"at least {MIN_AFFINE_R2} |"))
    if view is not None:
        lines.append(f"| affine code → look point R² (test) | {view['r2_look']:.3f} (x {view['r2_look_x']:.3f}, "
                     f"y {view['r2_look_y']:.3f}; RMSE {view['look_rmse_mm']:.0f} mm) | at least {MIN_AFFINE_R2} |")
        lines.append("| affine code → heading (cos, sin) R² (test) | "
                     + (f"{view['r2_heading']:.3f} (headings over {view['heading_spread_deg']:.0f}°)"
                        if view["r2_heading"] is not None else "the heading does not vary") + " | |")
    lines.append(f"| affine inverse test MSE | {affine['test_mse']:.4f} | constant {affine['constant_mse']:.4f} |")
    lines.append(f"| forward MSE, predict-the-mean | {refs['forward_mean']:.4f} | |")
    lines.append(f"| forward MSE, untrained F | {offline['untrained_forward']:.4f} | |")
    lines.append(f"| forward MSE, offline F after {offline['updates'][-1]} updates "
                 f"(memory {offline['memory_size']}) | {offline['final_forward']:.4f} "
                 f"| {result['criteria']['forward_ratio']['value']:.2f} × predict-the-mean; "
                 f"at most {MAX_FORWARD_RATIO} |")
    lines.append(f"| inverse MSE, offline I | {offline['final_inverse']:.4f} | constant {refs['inverse_mean']:.4f} |")
    verdict = "**learnable**" if result["learnable"] else "**not learnable**"
    failed = [name for name, c in result["criteria"].items() if not c["holds"]]
    lines += ["", f"Verdict: {verdict}" + (f" (fails: {', '.join(failed)})" if failed else "") + "."]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------- references of a run

MEMORY_FAR_MM = 50.0
"""A test point is *uncovered* when no memory sample lies within this distance, mm (codes
decorrelate within about 50 mm in the first version's world: docs/world.md)."""


def memory_far_share(test_look_mm: np.ndarray, memory_look_mm: np.ndarray, far_mm: float = MEMORY_FAR_MM) -> float:
    """Share of test points (n, 2) whose look point lies farther than ``far_mm`` from every memory sample's
    (m, 2); both in mm on the desk plane (where the camera looks). 1.0 for an empty memory."""
    if len(memory_look_mm) == 0:
        return 1.0
    difference = test_look_mm[:, None, :] - memory_look_mm[None, :, :]
    nearest = np.sqrt((difference ** 2).sum(axis=2)).min(axis=1)
    return float(np.mean(nearest > far_mm))


def run_references(world: World, models_config: ModelsConfig, memory_size: int, updates: int) -> dict[str, Any]:
    """The reference levels a run's MSE figures are read against (all in the run's MSE units).

    ``forward_mean``/``inverse_mean``: predict the training mean code / position;
    ``code_pair_distance``: mean code distance of random pairs of samples (the goals' spread when
    they are as far apart as the data); ``offline_forward``/``offline_inverse``: F and I after
    ``updates`` offline updates on a uniform memory of ``memory_size`` (:func:`offline_forward`,
    seed 0; absent when ``updates`` is 0).
    """
    references: dict[str, Any] = dict(reference_levels(world))
    a, b = Seeds(0).generator("references.pairs").integers(len(world.codes), size=(2, PAIRS_PER_DISPLACEMENT))
    references["code_pair_distance"] = float(np.linalg.norm(world.codes[a] - world.codes[b], axis=1).mean())
    if updates > 0:
        offline = offline_forward(world, models_config, 0, memory_size, updates)
        references.update(offline_forward=offline["final_forward"], offline_inverse=offline["final_inverse"],
                          offline_updates=updates, offline_memory=offline["memory_size"])
    return references


def references_path(models_config: ModelsConfig, memory_size: int, updates: int, key: str) -> Path:
    """Where :func:`cached_run_references` keeps the references of world ``key`` with these settings:
    ``$PEMJ_CACHE/references/<key>-<settings hash>.json``; the hash includes the arithmetic (portable, or
    this CPU's own kernels: :mod:`pemj.common.numerics`), which rounds the offline training."""
    import dataclasses
    import hashlib
    import json

    from pemj.common.cache import cache_dir

    from pemj.common import numerics
    arithmetic = "portable" if numerics.portable() else f"native:{numerics.cpu_info()['model']}"
    fields = [dataclasses.asdict(models_config), memory_size, updates, arithmetic]
    if 0 < updates < FINAL_SCORES * EVAL_EVERY:  # their final MSE once counted the untrained model: a new file
        fields.append("final over trained scores")
    settings = json.dumps(fields, sort_keys=True, default=str)
    return cache_dir() / "references" / f"{key}-{hashlib.sha256(settings.encode()).hexdigest()[:12]}.json"


def cached_run_references(make_world: Callable[[], World], models_config: ModelsConfig, memory_size: int,
                          updates: int, key: str) -> dict[str, Any]:
    """:func:`run_references`, kept in :func:`references_path`.

    ``make_world`` builds the :class:`World` (encoding every frame) only when the file is missing.
    ``key`` names the world (dataset and CAE fingerprints); the models config, memory size and
    update count are hashed into the name, so any change computes afresh. Two runs that compute
    the same file at once both write the same bytes, atomically.
    """
    import json

    from pemj.common.files import atomic_write_text

    path = references_path(models_config, memory_size, updates, key)
    if path.is_file():
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            pass
    references = run_references(make_world(), models_config, memory_size, updates)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(references, sort_keys=True) + "\n")
    return references
