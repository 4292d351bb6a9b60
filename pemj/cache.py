"""Where pemj keeps what it builds once and reuses: datasets and pretrained CAEs.

``$PEMJ_CACHE`` if set, else ``~/.cache/pemj``. Files in it are named by what they were made
from (scene hash, grid, seed, architecture...), so a changed scene never reuses a stale file,
and two processes that build the same file at once both end with a complete one (each writes
a temporary file and renames it).
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "PEMJ_CACHE"
DEFAULT_CACHE = Path("~/.cache/pemj")


def cache_dir() -> Path:
    """The cache folder, created if missing."""
    from pemj.files import prepare_folder

    folder = Path(os.environ.get(CACHE_ENV, str(DEFAULT_CACHE))).expanduser()
    prepare_folder(folder, f"the cache folder (${CACHE_ENV})" if CACHE_ENV in os.environ else "the cache folder")
    return folder
