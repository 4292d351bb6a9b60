"""Merge a grid of reruns made with the competence evaluation into the committed run folders (issue 36).

Each rerun of a committed run must reproduce its committed metrics byte for byte in every column the committed
run has (the paper grid's runs predate the three look-point columns: 43 columns against 46). For a rerun that
does, the committed metrics.csv.gz and run.json are kept, and the rerun's competence.csv.gz and
competence_goals.npz are added beside them; for a run with no committed counterpart (a method new on a body) the
rerun's folder is copied whole, less its checkpoint. A rerun that differs is not merged and is named.

competence_goals.npz gains the goals' look points and the trivial policies' errors from the body's cached goal set
where the rerun's pemj did not write them yet (the same arrays a later pemj writes), so the report can draw its
desk maps; the committed config.yaml gains the rerun's ``evaluation`` section (appended), so that ``pemj verify``
reruns the competence rows too. Writes a record of every comparison to --record (JSON).

    python tools/merge_reruns.py --reruns /work/grids/gantry --record results/competence/gantry-reruns.json \\
        exp0=results/grid/exp0 exp4=results/grid/exp4 random_motor=results/baselines/random_motor ...
"""

from __future__ import annotations

import argparse
import gzip
import io
import json
import shutil
import sys
from pathlib import Path

import pemj  # noqa: F401  (first: pemj pins the numerical kernels before NumPy loads; pemj.common.numerics)
import numpy as np


def compare(committed: Path, rerun: Path) -> dict:
    """Compare the committed run's metrics with the rerun's in the committed run's columns, as text
    (:func:`pemj.experiment.verify.compare_metrics`, which reads a run recorded before columns were added on its
    own)."""
    from pemj.common.errors import PemjError
    from pemj.experiment.verify import _metrics_text, compare_metrics

    header, ours = _metrics_text(committed)
    their_header, theirs = _metrics_text(rerun)
    if len(ours) != len(theirs):
        return {"identical": False, "why": f"{len(ours)} rows against the rerun's {len(theirs)}"}
    try:
        identical, first, _ = compare_metrics(committed, rerun, len(ours))
    except PemjError as error:
        return {"identical": False, "why": str(error)}
    if not identical:
        row, column, a, b = first
        return {"identical": False, "why": f"row {row}, column {column}: {a} against {b}"}
    return {"identical": True, "rows": len(ours), "columns_compared": len(header),
            "columns_of_rerun": len(their_header), "same_file_bytes": _bytes(committed) == _bytes(rerun)}


def _bytes(folder: Path) -> bytes:
    from pemj.experiment.runlog import RunLog

    path = RunLog(folder).metrics_path()
    return gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()


def _goal_arrays(rerun: Path) -> dict[str, np.ndarray]:
    """The goals' look points and the trivial policies' errors, from the body's cached goal set."""
    from pemj.common.config import config_from_dict
    from pemj.world.outcome_goals import cache_path, load_test_goals
    from pemj.experiment.runlog import RunLog

    config = config_from_dict(RunLog(rerun).read_config())
    if config.sim.world != "gantry":
        raise SystemExit("only runs of the gantry world are merged by this script")
    from pemj.world.sources import resolve_world

    goals = load_test_goals(cache_path(config, resolve_world(config).scene_hash))
    return {"goal_look_mm": goals.look_mm, **{f"baseline_{name}_mm": np.float64(value)
                                              for name, value in goals.baseline_mm.items()}}


def _evaluation_settings(rerun: Path, target: Path) -> None:
    """Append the rerun's ``evaluation`` section to the committed run's config.yaml when it has none, so that the
    folder's config says how its competence rows were made and ``pemj verify`` reruns them too (a config without the
    section reads as a run without the evaluation). The rest of the file is kept byte for byte; the metrics do not
    depend on the section."""
    import yaml

    config = target / "config.yaml"
    if "evaluation" in (yaml.safe_load(config.read_text()) or {}):
        return
    section = yaml.safe_load((rerun / "config.yaml").read_text())["evaluation"]
    with open(config, "a") as handle:
        handle.write(yaml.safe_dump({"evaluation": section}, sort_keys=False))


def _competence_files(rerun: Path, target: Path) -> None:
    from pemj.experiment.competence import COMPETENCE_FILE, COMPETENCE_GZ_FILE, PER_GOAL_FILE

    source = rerun / COMPETENCE_GZ_FILE
    data = source.read_bytes() if source.is_file() else gzip.compress((rerun / COMPETENCE_FILE).read_bytes(),
                                                                      compresslevel=9, mtime=0)
    (target / COMPETENCE_GZ_FILE).write_bytes(data)
    with np.load(rerun / PER_GOAL_FILE) as stored:
        arrays = {name: stored[name] for name in stored.files}
    if "goal_look_mm" not in arrays:
        arrays.update(_goal_arrays(rerun))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    (target / PER_GOAL_FILE).write_bytes(buffer.getvalue())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reruns", required=True, type=Path)
    parser.add_argument("--record", required=True, type=Path)
    parser.add_argument("mapping", nargs="+", help="EXPERIMENT=COMMITTED_FOLDER")
    args = parser.parse_args()
    targets = dict(item.split("=", 1) for item in args.mapping)
    record = json.loads(args.record.read_text()) if args.record.is_file() else {}
    for run_json in sorted(args.reruns.glob("*/seed*/run.json")):
        rerun = run_json.parent
        info = json.loads(run_json.read_text())
        experiment = rerun.parent.name
        if info.get("status") != "finished" or experiment not in targets:
            continue
        target = Path(targets[experiment]) / rerun.name
        key = f"{experiment}/{rerun.name}"
        if key in record and (target / "run.json").is_file():
            continue  # merged before (a new run's folder is the rerun's own: comparing it with itself proves nothing)
        timings = info.get("timings_s", {})
        share = timings.get("competence", 0.0) / max(sum(timings.values()), 1e-9)
        entry = {"target": str(target), "rerun_cpu": (info.get("numerics") or {}).get("cpu", {}).get("model"),
                 "rerun_timings_s": timings, "competence_share_of_loop": round(share, 4)}
        if (target / "run.json").is_file():
            entry.update(compare(target, rerun))
            if entry["identical"]:
                _competence_files(rerun, target)
                _evaluation_settings(rerun, target)
        else:
            target.mkdir(parents=True)
            for item in rerun.iterdir():
                if item.name not in ("checkpoint.npz", ".lock") and not item.name.endswith(".crash.log"):
                    shutil.copy2(item, target / item.name)
            _competence_files(rerun, target)
            for name in ("competence.csv",):
                (target / name).unlink(missing_ok=True)
            entry.update({"identical": None, "why": "new run: no committed counterpart"})
        record[key] = entry
        print(f"{key}: {'reproduced' if entry['identical'] else entry.get('why')}")
    args.record.parent.mkdir(parents=True, exist_ok=True)
    args.record.write_text(json.dumps(dict(sorted(record.items())), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
