"""The goal SOM: a grid × grid MiniSom over code space; each neuron's weight vector is a goal (AC §5).

Used through MiniSom's public API only (``MiniSom``, ``winner``, ``update``,
``random_weights_init``, ``train_random``, ``get_weights``); nothing is copied or patched.
``get_weights()`` returns MiniSom's live weight array, so the uniform initialisation and
:meth:`GoalSOM.restore` write into that array in place.

* **Moving goals** (``goals.fixed = false``, AC §5.2): weights start uniform in [0, 1)^32 (the
  authors' vendored MiniSom; upstream initialises in [−1, 1) and normalises), learning rate
  0.5 / 2000 = 2.5e-4, σ = 0.5. :meth:`GoalSOM.update` has three behaviours:

  - default (``goals.pace_to_authors = true``): it learns from every code it is given, one
    MiniSom ``update`` each, at :data:`PACE_TO_AUTHORS` = 2/16 of the rate, code i at step
    t = i mod 2 of the authors' schedule (max_iteration 32). Each consecutive pair of the
    16-code window gets the authors' two steps at 1/8 of the rate, so per iteration every goal is
    pulled as hard as by the authors' update (derivation below);
  - ``goals.pace_to_authors = false``: every code at the full rate and t = 0 (pemj's default
    before the flag). That pulls the winner 16 / (33/17) ≈ 8.2 × harder per iteration than the
    authors' code, and the moving goals collapse onto one spot;
  - ``goals.authors_two_sample_update = true`` (takes precedence; ``pace_to_authors`` is then
    ignored): the authors' ``train_batch(codes, 2)`` quirk, only the two oldest codes, at t = 0
    and t = 1, max_iteration 32 (T = 16 in the authors' notation) (AC §5.2).

  The authors' schedule restarts at every call, so there is no decay to keep across iterations.

Derivation of the pace. MiniSom 2.3.6 (installed) ``update(x, win, t, max_iteration)`` moves
neuron n by η(t)·h_n(σ(t))·(x − w_n), where both η and σ use its default ``_asymptotic_decay``,
p / (1 + t / (max_iteration / 2)); the authors' vendored copy has the same function with
T = num_iteration / 2 (AC §5.4), and ``train_batch(window, 2)`` sets num_iteration = 16·2.
With max_iteration = 32: η(0) = lr, η(1) = lr / (1 + 1/16) = (16/17)·lr, σ(1) = (16/17)·σ.
The winner's neighbourhood factor is 1 for any σ, so the authors' update pulls the winner by
(1 + 16/17)·lr = (33/17)·lr ≈ 1.94·lr times (x − w) per iteration (:data:`AUTHORS_WINNER_PULL`;
to first order in η ≈ 1e-4, for codes near each other). 16 codes at t = 0 and the full rate
pull 16·lr: 8.24 ×. Spreading the authors' two steps over the 8 pairs of the window at rate
lr·2/16 gives 8·(2/16)·(1 + 16/17)·lr = (33/17)·lr for the winner and, because each pair uses the
authors' σ(0) and σ(1), the authors' pull for every other neuron too. (One scalar rate
factor, 33/272 ≈ 0.121 at t = 0, would match the winner only: neighbours would get 4 % (grid
distance 1) to 30 % (opposite corner) more than the authors' pull, since σ would not narrow.)
The pace assumes windows of 16 codes (``models.recent_samples``); a window of n codes pulls
n/16 of the authors' amount.

* **Fixed goals** (``goals.fixed = true``, AC §5.3): :meth:`GoalSOM.pretrain` initialises from 9
  random data codes and makes 100 single-sample updates (lr 0.5, σ 0.5, decay T = 50); the goals
  never change afterwards.

Neighbourhood: the authors' MiniSom uses exp(−d²/(2πσ²)); MiniSom 2.3 uses exp(−d²/(2σ²)).
pemj passes σ·√π to MiniSom, which gives the authors' numbers exactly (factor 0.529 at grid
distance 1 for σ = 0.5).

Goal index g = gx · grid + gy (AC §5.1).
"""

from __future__ import annotations

import math

import numpy as np
from minisom import MiniSom

from pemj.common.config import GoalsConfig

AUTHORS_SIGMA_SCALE = math.sqrt(math.pi)
"""MiniSom 2.3's Gaussian uses 2σ²; the authors' vendored copy 2πσ² (AC §5.2): σ_minisom = σ·√π."""
AUTHORS_WINDOW = 16
"""The authors' online SOM batch is the 16-sample window; train_batch(·, 2) gives T = 16 (AC §5.2)."""
AUTHORS_STEPS = 2
"""train_batch(window, num_iteration=2): the authors' update makes two steps, t = 0 and t = 1 (AC §5.2)."""
AUTHORS_MAX_ITERATION = AUTHORS_STEPS * AUTHORS_WINDOW
"""MiniSom's max_iteration for the authors' schedule: its asymptotic decay divides t by max_iteration / 2 = 16."""
AUTHORS_WINNER_PULL = 1.0 + 1.0 / (1.0 + 1.0 / (AUTHORS_MAX_ITERATION / 2))
"""Σ over t = 0, 1 of MiniSom's asymptotic decay 1 / (1 + t / (32 / 2)) = 1 + 16/17 = 33/17: the
winner's pull per iteration under the authors' update, in units of learning rate × (x − w)."""
PACE_TO_AUTHORS = AUTHORS_STEPS / AUTHORS_WINDOW
"""Rate factor of the paced all-codes update (``goals.pace_to_authors``): the authors' 2 steps
shared by the 16 window codes, each pair of codes taking both steps at 2/16 of the rate."""


