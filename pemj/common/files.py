"""File-system helpers: atomic writes, atomic folder swaps, and folders checked before work starts.

A file that a kill must never leave half-written is written by :func:`atomic_writer`: the content
goes to a uniquely named temporary file beside the target (so two processes writing
the same file at once never share one), is flushed to disk, and is renamed over the target in
one step: a reader sees the old file or the new one, never a part.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator

from pemj.common.errors import PemjError

FILE_MODE = 0o644
"""Permissions of a written file (mkstemp's 0600 would hide results from other users)."""


@contextlib.contextmanager
def atomic_writer(path: str | Path, prefix: str | None = None) -> Iterator[BinaryIO]:
    """A binary stream whose content replaces ``path`` when the ``with`` block ends without error.

    The parent folder must exist. On an error (or a kill) the target is left as it was and the
    temporary file is removed (after a kill, a hidden ``.<name>.*.tmp`` may remain beside it); an OS error
    names ``path`` (:func:`naming`).
    ``prefix``: the temporary file's name starts with it instead of ``.<name>.``, for folders whose
    readers take files by name (TensorBoard reads every ``*tfevents*``).
    """
    path = Path(path)
    handle, tmp = tempfile.mkstemp(prefix=prefix or f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except OSError as error:
        Path(tmp).unlink(missing_ok=True)
        raise naming(error, path) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def naming(error: OSError, path: str | Path) -> OSError:
    """``error`` with ``path`` as its file where the OS gave none (a full disk refuses a write or an fsync on an
    open file, whose error names no file), so that the message can say which file could not be written."""
    if error.filename is None:
        error.filename = str(path)
    return error


def mount_point(path: str | Path) -> Path:
    """The mount point of the file system that holds ``path`` (or its nearest existing parent)."""
    folder = Path(path).resolve()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    while not os.path.ismount(folder) and folder != folder.parent:
        folder = folder.parent
    return folder


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically (:func:`atomic_writer`)."""
    with atomic_writer(path) as stream:
        stream.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Replace ``path`` by ``text``, UTF-8, atomically (:func:`atomic_writer`)."""
    atomic_write_bytes(path, text.encode())


def staging_folder(folder: Path) -> Path:
    """Where :func:`swap_in_folder` expects the new content of ``folder`` to be built."""
    return folder.with_name(f".{folder.name}.incoming")


def _previous_folder(folder: Path) -> Path:
    return folder.with_name(f".{folder.name}.previous")


def recover_folder_swap(folder: Path) -> None:
    """Undo a :func:`swap_in_folder` killed between its two renames, and drop leftover staging."""
    staging, previous = staging_folder(folder), _previous_folder(folder)
    if not folder.exists() and previous.is_dir():
        previous.rename(folder)
    for stale in (staging, previous):
        if stale.exists():
            shutil.rmtree(stale)


def swap_in_folder(folder: Path) -> None:
    """Replace ``folder`` by its finished :func:`staging_folder`, so a reader or a kill never sees a mix.

    Two renames: the old folder aside, the staging folder in. A kill between them leaves the old
    folder aside, which :func:`recover_folder_swap` puts back.
    """
    previous = _previous_folder(folder)
    if previous.exists():
        shutil.rmtree(previous)
    if folder.exists():
        folder.rename(previous)
    staging_folder(folder).rename(folder)
    if previous.exists():
        shutil.rmtree(previous)


def prepare_folder(folder: str | Path, what: str = "--out") -> bool:
    """Make sure ``folder`` can be written into: create it (and its parents) if missing; True if created here.

    A one-line :class:`PemjError` naming ``what`` (the option or variable that gave the folder) when it,
    or a folder above it, is a file, or when it cannot be created or written.
    """
    folder = Path(folder).expanduser()
    if folder.exists() and not folder.is_dir():
        raise PemjError(f"{what} {folder} is a file, not a folder; pass a folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise PemjError(f"cannot create {what} {folder}: a folder above it is a file; pass another folder") from None
    except OSError as error:
        raise PemjError(f"cannot create {what} {folder} ({error.strerror or type(error).__name__}); "
                        "pass a folder you can write to") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PemjError(f"{what} {folder} is not writable; pass a folder you can write to")
    return created


def check_can_create(path: str | Path, what: str, kind: str = "folder") -> None:
    """Fail early, creating nothing, if ``path`` (a ``kind``: "folder" or "file") could not be written later:
    it exists as the other kind, a folder above it is a file, or the nearest existing folder is read-only."""
    path = Path(path).expanduser()
    if path.exists():
        if kind == "folder" and not path.is_dir():
            raise PemjError(f"{what} {path} is a file, not a folder; pass a folder")
        if kind == "file" and path.is_dir():
            raise PemjError(f"{what} {path} is a folder, not a file; pass a file name")
    parent = path if kind == "folder" and path.exists() else path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise PemjError(f"{what} {path} lies under {parent}, which is a file; pass another path")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PemjError(f"{what} {path}: {parent} is not writable; pass a path you can write to")
