"""The statistics every report of pemj uses: 95 % t-intervals, Welch's pairwise tests with the Holm correction,
Hedges' g, the verdict words that turn tests into claims, and the field's aggregates from rliable (the interquartile
mean with stratified bootstrap intervals, and the probability of improvement; Agarwal et al., NeurIPS 2021).

Built on scipy and rliable, not rewritten: :func:`pairwise_tests` is ``scipy.stats.ttest_ind(equal_var=False)``,
:func:`iqm_intervals` and :func:`probability_better` are ``rliable.library.get_interval_estimates`` over
``rliable.metrics``. The reports (:mod:`pemj.presentation.report`, :mod:`pemj.presentation.worlds_report`,
:mod:`pemj.presentation.competence_report`)
import from here and from nowhere else for their numbers.
"""

from __future__ import annotations

import itertools
from typing import Any, Mapping

import numpy as np

ALPHA = 0.05
"""Significance level of every verdict, after the Holm correction."""
CONFIDENCE = 0.95
"""Coverage of every interval."""
BOOTSTRAP_REPS = 2000
"""Bootstrap resamples of rliable's interval estimates (its examples use 2,000 for the probability of improvement)."""
BOOTSTRAP_SEED = 36
"""The bootstrap's seed: the same runs give the same intervals."""


