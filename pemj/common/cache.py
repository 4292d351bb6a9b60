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


def cache_path() -> Path:
    """Where the cache folder is (``$PEMJ_CACHE``, or ``~/.cache/pemj``), without creating it."""
    given = os.environ.get(CACHE_ENV, "").strip()
    return Path(given or str(DEFAULT_CACHE)).expanduser()


def cache_dir() -> Path:
    """The cache folder, created if missing. ``$PEMJ_CACHE`` set but empty counts as unset. A folder that exists
    but is read-only (a complete shared cache) is returned as it is: only a write into it fails, naming it."""
    from pemj.common.files import prepare_folder

    given = os.environ.get(CACHE_ENV, "").strip()
    folder = cache_path()
    what = f"the cache folder (${CACHE_ENV})" if given else "the cache folder"
    if folder.is_dir():
        return folder
    prepare_folder(folder, what)
    return folder