def _seed32(seed: int) -> int:
    """A 32-bit seed for MiniSom's RandomState (which rejects larger ones) from any non-negative int."""
    return int(np.random.SeedSequence(int(seed)).generate_state(1, np.uint32)[0])


class GoalSOM:
    """grid × grid goals in code space (default 3 × 3 × 32), seeded.

    ``seed``: any non-negative int; the same seed gives the same initial goals and the same
    pretraining. Codes are float arrays (n, code_size), nominally in (0, 1).
    """

    def __init__(self, config: GoalsConfig, code_size: int, seed: int) -> None:
        self.config = config
        self.code_size = int(code_size)
        self.grid = int(config.grid)
        self.seed = int(seed)
        # the paced all-codes update; the authors' two-sample quirk takes precedence
        self.paced = bool(config.pace_to_authors and not config.authors_two_sample_update)
        rate = config.learning_rate / config.learning_rate_divisor
        self.som = MiniSom(self.grid, self.grid, self.code_size,
                           sigma=config.sigma * AUTHORS_SIGMA_SCALE,
                           learning_rate=rate * PACE_TO_AUTHORS if self.paced else rate,
                           random_seed=_seed32(seed))
        init = np.random.default_rng(np.random.SeedSequence([self.seed, 1])).random(
            (self.grid, self.grid, self.code_size))
        self.som.get_weights()[...] = init
        self.pretrained = False

    @property
    def goals(self) -> np.ndarray:
        """(grid², code_size) float64 copy of the goals; row g = neuron (g // grid, g % grid)."""
        return self.som.get_weights().reshape(self.grid * self.grid, self.code_size).copy()

    def winners(self, codes: np.ndarray) -> np.ndarray:
        """(n,) int64 goal index of the nearest goal (Euclidean) to each code."""
        codes = self._check(codes)
        return np.array([self._index(self.som.winner(x)) for x in codes], dtype=np.int64)

    def update(self, codes: np.ndarray) -> None:
        """Online learning from ``codes`` (n, code_size), in order; a no-op for fixed goals.

        Paced (default), full-rate or the authors' two-sample update, as the module docstring says.
        """
        if self.config.fixed:
            return
        codes = self._check(codes)
        if self.config.authors_two_sample_update:
            # train_batch(codes, num_iteration=2): samples 0 and 1 at t = 0, 1; T = len(window) (AC §5.2)
            for t, x in enumerate(codes[:AUTHORS_STEPS]):
                self.som.update(x, self.som.winner(x), t, AUTHORS_MAX_ITERATION)
            return
        if self.paced:
            # every pair (2j, 2j + 1) takes the authors' steps t = 0, 1, at PACE_TO_AUTHORS of the rate
            for i, x in enumerate(codes):
                self.som.update(x, self.som.winner(x), i % AUTHORS_STEPS, AUTHORS_MAX_ITERATION)
            return
        for x in codes:
            self.som.update(x, self.som.winner(x), 0, 1)

    def pretrain(self, codes: np.ndarray) -> None:
        """Fixed goals (AC §5.3): init from grid² random rows of ``codes``, then
        ``pretrain_iterations`` single-sample updates at lr ``learning_rate``, σ ``sigma``."""
        codes = self._check(codes)
        if len(codes) == 0:
            raise ValueError("pretrain needs at least one code")
        som = MiniSom(self.grid, self.grid, self.code_size, sigma=self.config.sigma * AUTHORS_SIGMA_SCALE,
                      learning_rate=self.config.learning_rate, random_seed=_seed32(self.seed))
        som.random_weights_init(codes)
        som.train_random(codes, self.config.pretrain_iterations)
        self.som.get_weights()[...] = som.get_weights()
        self.pretrained = True

    def state(self) -> dict:
        """Goal weights (a copy) and whether they were pretrained."""
        return {"weights": self.som.get_weights().copy(), "pretrained": self.pretrained}

    def restore(self, state: dict) -> None:
        """Load a :meth:`state` dict of the same grid and code size."""
        weights = np.asarray(state["weights"])
        if weights.shape != self.som.get_weights().shape:
            raise ValueError(f"goal SOM state has shape {weights.shape}, expected {self.som.get_weights().shape}")
        self.som.get_weights()[...] = weights
        self.pretrained = bool(state["pretrained"])

    def _index(self, winner: tuple) -> int:
        return int(winner[0]) * self.grid + int(winner[1])

    def _check(self, codes: np.ndarray) -> np.ndarray:
        codes = np.asarray(codes, dtype=np.float64)
        if codes.ndim != 2 or codes.shape[1] != self.code_size:
            raise ValueError(f"codes must have shape (n, {self.code_size}), not {codes.shape}")
        return codes
