"""Typed, frozen configuration with documented defaults.

The defaults follow the paper and, where the paper is silent, the authors' code
(``docs/authors-code.md`` AC §12 has the numbers; "AC §n" below is its section n).
YAML files hold overrides only, nested by section::

    goals:
      fixed: true          # exp1: pretrained goal SOM, never updated

Unknown keys and wrong types fail loudly with a :class:`~pemj.common.errors.PemjError` that names
the key and the file. ``--set section.key=value`` overrides parse their value as YAML.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from pemj.common.errors import PemjError


@dataclass(frozen=True)
class SimConfig:
    """The robot world (the scene's body: the gantry by default, docs/bodies.md) and how a move is sampled."""

    scene: str = "scene_v3.xml"
    """MJCF scene, the desk and one body (docs/bodies.md): a file name in the shipped ``mjcf/`` folder, or a path.
    ``scene_v3_arm3.xml`` and ``scene_v3_arm7.xml`` put the 3- and 7-joint arms in world v3's desk instead of
    the gantry; a user's own file follows docs/bodies.md's convention. ``scene_v3.xml`` (world v3, the
    default) is ``scene_wide.xml``'s world (598 mm view, calibrated for learnability) with the desk drawn in
    few triangles; ``scene_wide.xml`` (v2) keeps the committed v2 results' world; ``scene.xml`` (218 mm view)
    is the first version's, hard, world (docs/world.md)."""
    motor_range_mm: float = 750.0
    """Commands in [0, 1] map linearly to [0, motor_range_mm] mm on both axes (AC §2.2)."""
    sample_spacing_mm: float = 1.0
    """A sample is taken each time the carriage has travelled this much path (AC §2.3: one per mm)."""
    settle_position_mm: float = 0.5
    """A move has settled when both axes are within this distance of the target, in mm ..."""
    settle_velocity_mm_s: float = 5.0
    """... and both joint speeds are below this, in mm/s (a body's slide joints: each of them)."""
    settle_position_deg: float = 0.5
    """A body's hinge joints (the arms, docs/bodies.md) have settled within this angle of their targets, degrees ..."""
    settle_velocity_deg_s: float = 5.0
    """... and slower than this, degrees/s."""
    move_timeout_s: float = 5.0
    """Simulated seconds after which a move ends even if it has not settled."""
    world: str = "gantry"
    """Which world a run moves in (docs/worlds.md): ``gantry``, pemj's MuJoCo gantry with real dynamics and
    rendered frames; ``lookup``, the authors' simulator (AC §2.3): a Bresenham path in whole mm, each point's
    frame looked up on the dataset's grid, no time and no GL (``pemj.world.lookup``). ``dataset.authors_folder``
    (photographs) needs ``lookup``; the settle, spacing and time-out keys above are the gantry's only."""


@dataclass(frozen=True)
class DatasetConfig:
    """The synthetic visuo-motor dataset (raster scan) and the fixed test set."""

    grid_step_mm: float = 5.0
    """Scan grid spacing, mm (the authors' dataset: 5 mm, AC §2.1)."""
    grid_max_mm: float = 785.0
    """Last grid coordinate on both axes, mm: 0..785 gives 158 × 158 = 24,964 points (AC §2.1)."""
    test_size: int = 200
    """Samples in the fixed test set (paper footnote; AC §8.1)."""
    test_seed: int = 10
    """Seed of the test-set draw; the same test set serves every run and experiment (AC §8.1)."""
    sample_seed: int = 0
    """Seed of the motor sample that replaces the grid scan on a body other than the gantry (docs/bodies.md)."""
    test_with_replacement: bool = False
    """The authors drew with replacement (duplicates possible, AC §8.1); pemj draws distinct samples."""
    test_draw: str = "pemj"
    """Whose generator draws the test set: ``pemj`` (``Seeds(test_seed).generator("test_set")``, distinct unless
    ``test_with_replacement``) or ``authors``: their own draw, NumPy's legacy ``np.random.seed(test_seed)`` then
    ``np.random.choice(range(n), test_size)`` (with replacement; ``test_with_replacement`` is then ignored), so
    that on the same file order (their pickle, or pemj's scan, which ``pemj dataset --authors-pickle`` writes in
    its own order) the test frames are theirs, index for index (AC §8.1)."""
    path: str = ""
    """Dataset file (``.npz``); empty: the cache, regenerated when missing."""
    authors_folder: str = ""
    """A folder of ``x{XXX}_y{YYY}.jpeg`` frames (the authors' recording) to use instead of the scan; a run on
    one needs ``sim.world: lookup`` (photographs cannot be rendered, docs/worlds.md)."""


@dataclass(frozen=True)
class CAEConfig:
    """The convolutional autoencoder, pretrained offline and frozen during experiments."""

    architecture: str = "light"
    """``light`` (pemj's default, cheap on a CPU) or ``paper`` (the authors' layers, AC §3.2)."""
    epochs: int = 40
    """Pretraining epochs (paper: 40)."""
    batch_size: int = 32
    """Pretraining minibatch (AC §3.2)."""
    learning_rate: float = 1e-3
    """Adam learning rate (Keras default, AC §3.2)."""
    code_size: int = 32
    """Dimension of the sigmoid code (AC §3.2)."""
    weights: str = ""
    """CAE weights file: a path (as given, relative to the working folder), or the file name of a CAE shipped with
    pemj (``pemj/data/``, as ``configs/authors.yaml`` names the default one); empty: the cache, trained when
    missing."""
    precision: str = "float32"
    """Encoder arithmetic on the hot path: ``float32``, ``channels_last`` or ``bfloat16``."""
    seed: int = 0
    """Seed of the CAE's initial weights and epoch shuffles (one CAE serves every run, so not the run seed)."""
    train_threads: int = 1
    """Torch threads while pretraining (0: torch's default); 1 because OpenMP's spinning threads are ~15x
    slower on a shared CPU."""
    device: str = "auto"
    """Where the CAE is pretrained and encodes frames: ``auto`` (a CUDA GPU when torch sees one, else the
    CPU), ``cpu`` or ``cuda`` (an error where torch sees no GPU). Neither the CAE cache name nor the dataset
    fingerprint depends on it; run.json's ``cae`` record and the CAE file's metadata say which device ran.
    The online F and I stay on the CPU (docs/learning.md)."""


@dataclass(frozen=True)
class ModelsConfig:
    """Forward model F (motor → code) and inverse model I (code → motor), trained online."""

    learning_rate: float = 1.0
    """Adadelta learning rate; 1.0 is the Keras-1 default the paper's runs most likely used (AC §3.5)."""
    rho: float = 0.95
    """Adadelta decay (Keras default)."""
    epsilon: float = 1e-7
    """Adadelta epsilon (Keras ``K.epsilon()``)."""
    batch_size: int = 16
    """Minibatch of the online epoch (AC §3.6)."""
    recent_samples: int = 16
    """Newest samples of the stream added to the memory content at each update (AC §3.6)."""
    forward_hidden: tuple[int, ...] = (32, 320)
    """Hidden ReLU widths of F; its output is 32 sigmoid units (AC §3.3)."""
    inverse_hidden: tuple[int, ...] = (32, 320, 320)
    """Hidden widths of I, each followed by dropout after the first two (AC §3.4)."""
    inverse_activation: str = "linear"
    """Activation of I's hidden layers: ``linear`` as in the authors' code (AC §3.4), ``relu`` or ``tanh``."""
    inverse_dropout: float = 0.1
    """Dropout after I's first two hidden layers (AC §3.4)."""
    compiled_epoch: bool = True
    """Must be true (the default) with ``gradients: hand``, which the compiled epoch runs (``pemj.learning.epoch``);
    ``autograd`` ignores it. False named the torch-ops path, removed after tag ``last-torch-ops-path``, and is refused
    before a run's plan; a run folder whose config.yaml says
    false (or predates the key: ``results/grid-v1``, ``grid-v2``, ``worlds-v2``, ``thresholds``) is read,
    plotted and reported as before, but resuming or verifying it needs that tag."""
    gradients: str = "hand"
    """The update path: ``hand`` (the derived backward pass in the compiled epoch, fast) or ``autograd`` (torch's
    autograd through the modules' forward, and Adadelta as torch ops: the reference, for changed models whose
    gradients nobody derived; slower, and equal to ``hand`` only up to rounding)."""


@dataclass(frozen=True)
class MemoryConfig:
    """Episodic memory of (motor, code) pairs (AC §4)."""

    capacity: int = 1000
    """Slots."""
    offer_probability: float = 0.01
    """Chance that an offered sample enters (not full) or replaces a random slot (full)."""


@dataclass(frozen=True)
class GoalsConfig:
    """The goal SOM (AC §5)."""

    grid: int = 3
    """The SOM is grid × grid neurons; each neuron's weight vector is a goal."""
    fixed: bool = False
    """True: pretrained on dataset codes and never updated ("fixed goals"); False: online ("moving")."""
    sigma: float = 0.5
    """Neighbourhood width of the online SOM (AC §5.2)."""
    learning_rate: float = 0.5
    """MiniSom learning rate before the divisor (AC §5.2)."""
    learning_rate_divisor: float = 2000.0
    """The online learning rate is learning_rate / divisor = 2.5e-4 (AC §5.2)."""
    pretrain_iterations: int = 100
    """Single-sample updates that pretrain the fixed SOM from 9 random data codes (AC §5.3)."""
    authors_two_sample_update: bool = False
    """Authors' quirk: the online update learns from only the 2 oldest of the 16 window codes (AC §5.2).
    Takes precedence over ``pace_to_authors``, which is then ignored."""
    pace_to_authors: bool = True
    """Online update from all 16 window codes at 2/16 of the rate on the authors' t = 0, 1 steps, so each
    goal is pulled per iteration as by the authors' update; false: all at the full rate, ~8× (pemj.learning.goals)."""


@dataclass(frozen=True)
class MonitorConfig:
    """Multi-level prediction-error monitoring, exploration noise and goal selection (AC §6)."""

    mse_buffer_size: int = 10
    """Entries of the forward-MSE buffer (general level)."""
    mse_update_period: int = 40
    """Iterations between MSE-buffer updates."""
    pe_buffer_initial: int = 10
    """Initial size B of every goal-error buffer."""
    pe_buffer_min: int = 10
    """Lower bound of B."""
    pe_buffer_max: int = 50
    """Upper bound of B."""
    min_errors_for_slope: int = 5
    """A goal buffer needs this many errors for a slope; paper: "more than four" (authors: 4, AC §6.2)."""
    switch_threshold: float = 0.001
    """A goal is kept while its slope is below −switch_threshold (AC §6.6)."""
    min_dwell: int = 50
    """Non-improving iterations a goal is kept before a switch (AC §6.6)."""
    random_goal_probability: float = 0.01
    """Chance of a uniformly random goal at each selection (paper: 1 %)."""
    fixed_noise: bool = False
    """True: σ is ``fixed_sigma``; False: σ follows the MSE slope (AC §6.5)."""
    fixed_sigma: float = 0.05
    """Fixed exploration noise, normalised motor units (0.05 = 37.5 mm)."""
    sigma_initial: float = 0.15
    """Adaptive σ before the MSE buffer has two entries."""
    sigma_min: float = 0.01
    """Adaptive σ at and below ``slope_at_sigma_min``."""
    sigma_max: float = 0.15
    """Adaptive σ at and above ``slope_at_sigma_max``."""
    slope_at_sigma_min: float = -0.001
    """MSE slope (per buffer entry) mapped to ``sigma_min``."""
    slope_at_sigma_max: float = 0.0001
    """MSE slope mapped to ``sigma_max``; between the two the map is affine (AC §6.5)."""
    valence_scale: float = 0.001
    """Slope magnitude at which valence = tanh(−slope / scale) reaches ±0.76."""
    threshold_units: str = "slope_noise"
    """Units in which the σ map, the goal switch and valence read slopes (docs/fidelity.md row 26; the
    default ``slope_noise`` because σ then follows the MSE slope: results/thresholds/):
    ``absolute`` – raw OLS slopes per buffer entry against the authors' constants above
    (``slope_at_sigma_*``, ``switch_threshold``, ``valence_scale``; AC §6.5–6.6);
    ``slope_noise`` – each slope over its own OLS standard error (a t statistic), against
    ``t_at_sigma_*``, ``switch_t``, ``valence_t_scale``;
    ``initial_mse`` – MSE slopes over the run's first MSE-buffer entry, goal slopes over the run's
    first goal error, against ``fraction_at_sigma_*``, ``switch_fraction``, ``valence_fraction_scale``.
    B follows the slope's sign, the same in every unit."""
    t_at_sigma_min: float = -2.0
    """slope_noise: t of the MSE trend mapped to ``sigma_min``: a fall of two standard errors."""
    t_at_sigma_max: float = 0.2
    """slope_noise: t mapped to ``sigma_max``; −2 : 0.2 is the authors' −1e-3 : 1e-4, so t = 0 gives their σ ≈ 0.137."""
    switch_t: float = 2.0
    """slope_noise: a goal is kept while its buffer's t < −switch_t; = |t_at_sigma_min|, as for the authors' 1e-3."""
    valence_t_scale: float = 2.0
    """slope_noise: valence = tanh(−t / scale); = switch_t, as valence_scale = switch_threshold."""
    fraction_at_sigma_min: float = -6.8e-4
    """initial_mse: MSE slope per entry / first MSE mapped to ``sigma_min``: −1e-3 / 1.47, pemj's first forward MSE
    in the first version's narrow world (``scene.xml``); in worlds v2 and v3 the first forward MSE is 3.4–3.5, so
    there this fraction stands for a slope about 2.4 × the authors' −1e-3 (kept as set: not tuned to a world)."""
    fraction_at_sigma_max: float = 6.8e-5
    """initial_mse: likewise for ``sigma_max``: 1e-4 / 1.47 (the narrow world's first MSE, as above), so a flat
    MSE gives σ ≈ 0.137 as the authors' map."""
    switch_fraction: float = 6.0e-4
    """initial_mse: a goal is kept while slope / the first goal error < −switch_fraction: 1e-3 / 1.7 (moving goals)."""
    valence_fraction_scale: float = 6.0e-4
    """initial_mse: valence = tanh(−fraction / scale); = switch_fraction."""
    authors_switch_bug: bool = False
    """Authors' argsort bug: test the slope at the loop position, not the candidate's (AC §6.6)."""
    authors_skip_updates_on_random: bool = False
    """Authors' behaviour: a random command at a multiple of 40 skips the MSE, σ and B update (AC §6.7)."""
    authors_crash_on_first_random: bool = False
    """Authors' behaviour: stop the run if iteration 0 was a random command (AC §6.7)."""


@dataclass(frozen=True)
class SelectionConfig:
    """How a command is chosen: the paper's rules or the field's standard baselines (pemj.motivation.selection;
    docs/baselines.md). Each baseline changes only this; world, CAE, models, memory and training stay."""

    goal_rule: str = "paper"
    """Which goal is pursued: ``paper`` (keep a goal while its error falls, paper §2.7), ``random`` (random goal
    babbling: a uniform goal every monitor.min_dwell + 1 iterations), ``learning_progress`` (explauto's
    discretised progress interest model, one cell per goal) or ``prediction_error`` (curiosity: the goal whose
    current goal error is largest)."""
    command_rule: str = "paper"
    """How the command is made: ``paper`` (I(goal) plus the monitor's noise; run.greedy_probability of them
    uniform) or ``random_motor`` (random motor babbling: every command uniform, no goal pursued)."""
    progress_window: int = 15
    """``learning_progress``: competences kept per goal, over which progress is measured (explauto's
    discretised progress model, its ``low_card`` configuration for 8 cells: 15)."""
    progress_temperature: float = 6.0
    """``learning_progress``: softmax temperature on the progress |cov(t, competence)| (explauto ``low_card``: 6)."""
    progress_epsilon: float = 0.1
    """``learning_progress``: chance of a uniform goal at a switch (Laversanne-Finot, Péré & Oudeyer 2018's
    discretised progress interest model: eps_random 0.1)."""


@dataclass(frozen=True)
class RunConfig:
    """One experiment run."""

    iterations: int = 5000
    """Iterations of the loop (paper: 5000)."""
    seed: int = 0
    """The one seed every generator of the run is spawned from."""
    greedy_probability: float = 0.0
    """Chance of a uniformly random motor command instead of I(goal) + noise (paper: 0 or 3 %)."""
    checkpoint_every: int = 250
    """Iterations between checkpoints (a killed run resumes from the last one)."""
    video_frames: int = 200
    """Camera frames kept for the run's GIF, spread evenly over the run (0: none)."""
    reference_updates: int = 1500
    """Offline updates of the reference F and I on a uniform memory (pemj diagnose), whose test MSE
    run.json records beside predict-the-mean; computed once per world and cached (0: skip)."""
    tensorboard: bool = False
    """Also write the run's scalars (MSEs, σ, B, MSE slope, valence, goal) as TensorBoard events into
    ``RUN_DIR`` while it runs (needs ``pip install 'pemj[tensorboard]'``); the metrics are the
    same with and without."""


@dataclass(frozen=True)
class EvaluationConfig:
    """Competence by execution (docs/competence.md): the field's measure of exploration beside the paper's MSE.

    A fixed, seeded set of outcome test goals is spread over the desk cells the body's camera can look into
    (:mod:`pemj.world.outcome_goals`); at each evaluation the inverse model's command for every goal is executed (the
    body placed at the settled pose of that command), its frame rendered and encoded, and the distance to the goal
    measured in code units and in mm on the desk. The rows go to ``competence.csv`` in the run folder; metrics.csv
    is byte for byte the same with and without it."""

    competence: bool = True
    """Measure competence during the run (false: no competence.csv; the metrics are the same either way)."""
    every: int = 100
    """Iterations between evaluations on the iteration schedule (also at iteration 0 and at the end)."""
    every_samples: int = 40_000
    """Samples observed (path samples offered to the memory) between evaluations on the sample schedule: each
    method then has exact points at the same numbers of samples, whatever its samples per iteration."""
    goals: int = 300
    """Outcome test goals, one per chosen desk cell (at most the number of reachable cells; the field's measure
    wants at least 200: docs/competence.md says how the number was chosen)."""
    cell_mm: float = 25.0
    """Side of the desk cells the goals are spread over, mm (Rolf, Steil & Gienger 2010 grade reaching on a grid
    of targets over the reachable space)."""
    candidates: int = 200_000
    """Uniform random commands whose look points tell which cells the body can reach, and among which each
    chosen cell's pose is drawn."""
    seed: int = 36
    """The goal set's own seed (it is the same for every run of a body, whatever ``run.seed``)."""


@dataclass(frozen=True)
class Config:
    """Everything a run needs, one frozen tree."""

    sim: SimConfig = field(default_factory=SimConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    cae: CAEConfig = field(default_factory=CAEConfig)
    models: ModelsConfig = field(default_factory=ModelsConfig)
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    goals: GoalsConfig = field(default_factory=GoalsConfig)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    run: RunConfig = field(default_factory=RunConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)


GOAL_RULES = ("paper", "random", "learning_progress", "prediction_error")
"""The values of ``selection.goal_rule`` (:mod:`pemj.motivation.selection`)."""
COMMAND_RULES = ("paper", "random_motor")
"""The values of ``selection.command_rule`` (:mod:`pemj.motivation.selection`)."""

_CHOICES: dict[str, tuple[str, ...]] = {
    "sim.world": ("gantry", "lookup"),
    "dataset.test_draw": ("pemj", "authors"),
    "cae.architecture": ("light", "paper"),
    "cae.precision": ("float32", "channels_last", "bfloat16"),
    "cae.device": ("auto", "cpu", "cuda"),
    "models.inverse_activation": ("linear", "relu", "tanh"),
    "models.gradients": ("hand", "autograd"),
    "monitor.threshold_units": ("absolute", "slope_noise", "initial_mse"),
    "selection.goal_rule": GOAL_RULES,
    "selection.command_rule": COMMAND_RULES,
}


POSITIVE = "positive"
NON_NEGATIVE = "non-negative"
PROBABILITY = "probability"
OPEN_UNIT = "open unit"
HALF_OPEN_UNIT = "half-open unit"
ANY_FINITE = "any finite"
RANGES: dict[str, str] = {
    **{key: POSITIVE for key in (
        "sim.motor_range_mm", "sim.sample_spacing_mm", "sim.settle_position_mm", "sim.settle_velocity_mm_s",
        "sim.settle_position_deg", "sim.settle_velocity_deg_s", "sim.move_timeout_s", "dataset.grid_step_mm",
        "dataset.grid_max_mm", "dataset.test_size", "cae.epochs",
        "cae.batch_size", "cae.learning_rate", "cae.code_size", "models.learning_rate", "models.epsilon",
        "models.batch_size", "models.recent_samples", "models.forward_hidden", "models.inverse_hidden",
        "memory.capacity", "goals.grid", "goals.sigma", "goals.learning_rate", "goals.learning_rate_divisor",
        "monitor.mse_buffer_size", "monitor.mse_update_period", "monitor.pe_buffer_initial", "monitor.pe_buffer_min",
        "monitor.pe_buffer_max", "monitor.min_errors_for_slope", "monitor.valence_scale", "monitor.valence_t_scale",
        "monitor.valence_fraction_scale", "selection.progress_window", "selection.progress_temperature",
        "run.iterations", "run.checkpoint_every", "evaluation.every", "evaluation.every_samples",
        "evaluation.goals", "evaluation.cell_mm", "evaluation.candidates")},
    **{key: NON_NEGATIVE for key in (
        "dataset.test_seed", "dataset.sample_seed", "cae.seed", "cae.train_threads", "goals.pretrain_iterations",
        "monitor.switch_threshold",
        "monitor.switch_t", "monitor.switch_fraction", "monitor.min_dwell", "monitor.fixed_sigma",
        "monitor.sigma_initial", "monitor.sigma_min", "monitor.sigma_max", "run.seed", "run.video_frames",
        "run.reference_updates", "evaluation.seed")},
    **{key: PROBABILITY for key in ("memory.offer_probability", "monitor.random_goal_probability",
                                    "selection.progress_epsilon", "run.greedy_probability")},
    "models.rho": OPEN_UNIT,
    "models.inverse_dropout": HALF_OPEN_UNIT,
    **{key: ANY_FINITE for key in ("monitor.slope_at_sigma_min", "monitor.slope_at_sigma_max", "monitor.t_at_sigma_min",
                                   "monitor.t_at_sigma_max", "monitor.fraction_at_sigma_min",
                                   "monitor.fraction_at_sigma_max")},
}
"""The allowed range of every numeric key, named explicitly (a test checks that every numeric field
of :class:`Config` has one, so a new field cannot slip through unchecked). Floats must also be finite."""

_RANGE_TEXT = {POSITIVE: "must be positive", NON_NEGATIVE: "must not be negative",
               PROBABILITY: "is a probability and must lie in [0, 1]", OPEN_UNIT: "must lie strictly between 0 and 1",
               HALF_OPEN_UNIT: "must lie in [0, 1)", ANY_FINITE: "must be a finite number"}
_RANGE_TEST = {POSITIVE: lambda v: v > 0, NON_NEGATIVE: lambda v: v >= 0, PROBABILITY: lambda v: 0 <= v <= 1,
               OPEN_UNIT: lambda v: 0 < v < 1, HALF_OPEN_UNIT: lambda v: 0 <= v < 1, ANY_FINITE: lambda v: True}


SECONDS_PER_ITERATION = 0.06
"""A full-memory iteration of the paper's loop on a 2-core laptop CPU, rounded (README's benchmarks: 40–85 ms):
what the refusal of too many iterations quotes."""


def _check_value(key: str, value: Any) -> None:
    """Choice and range checks that types alone cannot express (:data:`_CHOICES`, :data:`RANGES`)."""
    if key == "run.iterations" and isinstance(value, int) and value > MAX_ITERATIONS:
        days = value * SECONDS_PER_ITERATION / 86400
        span = f"{days / 365:,.1f} years" if days >= 365 else f"{days:,.0f} days"
        raise PemjError(f"run.iterations {value:,} is too many (at {SECONDS_PER_ITERATION * 1000:.0f} ms an "
                        f"iteration that is {span}); at most {MAX_ITERATIONS:,}")
    if key in _CHOICES and value not in _CHOICES[key]:
        raise PemjError(f"{key} must be one of {', '.join(_CHOICES[key])}, not {value!r}")
    if key not in RANGES:
        return
    rule = RANGES[key]
    for item in value if isinstance(value, tuple) else (value,):
        if isinstance(item, float) and not math.isfinite(item):
            raise PemjError(f"{key} must be a finite number, not {item}")
        if not _RANGE_TEST[rule](item):
            shown = list(value) if isinstance(value, tuple) else value
            raise PemjError(f"{key} {_RANGE_TEXT[rule]}, not {shown}")


def _coerce(key: str, annotation: Any, value: Any, source: str) -> Any:
    """Check ``value`` against a field's type; ints are accepted where floats are expected."""
    origin = typing.get_origin(annotation)
    if origin is tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, int) and not isinstance(v, bool)
                                                          for v in value):
            raise PemjError(f"{key} in {source} must be a list of integers, not {value!r}")
        return tuple(value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise PemjError(f"{key} in {source} must be true or false, not {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise PemjError(f"{key} in {source} must be an integer, not {value!r}")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise PemjError(f"{key} in {source} must be a number, not {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise PemjError(f"{key} in {source} must be a string, not {value!r}")
        return value
    raise TypeError(f"unsupported config type {annotation!r} for {key}")


def _apply(node: Any, overrides: Mapping[str, Any], prefix: str, source: str) -> Any:
    """Return a copy of the dataclass ``node`` with the nested ``overrides`` applied."""
    if not isinstance(overrides, Mapping):
        raise PemjError(f"{prefix or 'the top level'} in {source} must be a mapping of keys, not {overrides!r}")
    hints = typing.get_type_hints(type(node))
    names = [f.name for f in dataclasses.fields(node)]
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        dotted = f"{prefix}{key}"
        if key not in names:
            removed = REMOVED_KEYS.get(tuple(dotted.split(".")))
            if removed:
                raise PemjError(f"'{dotted}' in {source} was removed: {removed}")
            raise PemjError(f"unknown key '{dotted}' in {source}; valid keys here: {', '.join(names)}")
        current = getattr(node, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _apply(current, value, f"{dotted}.", source)
        else:
            coerced = _coerce(dotted, hints[key], value, source)
            _check_value(dotted, coerced)
            changes[key] = coerced
    return dataclasses.replace(node, **changes)


def _check_consistency(config: Config, source: str) -> None:
    """Cross-field checks: ranges that only make sense together."""
    m = config.monitor
    if not m.pe_buffer_min <= m.pe_buffer_initial <= m.pe_buffer_max:
        raise PemjError(f"monitor.pe_buffer_min <= pe_buffer_initial <= pe_buffer_max must hold in {source}")
    if not m.sigma_min <= m.sigma_max:
        raise PemjError(f"monitor.sigma_min must not exceed monitor.sigma_max in {source}")
    for kind in ("slope", "t", "fraction"):
        if not getattr(m, f"{kind}_at_sigma_min") < getattr(m, f"{kind}_at_sigma_max"):
            raise PemjError(f"monitor.{kind}_at_sigma_min must be below monitor.{kind}_at_sigma_max in {source}")
    if m.min_errors_for_slope < 2:
        raise PemjError(f"monitor.min_errors_for_slope must be at least 2 (a slope needs two points) in {source}")
    if config.selection.command_rule == "random_motor" and m.authors_crash_on_first_random:
        raise PemjError(f"selection.command_rule random_motor makes every command random, so "
                        f"monitor.authors_crash_on_first_random would stop every run at iteration 0 in {source}; "
                        "set one of them back")
    if config.sim.motor_range_mm > config.dataset.grid_max_mm:
        raise PemjError(f"sim.motor_range_mm may not exceed dataset.grid_max_mm (the scanned area) in {source}")


def parse_set(assignment: str) -> tuple[list[str], Any]:
    """Parse ``section.key=value`` (value as YAML) into (["section", "key"], value)."""
    if "=" not in assignment:
        raise PemjError(f"--set expects section.key=value, got '{assignment}'")
    key, raw = assignment.split("=", 1)
    try:
        value = yaml.load(raw, Loader=_UniqueKeyLoader) if raw.strip() else ""
    except yaml.YAMLError:
        raise PemjError(f"--set {key}: cannot parse value '{raw}' as YAML") from None
    return key.strip().split("."), value


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, but a key given twice in one mapping is an error instead of the later
    silently replacing the earlier (a section written twice would otherwise lose its first half)."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        """Refuse aliases (``*name``): a config file has no use for them, and a few nested ones expand to
        gigabytes (the 'billion laughs'); anchors alone are harmless."""
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not allowed in a pemj config",
                                              event.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"key '{key}' appears twice",
                                                        key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


EXPONENT_FLOAT = re.compile(r"^[-+]?([0-9]+(\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")
"""Floats such as ``1e-7``: YAML 1.2 reads them as numbers, PyYAML's YAML 1.1 as strings (it wants a dot)."""
_UniqueKeyLoader.add_implicit_resolver("tag:yaml.org,2002:float", EXPONENT_FLOAT, list("-+0123456789."))


MAX_CONFIG_BYTES = 1_000_000
"""The largest config file read (the full resolved config is about 4 kB)."""
MAX_ITERATIONS = 10_000_000
"""The most iterations a run may ask for: about a week at 60 ms an iteration; a larger count cannot finish."""


def shipped_configs() -> dict[str, Path]:
    """The configs that ship with pemj (package ``pemj.configs``: the repository's ``configs/``), by name."""
    import importlib.resources

    try:
        folder = importlib.resources.files("pemj.configs")
    except ModuleNotFoundError:
        return {}
    return {Path(str(entry)).stem: Path(str(entry)) for entry in folder.iterdir() if str(entry).endswith(".yaml")}


def resolve_config_file(path: str | Path) -> Path:
    """``path`` itself when it exists; else, for a bare name (``exp4`` or ``exp4.yaml``), the shipped config of
    that name (:func:`shipped_configs`), so that configs are found by name outside a checkout; else ``path``."""
    path = Path(path)
    if path.exists() or len(path.parts) != 1:
        return path
    return shipped_configs().get(path.stem if path.suffix in (".yaml", ".yml") else path.name, path)


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML override file into a mapping (empty file → {}); a bare name is a shipped config
    (:func:`resolve_config_file`)."""
    path = resolve_config_file(path)
    if path.exists() and not path.is_file():
        raise PemjError(f"config file {path} is not a regular file; pass a YAML file such as configs/exp4.yaml")
    if not path.is_file():
        raise PemjError(f"config file {path} does not exist; pass an existing file, e.g. configs/exp4.yaml, or the "
                        f"name of a shipped config ({', '.join(sorted(shipped_configs())) or 'none found'})")
    if path.stat().st_size > MAX_CONFIG_BYTES:
        raise PemjError(f"config file {path} is {path.stat().st_size:,} bytes; a pemj config is a few kB "
                        f"(at most {MAX_CONFIG_BYTES:,}): pass a YAML override file such as configs/exp4.yaml")
    try:
        data = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)
    except UnicodeDecodeError:
        raise PemjError(f"config file {path} is not a text file; pass a YAML file such as configs/exp4.yaml") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", "") or ""
        detail = f" ({problem})" if "twice" in problem or "aliases" in problem else ""
        raise PemjError(f"config file {path} is not valid YAML{where}{detail}; fix it") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise PemjError(f"config file {path} must hold a mapping of sections, not {type(data).__name__}")
    return data


Overrides = Mapping[str, Any] | Sequence[str]
"""Dotted-key overrides: ``{"goals.fixed": True}`` or ``["goals.fixed=true"]`` (values as YAML)."""


def _yaml_text(value: Any) -> str:
    """``value`` as the YAML text a ``--set`` parses back to the same value (tuples as lists)."""

    def plain(item: Any) -> Any:
        if isinstance(item, np.generic):
            return item.item()
        if isinstance(item, (tuple, list)):
            return [plain(x) for x in item]
        if isinstance(item, Mapping):
            return {key: plain(x) for key, x in item.items()}
        if isinstance(item, Path):
            return str(item)
        return item

    text = yaml.safe_dump(plain(value), default_flow_style=True, width=10**6)
    return text.removesuffix("...\n").strip()


def override_sets(overrides: Overrides | None) -> list[str]:
    """``overrides`` as ``--set`` strings for :func:`build_config` (a mapping's values written as YAML)."""
    if not overrides:
        return []
    if isinstance(overrides, str):
        return [overrides]
    if isinstance(overrides, Mapping):
        return [f"{key}={_yaml_text(value)}" for key, value in overrides.items()]
    return [str(item) for item in overrides]


REMOVED_PATH_MESSAGE = (
    "models.compiled_epoch: false asks for the torch-ops update path, removed after tag last-torch-ops-path "
    "(commit 0b45a5e), which runs made before 2026-12-13 used: to resume or verify one, check out that tag "
    "(git checkout last-torch-ops-path); for a new run drop the key, or set models.gradients: autograd")
"""The one-line error for a config (or a run folder's config.yaml) that selects a removed update path."""
REMOVED_KERNEL_MESSAGE = (
    "this run's updates ran on the C Adadelta kernel (run.json's update_path is c-kernel), removed after tag "
    "last-torch-ops-path (commit 0b45a5e): to resume or verify it, check out that tag (git checkout "
    "last-torch-ops-path)")
"""The one-line error for a recorded run whose arithmetic this version no longer has, whatever its config says
(an autograd run made with ``models.compiled_adadelta: true`` records ``c-kernel``)."""


REMOVED_KEYS: dict[tuple[str, str], str] = {
    ("models", "compiled_adadelta"): "it chose the C Adadelta kernel of the torch-ops update path, removed after "
                                     "tag last-torch-ops-path; drop the key",
}
"""Keys that no longer exist, with why: a YAML file that sets one gets this hint; a run folder's config.yaml that
holds one is read without it (the key is dropped)."""


def build_config(files: list[str | Path] = (), sets: list[str] = ()) -> Config:
    """Defaults, then each YAML file in order, then each ``--set`` assignment."""
    config = Config()
    for path in files:
        config = _apply(config, load_yaml(path), "", str(path))
    for assignment in sets:
        keys, value = parse_set(assignment)
        nested: Any = value
        for key in reversed(keys):
            nested = {key: nested}
        config = _apply(config, nested, "", f"--set {assignment}")
    _check_consistency(config, "the configuration")
    return config


LEGACY_DEFAULTS: dict[tuple[str, str], Any] = {("goals", "pace_to_authors"): False,
                                               ("monitor", "threshold_units"): "absolute",
                                               ("models", "gradients"): "hand",
                                               ("models", "compiled_epoch"): False,
                                               ("cae", "device"): "cpu",
                                               ("run", "tensorboard"): False,
                                               ("sim", "world"): "gantry"}
"""Keys added after run folders were first written, with the value that reproduces those runs.
A resolved config (config.yaml) holds every key, so a section without one predates it:
:func:`config_from_dict` fills in this value, and a resumed old run goes on as it started."""


LEGACY_SECTIONS: dict[str, dict[str, Any]] = {"evaluation": {"competence": False}}
"""Sections added after run folders were first written, with the values that reproduce those runs: a run made
before the competence evaluation resumes and verifies without it (no competence.csv appears halfway)."""


def config_from_dict(data: Mapping[str, Any], source: str = "a resolved config") -> Config:
    """Rebuild a :class:`Config` from :func:`config_to_dict` output (e.g. a run folder's config.yaml).

    Keys of :data:`LEGACY_DEFAULTS` missing from a section that is present get their legacy value; a section of
    :data:`LEGACY_SECTIONS` that is missing altogether gets its legacy values."""
    data = {name: dict(section) if isinstance(section, Mapping) else section for name, section in data.items()}
    if data and "sim" in data:
        for name, values in LEGACY_SECTIONS.items():
            data.setdefault(name, dict(values))
    for (name, key), value in LEGACY_DEFAULTS.items():
        if isinstance(data.get(name), dict):
            data[name].setdefault(key, value)
    for name, key in REMOVED_KEYS:
        if isinstance(data.get(name), dict):
            data[name].pop(key, None)
    config = _apply(Config(), data, "", source)
    _check_consistency(config, source)
    return config


def config_to_dict(config: Config) -> dict[str, Any]:
    """The full resolved config as plain YAML-able data (tuples become lists)."""

    def plain(value: Any) -> Any:
        if isinstance(value, tuple):
            return list(value)
        return value

    return {
        section.name: {f.name: plain(getattr(getattr(config, section.name), f.name))
                       for f in dataclasses.fields(getattr(config, section.name))}
        for section in dataclasses.fields(config)
    }


def field_docs() -> dict[str, str]:
    """Each key's documentation, ``"section.key" → text`` (the string under the field in this module's
    source, whitespace folded); section names map to their class docstring."""
    import ast
    import inspect
    import sys

    tree = ast.parse(inspect.getsource(sys.modules[__name__]))
    classes = {node.name: node for node in tree.body if isinstance(node, ast.ClassDef)}
    docs: dict[str, str] = {}
    for section in dataclasses.fields(Config):
        node = classes[type(getattr(Config(), section.name)).__name__]
        docs[section.name] = " ".join((ast.get_docstring(node) or "").split())
        body = node.body
        for statement, following in zip(body, body[1:] + [None]):
            if isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name):
                text = ""
                if isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant) \
                        and isinstance(following.value.value, str):
                    text = " ".join(following.value.value.split())
                docs[f"{section.name}.{statement.target.id}"] = text
    return docs


def value_origins(files: list[str | Path] = (), sets: list[str] = ()) -> dict[str, str]:
    """``"section.key"`` → the override file or ``--set`` that last changed it from the defaults, for every key
    the files and assignments change (applied in order, as :func:`build_config` does)."""
    origins: dict[str, str] = {}
    previous = config_to_dict(Config())
    steps = [([*files[:i + 1]], [], str(path)) for i, path in enumerate(files)]
    steps += [(list(files), list(sets[:i + 1]), f"--set {item}") for i, item in enumerate(sets)]
    for step_files, step_sets, source in steps:
        current = config_to_dict(build_config(step_files, step_sets))
        for section, values in current.items():
            for key, value in values.items():
                if previous.get(section, {}).get(key) != value:
                    origins[f"{section}.{key}"] = source
        previous = current
    return origins


def describe_config(config: Config, sources: list[str], origins: Mapping[str, str] | None = None) -> str:
    """The resolved ``config`` as YAML, every key under its documentation as a comment; it reads back
    with :func:`load_yaml` as an override file that changes nothing. ``origins`` (:func:`value_origins`):
    each value an override set is marked with its source, ``# from configs/exp4.yaml``."""
    docs = field_docs()
    data = config_to_dict(config)
    origins = origins or {}
    lines = [f"# pemj configuration: the defaults{''.join(', then ' + source for source in sources)}.",
             "# Every key with its documentation; a YAML file of overrides holds only the keys it changes."]
    for section, values in data.items():
        lines += ["", f"# {docs.get(section, '')}", f"{section}:"]
        for key, value in values.items():
            for chunk in _wrap(docs.get(f"{section}.{key}", ""), 100):
                lines.append(f"  # {chunk}")
            dumped = yaml.safe_dump({key: value}, default_flow_style=True, width=1000).strip()
            origin = origins.get(f"{section}.{key}")
            lines.append(f"  {dumped[1:-1] if dumped.startswith('{') else dumped}"
                         + (f"  # from {origin} (default: {_default_text(section, key)})" if origin else ""))
    return "\n".join(lines) + "\n"


def _default_text(section: str, key: str) -> str:
    """The default of ``section.key`` as YAML flow text."""
    value = config_to_dict(Config())[section][key]
    return yaml.safe_dump(value, default_flow_style=True, width=1000).strip().removesuffix("\n...").strip()


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or []
