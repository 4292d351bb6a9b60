"""Episodic memory of (motor, code) pairs (AC §4); numpy only.

Capacity 1000. Every offered sample enters with probability p = 0.01 while the memory is not
full; once full, a uniformly random slot is drawn and overwritten with probability p. At most
one slot changes per offered sample. The authors offer every trajectory sample, one per mm.

**Decide before encoding.** The loop renders and encodes only the frames it needs, so the
memory decides which samples it takes before their codes exist: :meth:`EpisodicMemory.plan`
returns ``(sample_index, slot)`` pairs for n offered samples, then :meth:`EpisodicMemory.write`
stores each chosen sample once encoded. Each offered sample consumes exactly two uniform
doubles from the generator, (u_accept, u_slot): accepted if u_accept < p, slot ⌊u_slot ·
capacity⌋ when full. :meth:`plan` draws them for the whole move at once; :meth:`offer` is the
same rule one sample at a time and consumes the same draws in the same order.

**Fill rate vs the authors.** The authors' simulator offers max(|Δx|, |Δy|) + 1 samples per move
(Bresenham, one per mm of the major axis, AC §2.3). pemj's simulator samples every
``sim.sample_spacing_mm`` (1 mm) of travelled path, so an axis-aligned move gives the same count
and a diagonal one up to √2 more; over uniformly distributed directions the mean ratio is
(4/π)·asinh(1) ≈ 1.12. pemj keeps p = 0.01 per offered sample, so its memory fills about 12 %
faster than the authors' (full after ≈ 1000 / (0.01 · samples per move) iterations either way);
``memory.offer_probability = 0.0089`` matches the authors' mean rate if wanted.
"""

from __future__ import annotations

import numpy as np

from pemj.common.config import MemoryConfig

MOTOR_SIZE = 2
"""The gantry's motor dimensions (normalised x, y): the default N; a body gives its own."""
DRAWS_PER_OFFER = 2
"""Uniform doubles each offered sample consumes: (u_accept, u_slot)."""


class EpisodicMemory:
    """(motor, code) pairs with random-replacement updates; reproducible from ``rng``."""

    def __init__(self, config: MemoryConfig, rng: np.random.Generator, code_size: int = 32,
                 motor_size: int = MOTOR_SIZE) -> None:
        self.config = config
        self.capacity = int(config.capacity)
        self.probability = float(config.offer_probability)
        self.rng = rng
        self.code_size = int(code_size)
        self.motor_size = int(motor_size)
        self._motor = np.zeros((self.capacity, self.motor_size), dtype=np.float64)
        self._codes = np.zeros((self.capacity, self.code_size), dtype=np.float32)
        self._size = 0

    def __len__(self) -> int:
        """Slots filled (or planned to be filled), 0..capacity."""
        return self._size

    @property
    def full(self) -> bool:
        return self._size >= self.capacity

    @property
    def motor(self) -> np.ndarray:
        """(len, N) float64 view of the stored normalised motor positions."""
        return self._motor[:self._size]

    @property
    def codes(self) -> np.ndarray:
        """(len, code_size) float32 view of the stored codes."""
        return self._codes[:self._size]

    def plan(self, n_offered: int) -> list[tuple[int, int]]:
        """Decide for ``n_offered`` samples of one move which enter and where.

        Returns ``(sample_index, slot)`` pairs in offer order (a slot may repeat once full: the
        later write wins, as sequential offers would). Slots filled by the plan count in
        ``len`` at once; write every planned pair with :meth:`write` before the next plan.
        """
        n = int(n_offered)
        if n <= 0:
            return []
        draws = self.rng.random((n, DRAWS_PER_OFFER))
        accepted = np.flatnonzero(draws[:, 0] < self.probability)
        free = self.capacity - self._size
        filling, replacing = accepted[:free], accepted[free:]
        slots = list(range(self._size, self._size + len(filling)))
        self._size += len(filling)
        replaced = np.minimum((draws[replacing, 1] * self.capacity).astype(np.int64), self.capacity - 1)
        pairs = [(int(i), s) for i, s in zip(filling, slots)]
        pairs += [(int(i), int(s)) for i, s in zip(replacing, replaced)]
        return pairs

    def offer(self, motor: np.ndarray, code: np.ndarray) -> int | None:
        """Offer one sample now (same rule and draws as :meth:`plan`); returns its slot or None."""
        pairs = self.plan(1)
        if not pairs:
            return None
        slot = pairs[0][1]
        self.write(slot, motor, code)
        return slot

    def write(self, slot: int, motor: np.ndarray, code: np.ndarray) -> None:
        """Store one pair: ``motor`` (N,) normalised, ``code`` (code_size,) in slot ``slot``."""
        if not 0 <= slot < self._size:
            raise IndexError(f"slot {slot} is not a planned slot (memory holds {self._size})")
        self._motor[slot] = motor
        self._codes[slot] = code

    def state(self) -> dict:
        """Contents (copies), size and generator state, for bit-identical resume."""
        return {"motor": self.motor.copy(), "codes": self.codes.copy(), "size": self._size,
                "rng": self.rng.bit_generator.state}

    def restore(self, state: dict) -> None:
        """Load a :meth:`state` dict from a memory of the same capacity and code size."""
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"memory state holds {size} pairs, capacity is {self.capacity}")
        self._motor[:] = 0.0
        self._codes[:] = 0.0
        self._motor[:size] = state["motor"]
        self._codes[:size] = state["codes"]
        self._size = size
        self.rng.bit_generator.state = state["rng"]
