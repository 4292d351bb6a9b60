"""One run seed → one :class:`numpy.random.SeedSequence` → named, independent streams.

Every consumer of randomness gets its own stream, spawned by name, so adding a consumer
never shifts the draws of another and a run is reproducible bit for bit from its seed
(dm_control's ``Task(random=...)``, Gymnasium's ``utils/seeding``). Torch generators are
seeded from the same tree through :meth:`Seeds.torch_seed`, so torch is never seeded globally.
"""

from __future__ import annotations

import hashlib

import numpy as np

STREAMS = ("command", "goals", "som", "memory", "monitor", "models", "sim")
"""The named streams of a run. Order is irrelevant: each name is hashed into its own key."""


def _name_key(name: str) -> int:
    """A stable 32-bit integer for a stream name (Python's ``hash`` is salted per process)."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")


class Seeds:
    """Named generators derived from one integer seed.

    >>> Seeds(0).generator("memory").random() == Seeds(0).generator("memory").random()
    True
    """

    def __init__(self, seed: int) -> None:
        if seed < 0:
            raise ValueError(f"seed must be a non-negative integer, not {seed}")
        self.seed = int(seed)

    def sequence(self, name: str) -> np.random.SeedSequence:
        """The SeedSequence of stream ``name``: (run seed, name key) as entropy."""
        return np.random.SeedSequence([self.seed, _name_key(name)])

    def generator(self, name: str) -> np.random.Generator:
        """A fresh PCG64 generator for stream ``name``; the same name always gives the same draws."""
        return np.random.Generator(np.random.PCG64(self.sequence(name)))

    def torch_seed(self, name: str) -> int:
        """A 63-bit integer to seed a ``torch.Generator`` for stream ``name``."""
        return int(self.sequence(name).generate_state(1, np.uint64)[0]) >> 1
