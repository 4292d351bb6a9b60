"""The goal SOM: a grid × grid MiniSom over code space; each neuron's weight vector is a goal (OC §4).

Used through MiniSom's public API only (``MiniSom``, ``winner``, ``update``,
``random_weights_init``, ``train_random``, ``get_weights``); nothing is copied or patched.
``get_weights()`` returns MiniSom's live weight array, so the uniform initialisation and
:meth:`GoalSOM.restore` write into that array in place.

* **Moving goals** (``goals.fixed = false``, OC §4.1): weights start uniform in [0, 1)^32 (the
  authors' vendored MiniSom; upstream initialises in [−1, 1) and normalises), learning rate
  0.5 / 2000 = 2.5e-4, σ = 0.5. :meth:`GoalSOM.update` learns online from every code it is given,
  one MiniSom ``update`` each at t = 0 (the authors' schedule restarts at every call, so there is
  no decay to keep). ``goals.authors_two_sample_update`` instead reproduces the authors'
  ``train_batch(codes, 2)`` quirk: only the two oldest codes, at t = 0 and t = 1 with T = 16
  (OC §4.1, §10.9).
* **Fixed goals** (``goals.fixed = true``, OC §4.2): :meth:`GoalSOM.pretrain` initialises from 9
  random data codes and makes 100 single-sample updates (lr 0.5, σ 0.5, decay T = 50); the goals
  never change afterwards.

Neighbourhood: the authors' MiniSom uses exp(−d²/(2πσ²)); MiniSom 2.3 uses exp(−d²/(2σ²)).
pemj passes σ·√π to MiniSom, which gives the authors' numbers exactly (factor 0.529 at grid
distance 1 for σ = 0.5).

Goal index g = gx · grid + gy (OC §4).
"""

from __future__ import annotations

import math

import numpy as np
from minisom import MiniSom

from pemj.config import GoalsConfig

AUTHORS_SIGMA_SCALE = math.sqrt(math.pi)
"""MiniSom 2.3's Gaussian uses 2σ²; the authors' vendored copy 2πσ² (OC §4.1): σ_minisom = σ·√π."""
AUTHORS_WINDOW = 16
"""The authors' online SOM batch is the 16-sample window; train_batch(·, 2) gives T = 16 (OC §4.1)."""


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
        self.som = MiniSom(self.grid, self.grid, self.code_size,
                           sigma=config.sigma * AUTHORS_SIGMA_SCALE,
                           learning_rate=config.learning_rate / config.learning_rate_divisor,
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
        """Online learning from ``codes`` (n, code_size), in order; a no-op for fixed goals."""
        if self.config.fixed:
            return
        codes = self._check(codes)
        if self.config.authors_two_sample_update:
            # train_batch(codes, num_iteration=2): samples 0 and 1 at t = 0, 1; T = len(window) (OC §4.1)
            max_iteration = 2 * AUTHORS_WINDOW
            for t, x in enumerate(codes[:2]):
                self.som.update(x, self.som.winner(x), t, max_iteration)
            return
        for x in codes:
            self.som.update(x, self.som.winner(x), 0, 1)

    def pretrain(self, codes: np.ndarray) -> None:
        """Fixed goals (OC §4.2): init from grid² random rows of ``codes``, then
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
