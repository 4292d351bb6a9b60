"""Where the shipped MJCF files are, in a checkout and after ``pip install .``."""

from __future__ import annotations

import hashlib
from importlib import resources
from pathlib import Path


def mjcf_dir() -> Path:
    """Return the folder that holds ``gantry.xml`` and ``scene.xml``."""
    return Path(str(resources.files("pemj.mjcf")))


def scene_path(name: str = "scene.xml") -> Path:
    """Resolve a scene: an existing path as given, else a file name inside :func:`mjcf_dir`."""
    candidate = Path(name).expanduser()
    if candidate.is_file():
        return candidate.resolve()
    return mjcf_dir() / name


def tree_hash(folder: Path, suffixes: tuple[str, ...] = (".xml", ".png")) -> str:
    """SHA-256 over the names and bytes of the scene files in ``folder`` (hex, 16 chars).

    The scene hash identifies which world a dataset or a CAE was made from.
    """
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.suffix in suffixes and p.is_file()):
        digest.update(path.relative_to(folder).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]
