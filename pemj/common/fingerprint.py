"""What names a dataset's contents: the SHA-256 of its frames and test indices.

A CAE is cached under the fingerprint of the data it was trained on, and a run's reference levels and a look-up
world's test goals under it too (:func:`pemj.learning.cae.dataset_fingerprint`). A test-set file
(:func:`pemj.world.dataset.test_set_only`) holds the test rows of a scan and records the whole scan's fingerprint,
so that it finds the same CAE.
"""

from __future__ import annotations

import hashlib

import numpy as np


def frames_fingerprint(frames: np.ndarray, test_indices: np.ndarray) -> str:
    """SHA-256 (16 hex) of ``frames`` (n, 64, 64) uint8 and ``test_indices`` (k,) as int64, in that order."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(frames).tobytes())
    digest.update(np.ascontiguousarray(test_indices, dtype=np.int64).tobytes())
    return digest.hexdigest()[:16]
