"""A grid's records: ``grid.json`` (every run's status, error and wall time, every session), the lock that keeps
one driver to a grid folder, and the check that a grid folder is resumed with the settings it was made with.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Iterator

import yaml

from pemj.common.config import config_from_dict, config_to_dict
from pemj.common.errors import PemjError
from pemj.common.files import (
    atomic_write_text,
    prepare_folder,
)
from pemj.experiment.grid.plan import RunSpec
from pemj.experiment.runlog import RunLock, RunLog

GRID_FILE = "grid.json"


def record_driver(spec: RunSpec, folder: Path) -> dict[str, Any] | None:
    """Make the run's run.json say what the grid's driver would: ``command`` the grid's command (the worker's own,
    where it differs, as ``worker_command``), and ``cae.cae_file`` the CAE's path in the driver's cache (the
    node's as ``cae.cae_file_on_node``); returns the updated run.json, or None where nothing changed."""
    from pemj.common.cache import cache_path

    log = RunLog(folder)
    try:
        info = log.read_info()
    except PemjError:
        return None
    changes: dict[str, Any] = {}
    if spec.command and info.get("command") != spec.command:
        changes.update(command=spec.command, worker_command=info.get("command"))
    cae = dict(info.get("cae") or {})
    local = str(cache_path())
    if spec.driver_cache and local != spec.driver_cache and str(cae.get("cae_file") or "").startswith(local):
        cae.update(cae_file=spec.driver_cache + cae["cae_file"][len(local):], cae_file_on_node=cae["cae_file"])
        changes["cae"] = cae
    return log.update_info(**changes) if changes else None


def _describe(spec: RunSpec) -> dict[str, Any]:
    """The spec as grid.json shows it (the resolved config is in each run's config.yaml)."""
    description = asdict(spec)
    description.pop("resolved")
    return description


class GridRecord:
    """grid.json: the plan and every run's outcome, rewritten atomically after each change.

    ``runs`` is this session's plan; a run an earlier session of the folder planned and this one does not (a grid
    of fewer configs or seeds into the same folder) keeps its record under ``other_runs``, unchanged, and returns
    to ``runs`` when a later plan holds it again.

    ``sessions`` counts the times the grid was started; ``session_history`` keeps each finished
    session's wall time and the sum of its runs' wall times (its parallel efficiency), and the
    top-level ``wall_s`` and ``run_wall_s_sum`` repeat the latest session's.
    """

    def __init__(self, out: Path, specs: list[RunSpec], backend: str, workers: int) -> None:
        self.path = out / GRID_FILE
        previous = json.loads(self.path.read_text()) if self.path.is_file() else {}
        history = list(previous.get("session_history", []))
        known = {**previous.get("other_runs", {}), **previous.get("runs", {})}
        planned = {spec.name for spec in specs}
        if not history and "wall_s" in previous:
            history.append({key: previous.get(key) for key in ("started", "backend", "workers", "wall_s",
                                                             "run_wall_s_sum")})
        self.data = {
            "backend": backend,
            "workers": workers,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "sessions": previous.get("sessions", 0) + 1,
            "session_history": history,
            "runs": {spec.name: {**known.get(spec.name, {}), "spec": _describe(spec)} for spec in specs},
        }
        others = {name: run for name, run in known.items() if name not in planned}
        if others:
            self.data["other_runs"] = others
        self.write()

    def update(self, name: str, **fields: Any) -> None:
        self.data["runs"][name].update(fields)
        self.write()

    def finish(self, wall_s: float, interrupted: bool = False) -> None:
        """Close this session's record; ``interrupted``: it ended early (Ctrl-C, an error), and its runs'
        times count only the runs that finished."""
        ran = [run for run in self.data["runs"].values() if run.get("ran_this_session")]
        self.data["wall_s"] = round(wall_s, 3)
        self.data["run_wall_s_sum"] = round(sum(run.get("wall_s", 0.0) or 0.0 for run in ran), 3)
        self.data["session_history"].append({
            "started": self.data["started"], "backend": self.data["backend"], "workers": self.data["workers"],
            "wall_s": self.data["wall_s"], "run_wall_s_sum": self.data["run_wall_s_sum"], "runs": len(ran),
            "interrupted": interrupted})
        self.write()

    def write(self) -> None:
        atomic_write_text(self.path, json.dumps(self.data, indent=2) + "\n")


GRID_LOCK_FILE = ".grid.lock"
"""The grid folder's lock (a :class:`~pemj.experiment.runlog.RunLock` of its own name): one driver per grid folder."""


@contextlib.contextmanager
def _grid_lock(out: Path) -> Iterator[None]:
    """Make the grid folder and hold its lock while the grid runs: a second grid on the same folder is refused
    in one line before it writes anything (grid.json is one driver's)."""
    prepare_folder(out, "--out")
    with RunLock(out, GRID_LOCK_FILE, "another pemj grid"):
        yield


def _flat_settings(resolved: dict[str, Any]) -> dict[str, Any]:
    """``{"section.key": value}`` of a resolved config, without ``run.seed`` (the one key a grid varies), with
    ``cae.device: auto`` resolved to the device it means on this machine (``cpu`` here, a run.json's
    ``cae.encode_device``), so that ``auto`` and a legacy ``cpu`` agree where they run the same."""
    settings = {f"{section}.{key}": value for section, values in resolved.items() for key, value in values.items()
                if (section, key) != ("run", "seed")}
    if settings.get("cae.device") == "auto":
        from pemj.learning.cae import resolve_device

        settings["cae.device"] = resolve_device("auto").type
    return settings


def check_coherent(specs: list[RunSpec], out: Path) -> None:
    """Refuse a grid whose resolved config differs, in anything but the seed, from a run already in ``out``: a run
    it would start, from a run of the same experiment there (finished or partial), and a run it would resume or
    skip, from that run's own. Otherwise a grid begun before a new config key existed, continued by a pemj whose
    default for it differs, would mix two kinds of runs silently; and one given other settings for runs that are
    there (``--iterations 100`` on runs of 60) would skip or resume them as they were and say the new settings ran."""
    existing: dict[str, tuple[str, dict[str, Any]]] = {}
    known: dict[str, dict[str, Any]] = {}
    for spec in specs:
        log = RunLog(out / spec.folder)
        if log.phase() == "new":
            continue
        config = config_from_dict(log.read_config(), str(out / spec.folder / "config.yaml"))
        settings = _flat_settings(config_to_dict(config))
        existing.setdefault(spec.experiment, (spec.folder, settings))
        known[spec.name] = settings
    for spec in specs:
        if spec.experiment in existing and spec.name not in known:
            folder, before = existing[spec.experiment]
            _refuse_other_settings(out, spec, before, f"{out / spec.folder} would not match {out / folder}, which "
                                                      "ran with other settings")
    for spec in specs:
        if spec.name in known:
            _refuse_other_settings(out, spec, known[spec.name],
                                   f"{out / spec.folder} ran with other settings than this grid's")


def _refuse_other_settings(out: Path, spec: RunSpec, before: dict[str, Any], what: str) -> None:
    """A one-line PemjError (``what``, the first three settings that differ and the ``--set`` that continues the
    grid as it began) if ``spec``'s settings differ from ``before``."""
    now = _flat_settings(spec.resolved)
    changed = sorted(key for key in set(before) | set(now) if before.get(key) != now.get(key))
    if changed:
        shown = ", ".join(f"{key}={before.get(key)!r} there, {now.get(key)!r} now" for key in changed[:3])
        fix = " ".join(f"--set {key}={_yaml_value(before.get(key))}" for key in changed[:3])
        raise PemjError(f"{what} ({shown}{', ...' if len(changed) > 3 else ''}); add {fix} to continue the grid as "
                        "it began, or pass another --out")


def _yaml_value(value: Any) -> str:
    """``value`` as ``--set`` takes it (YAML: false, 0.5, [32, 320])."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()
