"""Where the shipped MJCF files are, in a checkout and after ``pip install .``."""

from __future__ import annotations

import hashlib
from importlib import resources
from xml.etree import ElementTree
from pathlib import Path


def mjcf_dir() -> Path:
    """Return the folder that holds ``gantry.xml`` and ``scene.xml``."""
    return Path(str(resources.files("pemj.mjcf")))


def shipped_data_dir() -> Path:
    """The folder of the files that ship with pemj beside its code (``pemj/data``: CAE weights, test-set files)."""
    return Path(__file__).resolve().parents[1] / "data"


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


def scene_files(scene: Path) -> list[Path]:
    """The scene file, every MJCF file it includes (recursively) and every asset file they name.

    MuJoCo resolves ``file`` attributes against the main model file's folder, and so does this.
    A named file that does not exist is left out (MuJoCo's compiler reports it when loading).
    """
    folder = scene.parent
    found: list[Path] = []
    pending = [scene]
    while pending:
        path = pending.pop()
        if path in found or not path.is_file():
            continue
        found.append(path)
        if path.suffix != ".xml":
            continue
        try:
            root = ElementTree.parse(path).getroot()
        except ElementTree.ParseError:
            continue
        for element in root.iter():
            name = element.get("file")
            if name:
                pending.append((folder / name).resolve())
    return found


def scene_hash(scene: Path) -> str:
    """SHA-256 (hex, 16 chars) over the relative names and bytes of :func:`scene_files`, in name order.

    For a scene that uses every ``.xml``/``.png`` of its folder this equals :func:`tree_hash` of the
    folder (the first version's definition), so adding another scene beside it changes no hash.
    """
    folder = scene.parent.resolve()
    files = scene_files(scene.resolve())
    digest = hashlib.sha256()
    for path in sorted(files, key=lambda p: _relative(p, folder)):
        digest.update(_relative(path, folder).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _relative(path: Path, folder: Path) -> str:
    try:
        return path.relative_to(folder).as_posix()
    except ValueError:
        return path.as_posix()