def mean_and_halfwidth(samples: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and 95 % t-interval half-width along ``axis`` (half-width NaN for a single sample)."""
    from scipy import stats

    samples = np.asarray(samples, dtype=np.float64)
    n = samples.shape[axis]
    mean = samples.mean(axis=axis)
    if n < 2:
        return mean, np.full_like(mean, np.nan)
    sem = samples.std(axis=axis, ddof=1) / np.sqrt(n)
    return mean, sem * stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1)


def holm(p_values: list[float]) -> list[float]:
    """Holm–Bonferroni adjusted p-values, in the input order."""
    order = np.argsort(p_values)
    m = len(p_values)
    adjusted = np.empty(m)
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[index]))
        adjusted[index] = running
    return adjusted.tolist()


def pairwise_tests(experiments: Mapping[str, Any], key: str) -> list[dict[str, Any]]:
    """Welch's t-test of final MSE for every pair of experiments, Holm-corrected."""
    from scipy import stats

    rows = []
    for a, b in itertools.combinations(experiments, 2):
        x, y = experiments[a].final(key), experiments[b].final(key)
        if len(x) < 2 or len(y) < 2:
            p, t = float("nan"), float("nan")
        else:
            result = stats.ttest_ind(x, y, equal_var=False)
            t, p = float(result.statistic), float(result.pvalue)
        rows.append({"a": a, "b": b, "mean_a": float(x.mean()), "mean_b": float(y.mean()),
                     "difference": float(x.mean() - y.mean()), "hedges_g": hedges_g(x, y), "t": t, "p": p})
    return with_holm(rows)


def hedges_g(x: np.ndarray, y: np.ndarray) -> float:
    """Standardised mean difference (mean x − mean y) / pooled sd, with Hedges' small-sample factor
    1 − 3 / (4(n_x + n_y) − 9); NaN when either group has fewer than 2 values or no spread."""
    nx, ny = len(x), len(y)
    if nx < 2 or ny < 2:
        return float("nan")
    pooled = np.sqrt(((nx - 1) * np.var(x, ddof=1) + (ny - 1) * np.var(y, ddof=1)) / (nx + ny - 2))
    if pooled == 0:
        return float("nan")
    return float((np.mean(x) - np.mean(y)) / pooled * (1.0 - 3.0 / (4.0 * (nx + ny) - 9.0)))


def with_holm(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Add "p_holm" to rows that carry "p", correcting over the rows with a finite p."""
    valid = [i for i, row in enumerate(rows) if np.isfinite(row["p"])]
    adjusted = holm([rows[i]["p"] for i in valid]) if valid else []
    for row in rows:
        row["p_holm"] = float("nan")
    for i, p_holm in zip(valid, adjusted):
        rows[i]["p_holm"] = p_holm
    return rows


def oriented(tests: list[dict[str, Any]], a: str, b: str) -> dict[str, Any] | None:
    """The test of a vs b among ``tests``, oriented so that ``difference`` = mean(a) − mean(b)."""
    for row in tests:
        if (row["a"], row["b"]) == (a, b):
            return row
        if (row["a"], row["b"]) == (b, a):
            return {**row, "a": a, "b": b, "mean_a": row["mean_b"], "mean_b": row["mean_a"],
                    "difference": -row["difference"], "hedges_g": -row["hedges_g"], "t": -row["t"]}
    return None


HOLDS = "holds"
DIRECTION_ONLY = "direction only (not significant)"
NOT_SHOWN = "not shown (wrong sign, not significant)"
DOES_NOT_HOLD = "does not hold"
VERDICTS = (HOLDS, DIRECTION_ONLY, NOT_SHOWN, DOES_NOT_HOLD)
"""A comparison's verdict (:data:`VERDICT_RULE`)."""


def comparison_verdict(right_direction: bool, significant: bool) -> str:
    """A comparison's verdict from the sign of its difference and its significance after the Holm correction."""
    if right_direction:
        return HOLDS if significant else DIRECTION_ONLY
    return DOES_NOT_HOLD if significant else NOT_SHOWN


def claim_verdict(parts: list[dict[str, Any]], extreme: bool = True) -> str:
    """A claim's verdict from its comparisons (:data:`VERDICT_RULE`): "holds" when every comparison holds (and, for
    "learns best" or "slowest", ``extreme``: the experiment is the one at the extreme); "does not hold (…)" when a
    comparison goes significantly the other way; otherwise "partly shown (…)" when some hold, "not shown (…)" when
    none does. The brackets say how many of the
    comparisons hold and name the others by verdict."""
    held = sum(part["verdict"] == HOLDS for part in parts)
    if held == len(parts) and extreme:
        return HOLDS
    named = {verdict: [p["comparison"] for p in parts if p["verdict"] == verdict] for verdict in VERDICTS[1:]}
    others = "; ".join(f"{verdict.split(' (')[0]}: {', '.join(names)}" for verdict, names in named.items() if names)
    if not extreme:
        others = "; ".join(filter(None, ["not the extreme experiment", others]))
    count = f"{held} of {len(parts)} comparisons hold" + (f"; {others}" if others else "")
    if any(part["verdict"] == DOES_NOT_HOLD for part in parts):
        return f"{DOES_NOT_HOLD} ({count})"
    return f"{'partly shown' if held else 'not shown'} ({count})"


# --- the field's aggregates (rliable) ----------------------------------------------------------------------

def _bootstrap_generator() -> np.random.RandomState:
    """The bootstrap's generator, seeded (:data:`BOOTSTRAP_SEED`); rliable hands a RandomState to arch."""
    return np.random.RandomState(BOOTSTRAP_SEED)


def _interval_estimates(scores: dict[str, Any], function: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """``rliable.library.get_interval_estimates`` with pemj's repetitions and seed, arch's FutureWarning about the
    RandomState rliable passes it hidden (the intervals are the same).

    rliable 1.2's ``StratifiedBootstrap.update_indices`` draws its resamples with ``np.random.choice``, NumPy's global
    generator, not from the ``random_state`` it is given, so that generator is seeded here too (the same
    :data:`BOOTSTRAP_SEED`) and put back as it was afterwards: the same runs give the same intervals, in any process,
    and the caller's global stream is not moved."""
    import warnings

    from rliable import library

    state = np.random.get_state()
    np.random.seed(BOOTSTRAP_SEED)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=FutureWarning, module="arch")
            return library.get_interval_estimates(scores, function, reps=BOOTSTRAP_REPS,
                                                  random_state=_bootstrap_generator())
    finally:
        np.random.set_state(state)


def iqm_intervals(values: Mapping[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """rliable's interquartile mean over seeds with its stratified bootstrap 95 % interval, per experiment
    (``values``: name → (seeds,) scores); also the plain mean and the count."""
    from rliable import metrics

    scores = {name: np.asarray(v, dtype=np.float64).reshape(-1, 1) for name, v in values.items()}
    points, intervals = _interval_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]))
    return {name: {"iqm": float(points[name][0]), "low": float(intervals[name][0, 0]),
                   "high": float(intervals[name][1, 0]), "mean": float(np.mean(values[name])),
                   "n": int(len(values[name]))} for name in values}


def probability_better(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """P(X better than Y) for errors (lower is better): rliable's probability of improvement of −X over −Y (the
    Mann–Whitney U statistic / (n m)), with its stratified bootstrap 95 % interval."""
    from rliable import metrics

    pair = {"x,y": (-np.asarray(x, dtype=np.float64).reshape(-1, 1), -np.asarray(y, dtype=np.float64).reshape(-1, 1))}
    points, intervals = _interval_estimates(pair, metrics.probability_of_improvement)
    low, high = np.asarray(intervals["x,y"], dtype=np.float64).reshape(-1)
    return {"p": float(points["x,y"]), "low": float(low), "high": float(high)}
