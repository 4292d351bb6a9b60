"""The pemj command line: run, plot, grid, report, verify, dataset, train-cae, diagnose, config, bench.

Each sub-command is one small handler that turns arguments into library calls. Bad input
raises :class:`~pemj.common.errors.PemjError`; :func:`main` prints it as one line, exits 2, and never
shows a traceback for it.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from pemj.common import speed_figures
from pemj.common.errors import EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, EXIT_TERMINATED, EXIT_USAGE, PemjError, Terminated

Handler = Callable[[argparse.Namespace], int]
_HANDLERS: dict[str, Handler] = {}


def _command(name: str) -> Callable[[Handler], Handler]:
    """Register ``function`` as the handler of sub-command ``name``."""

    def register(function: Handler) -> Handler:
        _HANDLERS[name] = function
        return function

    return register


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", action="append", default=[], metavar="YAML",
                        help="override file(s), applied in order over the defaults")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                        help="one override, e.g. --set goals.fixed=true (value parsed as YAML)")


def _add_device_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"),
                        help="where the CAE is pretrained and encodes (cae.device; auto: a GPU if torch sees one)")


def _add_tensorboard_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tensorboard", action="store_true",
                        help="write live TensorBoard scalars, config and images into each run folder "
                             "(run.tensorboard=true; needs pip install 'pemj[tensorboard]')")


def _shortcut_sets(args: argparse.Namespace) -> list[str]:
    """The ``--set`` assignments that the shortcut flags stand for (``--device``, ``--tensorboard``)."""
    sets = []
    if getattr(args, "device", None):
        sets.append(f"cae.device={args.device}")
    if getattr(args, "tensorboard", False):
        sets.append("run.tensorboard=true")
    return sets


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (exit 2) that names the --help to read."""

    def error(self, message: str) -> None:  # argparse's hook; it must not return
        print(f"pemj: error: {message} (see '{self.prog} --help')", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _parser() -> argparse.ArgumentParser:
    from pemj import __version__

    from pemj.common.config import RunConfig

    parser = _OneLineParser(prog="pemj", description=__doc__.splitlines()[0],
                            epilog="'pemj COMMAND --help' describes one command; python -m pemj is the same as pemj.")
    parser.add_argument("--version", action="version", version=f"pemj {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    def command(name: str, summary: str, details: str = "") -> argparse.ArgumentParser:
        """A sub-command whose --help starts with its one-line summary (and any details)."""
        return sub.add_parser(name, help=summary, description=f"{summary[0].upper()}{summary[1:]}. {details}".strip())

    dataset = command("dataset", "regenerate the synthetic visuo-motor dataset (raster scan)",
                      "Kept in the cache ($PEMJ_CACHE, default ~/.cache/pemj) unless --out says otherwise.")
    _add_config_arguments(dataset)
    dataset.add_argument("--out", metavar="FILE", help="dataset file to write (default: the cache)")
    dataset.add_argument("--jpeg-folder", metavar="DIR",
                         help="also write the frames in the authors' x{XXX}_y{YYY}.jpeg layout")
    dataset.add_argument("--authors-pickle", metavar="FILE",
                         help="also write the frames as the authors' program reads them (compressed_dataset.pkl: "
                              "a gzip-compressed pickle of image, position and command; tools/authors/)")
    dataset.add_argument("--contact-sheet", metavar="PNG", help="where to write the contact sheet")
    dataset.add_argument("--force", action="store_true", help="rescan even if the file exists")
    dataset.add_argument("--frame", metavar="PNG",
                         help="also write the centre frame enlarged 8x (nearest) to look at")

    bench = command("bench", "benchmarks: rendering, physics, scan, learning, loop, costs",
                    "Each takes minutes on a 2-core machine: world about 2-3 min with its full scan (--quick: under "
                    "a minute), learning about 2-3 min (--quick: under a minute; --numerics both: six times that), "
                    "loop its preparation plus about 0.1 s an iteration per repeat, costs a few minutes.")
    _add_config_arguments(bench)
    bench.add_argument("part", nargs="?", default="world", choices=("world", "learning", "loop", "costs"),
                       help="which benchmark (default: world)")
    bench.add_argument("--repeats", type=int, default=5, help="repetitions; medians are reported (default 5)")
    bench.add_argument("--iterations", type=int, help="loop benchmark: iterations per repeat (default 200)")
    bench.add_argument("--numerics", choices=("this", "both"), default="this",
                       help="learning: time this process's numerics (default), or both the portable and the "
                            "native numerics (pemj.common.numerics) in child processes, in turn, side by side")
    bench.add_argument("--json", action="store_true", help="learning: print the rows as JSON instead of a table")
    bench.add_argument("--quick", action="store_true",
                       help="world: scan a 31x31 corner and extrapolate instead of the full scan; learning: the "
                            "light CAE only, without the CAE training steps")
    _add_device_argument(bench)
    train_cae = command("train-cae", "pretrain the CAE on the dataset minus the test set (resumable)",
                        "pemj run does this by itself when no cached or shipped CAE matches the dataset.")
    _add_config_arguments(train_cae)
    train_cae.add_argument("--epochs", type=int, help="pretraining epochs (cae.epochs; paper: 40)")
    train_cae.add_argument("--out", default="runs/cae", metavar="DIR",
                           help="folder for the loss curve, reconstructions and history (default runs/cae)")
    train_cae.add_argument("--weights", metavar="FILE", help="weights file to write (default: the CAE cache)")
    train_cae.add_argument("--force", action="store_true", help="retrain even if the weights exist")
    _add_device_argument(train_cae)
    run = command("run", "run one experiment (or resume one with --resume RUN_DIR)",
                  "It prints its plan first (dataset, CAE, iterations, cache folder), then a progress bar (a line "
                  "every 30 s into a log file), and ends with the wall time, the final MSEs against predicting "
                  "the mean, and where the figures are. Without --config the defaults of pemj/common/config.py apply "
                  "(see 'pemj config').")
    _add_config_arguments(run)
    run.add_argument("--seed", type=int, help=f"run seed (run.seed; default: the config's, {RunConfig.seed})")
    run.add_argument("--iterations", type=int,
                     help=f"iterations (run.iterations; default: the config's, {RunConfig.iterations})")
    run.add_argument("--out", metavar="DIR", help="run folder (default: runs/<config name>-seed<seed>)")
    run.add_argument("--resume", metavar="RUN_DIR",
                     help="continue the run in the folder RUN_DIR (made by pemj run) from its last checkpoint")
    run.add_argument("--no-plots", action="store_true", help="skip the figures at the end (pemj plot draws them later)")
    _add_device_argument(run)
    _add_tensorboard_argument(run)

    plot = command("plot", "draw (or redraw) the figures of a run folder",
                   "Works on a finished run and on one still going (it draws the rows written so far).")
    plot.add_argument("run_dir", metavar="RUN_DIR",
                      help="a run folder made by pemj run or pemj grid (holds run.json); figures go to RUN_DIR/figures")
    grid = command("grid", "run experiments x seeds in parallel (locally or on Ray), resumable",
                   "Run the same command again to resume; finished runs are skipped.")
    grid.add_argument("--configs", nargs="+", required=True, metavar="YAML", help="one config per experiment")
    grid.add_argument("--with", action="append", default=[], metavar="YAML", dest="with_configs",
                      help="a config layered on every experiment's (after it, before --set), e.g. "
                           "configs/authors.yaml; repeatable")
    grid.add_argument("--seeds", default="5", metavar="N|SEEDS",
                      help="a count N: seeds 0..N-1 per experiment (default 5); or the seeds themselves, as "
                           "seeds and ranges, e.g. 1000-1002,2000 (7-7 for seed 7 alone)")
    grid.add_argument("--iterations", type=int, help="iterations per run (default: the configs')")
    grid.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                      help="an override for every run")
    grid.add_argument("--workers", type=int, help="parallel local runs (default: number of cores)")
    grid.add_argument("--out", default="runs/grid", metavar="DIR", help="grid folder (default runs/grid)")
    grid.add_argument("--backend", choices=("local", "ray"), default="local",
                      help="local processes or Ray tasks (default local; ray needs pip install '.[ray]')")
    grid.add_argument("--address", help="Ray cluster address, e.g. ray://head:10001 (default: local Ray)")
    grid.add_argument("--compress", action="store_true",
                      help="gzip each finished run's metrics (metrics.csv.gz; report and plot read it)")
    _add_tensorboard_argument(grid)

    diagnose = command("diagnose", "learnability of a world: code distance, affine inverse R², offline F")
    _add_config_arguments(diagnose)
    diagnose.add_argument("--dataset", metavar="FILE",
                          help="a pemj dataset .npz (dataset.path; default: the scene's scan)")
    diagnose.add_argument("--jpeg-folder", metavar="DIR",
                          help="a folder of x{XXX}_y{YYY}.jpeg frames (dataset.authors_folder)")
    diagnose.add_argument("--updates", type=int, default=1500, help="offline updates of F (default 1500)")
    diagnose.add_argument("--memory", type=int, default=1000, help="uniform memory size (default 1000)")
    diagnose.add_argument("--seed", type=int, default=0, help="seed of the pairs, memory and models (default 0)")
    diagnose.add_argument("--out", metavar="DIR",
                          help="folder for diagnostics.json, diagnostics.md and learnability.png "
                               "(default runs/diagnose/<config>)")
    diagnose.add_argument("--title", help="figure and table title (default: the scene or folder)")

    verify = command("verify", "rerun the first iterations of a run with its own settings and compare the metrics",
                     "Into a temporary folder, removed afterwards. Prints 'identical: N rows' (exit 0) or the first "
                     "differing row and column with both values and the largest relative difference, and both "
                     "runs' numerics side by side (exit 1).")
    verify.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (made by pemj run or pemj grid, or committed)")
    verify.add_argument("--iterations", type=int, default=200,
                        help="how many of its first iterations to rerun (default 200; at most the rows it holds)")
    command("numerics", "print the environment that gives a program the portable numerics, whatever it imports first",
            "As shell lines: eval \"$(pemj numerics)\" before starting a program that must import NumPy (or SciPy, "
            "torch, numba) before pemj; its runs then reproduce on other CPUs as pemj's own do.")
    config = command("config", "print the resolved configuration as YAML, every key with its documentation",
                     "The output is a valid override file for --config.")
    _add_config_arguments(config)

    report = command("report", "figures, tables, tests and a markdown report of a grid, or of two worlds' grids",
                     "Finished runs only; the others are listed by name. With --worlds, the same experiments in two "
                     "worlds side by side (docs/worlds.md): samples per move, memory fill, the path and timing of "
                     "moves, MSE curves, world-against-world tests, the paper's claims in each world, time per run.")
    report.add_argument("grid_dir", metavar="GRID_DIR", nargs="?",
                        help="a grid folder made by pemj grid (its --out); the report goes to GRID_DIR/report")
    report.add_argument("--worlds", nargs="+", metavar="NAME=GRID_DIR",
                        help="instead of GRID_DIR: two grid folders, one per world, e.g. gantry=results/grid "
                             "lookup=results/worlds/lookup")
    report.add_argument("--experiments", nargs="+", metavar="NAME",
                        help="only these experiments of GRID_DIR (the claims are judged among them, e.g. exp0 exp3 "
                             "exp4 exp7 as the bodies run); with --worlds: the experiments to compare (default: those "
                             "both hold, which must agree)")
    report.add_argument("--seeds", type=int, metavar="N", help="with --worlds: seeds 0..N-1 only (default: every seed)")
    report.add_argument("--out", metavar="DIR", help="the report folder (new, or one it wrote; default "
                                                     "GRID_DIR/report; needed with --worlds)")
    report.add_argument("--beside", nargs="+", metavar="NAME=GRID_DIR",
                        help="set the verdicts of other grids' reports beside this one's, claim by claim, e.g. "
                             "v2=results/grid-v2 (GRID_DIR/report, or GRID_DIR itself when it is a report folder, "
                             "must hold report.json)")
    report.add_argument("--against", metavar="PAPER_GRID",
                        help="GRID_DIR holds baselines (docs/baselines.md): set exp0, exp4 and exp7 of this grid "
                             "beside them, on the same seeds, and judge the paper's conclusion against each "
                             "baseline (one that lacks some of those seeds is left out and named; exp4 or exp0 "
                             "must be complete)")
    return parser


def _run_folder(args: argparse.Namespace, seed: int) -> Path:
    if args.out:
        return Path(args.out)
    stem = "-".join(Path(path).stem for path in args.config) or "default"
    return Path("runs") / f"{stem}-seed{seed}"


LOG_LINE_SECONDS = 30.0
"""Seconds between progress lines when stderr is not a terminal (a log file, a pipe)."""


def remaining_seconds(durations: list[float], memory: list[float], total_left: int, capacity: int) -> float:
    """Seconds the ``total_left`` iterations still to come will take, from the cost model of an iteration
    (docs/learning.md: the update's cost grows with the samples it trains on, the memory's fill): an affine fit
    ``seconds = a + b · memory`` over the iterations so far (``durations`` s, ``memory`` their memory sizes),
    the memory projected to grow at its recent rate until ``capacity``, fitted on the latest
    :data:`RECENT_ITERATIONS`. Falls back to the mean pace where the memory has not varied yet or the fit is not
    increasing; never less than the iterations to come at the latest :data:`RECENT_FLOOR` iterations' pace."""
    if total_left <= 0:
        return 0.0
    durations, memory = durations[-RECENT_ITERATIONS:], memory[-RECENT_ITERATIONS:]
    mean = sum(durations) / len(durations)
    latest = durations[-min(len(durations), RECENT_FLOOR):]
    floor = total_left * sum(latest) / len(latest)  # iterations do not get faster as the memory fills
    if len(durations) < 10 or max(memory) - min(memory) < 1:
        return max(total_left * mean, floor)
    count = len(memory)
    m_mean = sum(memory) / count
    slope_num = sum((m - m_mean) * (d - mean) for m, d in zip(memory, durations))
    slope_den = sum((m - m_mean) ** 2 for m in memory)
    slope = slope_num / slope_den
    if slope <= 0:
        return max(total_left * mean, floor)
    intercept = mean - slope * m_mean
    recent = memory[-min(count, 50):]
    rate = max((recent[-1] - recent[0]) / max(len(recent) - 1, 1), 0.0)
    now = memory[-1]
    filling = min(total_left, int((capacity - now) / rate) if rate > 0 and now < capacity else 0)
    # iterations while the memory fills (an arithmetic series), then at capacity
    filled_sum = filling * now + rate * filling * (filling + 1) / 2
    full = min(capacity, now + rate * filling)
    seconds = total_left * intercept + slope * (filled_sum + (total_left - filling) * full)
    return max(seconds, floor)


RECENT_ITERATIONS = 500
"""The iterations the time-left model is fitted on: the recent ones, so that it follows a machine whose load
changes (a fit over the whole session kept promising the pace of its quiet start)."""
RECENT_FLOOR = 50
"""The time left is never less than the iterations to come at the mean pace of this many latest iterations."""


def _world_label(world: str, scene: str | None = None) -> str:
    """The run's world for its progress: ``sim.world`` and, in the physical world, the body's scene when it is not
    the default gantry's (an arm's run says so: "gantry world, body scene_v3_arm7.xml")."""
    from pemj.common.config import SimConfig

    if world == "gantry" and scene and Path(scene).name != SimConfig().scene:
        return f"{world} world, body {Path(scene).name}"
    return f"{world} world"


def _log_lines(total: int, initial: int, world: str, capacity: int = 1000):
    """Progress as plain lines on stderr, one every :data:`LOG_LINE_SECONDS` and one at the end: what a
    log file can show instead of a bar's carriage returns; each names the run's world and body
    (:func:`_world_label`). The clock starts at the first iteration, so the preparation (scan, CAE) counts in
    neither the rate nor the time left; the time left comes from the cost model (:func:`remaining_seconds`), not
    the mean so far."""
    import time

    state: dict = {"from": initial, "durations": [], "memory": []}

    def update(iteration: int, row: dict) -> None:
        now = time.monotonic()
        if "since" not in state:
            state.update(since=now, last=now, previous=now, **{"from": iteration})
        else:
            state["durations"].append(now - state["previous"])
            state["memory"].append(float(row.get("memory_size") or 0))
            state["previous"] = now
        if now - state["last"] < LOG_LINE_SECONDS and iteration != total:
            return
        state["last"] = now
        done = iteration - state["from"]
        pace = ""
        if done > 0:
            per_iteration = (now - state["since"]) / done
            pace = f", {per_iteration * 1000:.0f} ms/iteration"
            if iteration < total and state["durations"]:
                left = remaining_seconds(state["durations"], state["memory"], total - iteration, capacity)
                pace += f", about {left / 60.0:.1f} min left"
        print(f"pemj: iteration {iteration}/{total} ({iteration / total:.0%}) in the {world}, "
              f"forward MSE {row['forward_mse']:.4f}, "
              f"goal {_goal_text(row['goal'])}, sigma {row['sigma']:.3f}{pace}", file=sys.stderr, flush=True)

    return (lambda: None), update


def _goal_text(goal: int | None) -> str:
    """A metrics row's goal for a progress line: its index, or ``none`` where no goal is pursued (random motor
    babbling, ``selection.command_rule: random_motor``)."""
    return "none" if goal is None else str(goal)


def _progress_bar(total: int, initial: int, world: str, capacity: int = 1000):
    """A tqdm bar, labelled with the run's world, that appears at the first iteration (after any
    preparation bars); plain lines every 30 s instead when stderr is not a terminal (``capacity``: the
    memory's, for their time-left estimate)."""
    from tqdm import tqdm

    if not sys.stderr.isatty():
        return _log_lines(total, initial, world, capacity)
    holder: dict = {}

    def update(iteration: int, row: dict) -> None:
        if "bar" not in holder:
            holder["bar"] = tqdm(total=total, initial=initial, unit="it", dynamic_ncols=True, file=sys.stderr,
                                 desc=world)
        bar = holder["bar"]
        bar.update(iteration - bar.n)
        if iteration % 10 == 0 or iteration == total:
            bar.set_postfix(mse=f"{row['forward_mse']:.4f}", goal=_goal_text(row["goal"]), sigma=f"{row['sigma']:.3f}",
                            refresh=False)

    def close() -> None:
        if "bar" in holder:
            holder["bar"].close()

    return close, update


def _preparation(stage: str, label: str | None = None):
    """A progress callback for building the dataset or CAE (``label``: its text, default the stage's); its bar
    appears only if work is done; into a log file (stderr not a terminal), a plain line every
    :data:`LOG_LINE_SECONDS` and at the end instead."""
    from tqdm import tqdm

    labels = {"dataset": "scanning the dataset", "cae": "pretraining the CAE", "offline": "training F offline"}
    if label is not None:
        labels[stage] = label
    holder: dict = {}
    if not sys.stderr.isatty():
        import time

        def lines(done: int, total: int) -> None:
            now = time.monotonic()
            if done < total and now - holder.get("last", float("-inf")) < LOG_LINE_SECONDS:
                return
            holder["last"] = now
            print(f"pemj: {labels.get(stage, stage)}: {done}/{total} ({done / max(total, 1):.0%})", file=sys.stderr,
                  flush=True)

        return lines

    def progress(done: int, total: int) -> None:
        if "bar" not in holder:
            holder["bar"] = tqdm(total=total, desc=f"pemj: {labels.get(stage, stage)}", dynamic_ncols=True,
                                 file=sys.stderr, leave=True)
        bar = holder["bar"]
        bar.total = total
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return progress


SCAN_FRAMES_PER_S = speed_figures.SCAN_FRAMES / speed_figures.SCAN_S
"""Frames a scan of the default scene renders and settles per second (:mod:`pemj.common.speed_figures`); for the
plan."""
CAE_S_PER_FRAME_EPOCH = speed_figures.CAE_IDLE_S / (40 * (speed_figures.SCAN_FRAMES - 200))
"""CAE pretraining seconds per training frame and epoch, idle (:mod:`pemj.common.speed_figures`); for the plan."""
OFFLINE_UPDATE_S = speed_figures.OFFLINE_UPDATE_S
"""Seconds of one update of F and I on 1,016 samples (:mod:`pemj.common.speed_figures`); for the plan."""
ITERATION_S = speed_figures.ITERATION_S
"""Seconds of an iteration of experiment 4 (:mod:`pemj.common.speed_figures`); for the plan."""


def _duration(seconds: float) -> str:
    """``48 s``, ``6 min 12 s``, ``1 h 5 min``."""
    seconds = max(float(seconds), 0.0)
    if seconds < 60:
        return f"{seconds:.0f} s" if seconds >= 1 else f"{seconds:.1f} s"
    if seconds < 3600:
        minutes, rest = int(seconds // 60), int(seconds % 60)
        return f"{minutes} min {rest} s" if rest else f"{minutes} min"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60)} min"


def _caes_in(folder: Path, config) -> list[Path]:
    """CAE files in ``folder`` named for this scene and these cae settings (:func:`pemj.learning.cae.cae_cache_path`),
    whatever data they were trained on; any scene's for a dataset given as a file or JPEG folder."""
    from pemj.world.dataset import scene_hash

    c = config.cae
    scene = "*" if config.dataset.path or config.dataset.authors_folder else scene_hash(config.sim)
    return sorted(folder.glob(f"cae-{c.architecture}-e{c.epochs}-s{c.seed}-{scene}-*.pt"))


def _shipped_caes(config) -> list[Path]:
    """Shipped CAE files for this scene and these cae settings (none for a dataset given as a file or folder)."""
    from pemj.learning import cae
    if config.cae.weights or config.dataset.path or config.dataset.authors_folder:
        return []
    return _caes_in(cae.SHIPPED_DIR, config)


LOADED_FACTOR = 1.5
"""A load average above this many times the cores makes the plan say that its quiet-machine figures will be
exceeded, and by about how much."""


def _load_line() -> str | None:
    """A plan line for a loaded machine: its load average against its cores, and the factor by which the plan's
    figures (measured on a quiet machine) will likely be exceeded; None on a machine that is not loaded. Under load
    the stages take longer roughly in proportion to the processes competing for each core (the README's grid
    measurement: 2–3× with both cores busy; 18× at a load average of 15–37 on 2 cores)."""
    try:
        average = os.getloadavg()[0]
    except OSError:
        return None
    cores = os.cpu_count() or 1
    factor = average / cores
    if factor < LOADED_FACTOR:
        return None
    return (f"pemj:   load        this machine's load average is {average:.1f} on {cores} cores: the times below are "
            f"a quiet machine's, expect about {factor:.0f}× longer (the progress lines follow the pace measured)")


def _about(seconds: float) -> str:
    """A time estimate: ``a few seconds`` below 5 s, else ``about 6 min 12 s``."""
    return "a few seconds" if seconds < 5 else f"about {_duration(seconds)}"


def _fingerprint_of(path: Path) -> str:
    """The dataset fingerprint in a CAE file's name (:func:`pemj.learning.cae.cae_cache_path`)."""
    return path.stem.rsplit("-", 1)[-1]


def _plan(config, folder: Path, start: int, plots: bool, previous_cae: dict | None = None) -> list[str]:
    """What ``pemj run`` is about to do, stage by stage, from what can be known before loading anything:
    the dataset (given, cached or scanned), the CAE (given, the run's own, cached or shipped when the
    dataset's fingerprint matches, else trained), the reference levels and the iterations."""
    from pemj.world import dataset as ds
    from pemj.common.cache import cache_dir

    c, d = config.cae, config.dataset
    if any(given and not Path(given).expanduser().is_file() for given in (d.path, c.weights)):
        return []  # the run stops at once with the one-line error that names the missing file
    cache = cache_dir()
    if d.path:
        dataset_line = f"given: {d.path} (dataset.path)"
    elif d.authors_folder:
        dataset_line = f"read from the JPEG folder {d.authors_folder} (dataset.authors_folder)"
    elif ds.cache_path(config).is_file():
        dataset_line = f"cached: {ds.cache_path(config)}"
    else:
        frames = len(ds.grid_axis(d)) ** 2
        dataset_line = (f"scan {frames:,} frames of {Path(config.sim.scene).name} into {ds.cache_path(config)} "
                        f"({_about(frames / SCAN_FRAMES_PER_S)} on a quiet 2-core machine)")
    frames = len(ds.grid_axis(d)) ** 2 - d.test_size
    training = (f"trained now ({c.epochs} epochs, {_about(frames * c.epochs * CAE_S_PER_FRAME_EPOCH)} on a "
                f"quiet 2-core machine) and cached in {cache / 'cae'}")
    candidates = [f"{_fingerprint_of(path)} (cached)" for path in _caes_in(cache / "cae", config)]
    candidates += [f"{_fingerprint_of(path)} (shipped with pemj)" for path in _shipped_caes(config)]
    given = c.weights or d.path or d.authors_folder
    known_cae, known_references = (None, None) if given else _known_inputs(config)
    if c.weights:
        cae_line = f"given: {c.weights} (cae.weights)"
    elif previous_cae and previous_cae.get("cae_file") and Path(previous_cae["cae_file"]).is_file():
        cae_line = f"the run's own, {previous_cae['cae_file']} ({previous_cae.get('cae_source')} when it started)"
    elif known_cae is not None:
        cae_line = f"{known_cae[1]}: {known_cae[0]} (made from this dataset: its fingerprint matches)"
    elif candidates:
        cae_line = (f"the one made from this dataset, found by the dataset's fingerprint among "
                    f"{', '.join(candidates)}; if none matches, {training}")
    else:
        cae_line = f"{training} (none is cached or shipped for this scene and these cae settings)"
    updates = config.run.reference_updates
    reference_line = ("predict-the-mean and the code-pair distance only (run.reference_updates is 0)" if updates == 0
                      else f"predict-the-mean, and F and I after {updates} offline updates on a uniform memory: "
                           + (f"cached: {known_references}" if known_references is not None else
                              "from the cache if this dataset and CAE were seen before, else computed now "
                              f"({_about(updates * OFFLINE_UPDATE_S)})"))
    total = config.run.iterations
    iterations_line = (f"{start} -> {total} into {folder} (checkpoint every {config.run.checkpoint_every}; "
                       f"{_about((total - start) * ITERATION_S)} at experiment 4's pace on a quiet machine)")
    figures_line = (f"{folder / 'figures'}" if plots else "not drawn (--no-plots); 'pemj plot' draws them")
    load = _load_line()
    return [f"pemj: plan (cache folder {cache}):",
            *([load] if load else []),
            f"pemj:   numerics    {_numerics_line()}",
            f"pemj:   dataset     {dataset_line}",
            f"pemj:   CAE         {cae_line}",
            f"pemj:   references  {reference_line}",
            f"pemj:   iterations  {iterations_line}",
            f"pemj:   figures     {figures_line}"]


def _known_inputs(config) -> tuple[tuple[Path, str] | None, Path | None]:
    """((the CAE file, "cached" or "shipped with pemj"), the reference levels' cache file) that a run of
    ``config`` will take, where its scan is cached and they are there (else None each): what lets the plan
    say "cached" instead of "if none matches". Reads the cached scan's frames for their fingerprint."""
    from pemj.world import dataset as ds
    from pemj.learning.cae import SHIPPED_DIR, FrozenEncoder, cae_cache_path, dataset_fingerprint, load_cae
    from pemj.experiment.diagnose import references_path
    from pemj.experiment.preparation import world_key

    scan = ds.cache_path(config)
    if not scan.is_file():
        return None, None
    try:
        dataset = ds.load_dataset(scan, ds.scene_hash(config.sim))
    except PemjError:
        return None, None  # the run's own check names the problem
    fingerprint = dataset_fingerprint(dataset)
    cached = cae_cache_path(config, dataset, fingerprint)
    shipped = SHIPPED_DIR / cached.name
    found = (cached, "cached") if cached.is_file() else (shipped, "shipped with pemj") if shipped.is_file() else None
    if found is None:
        return None, None
    try:
        encoder = FrozenEncoder(load_cae(found[0])[0])
    except PemjError:
        return found, None
    settings = (config.models, config.memory.capacity, config.run.reference_updates)
    references = references_path(*settings, world_key(dataset, encoder))
    return found, references if references.is_file() else None


def _numerics_line() -> str:
    """The plan's line on the arithmetic: pinned to the portable kernels, or why not (pemj.common.numerics)."""
    from pemj.common import numerics
    pinned = numerics.state()
    if pinned.applied:
        late = f"; {', '.join(pinned.loaded_before)} loaded before pemj (run.json says which kernels ran)" \
            if pinned.loaded_before else ""
        return ("portable: the same bits on any x86-64 CPU with AVX2 and FMA, for the same library versions "
                f"({numerics.MODE_VARIABLE}=native for this CPU's own kernels){late}")
    return f"this CPU's own kernels ({pinned.reason}): the same bits only on this CPU kind"


def _training_note(config) -> str:
    """Said just before a CAE is trained: why no shipped or cached CAE could be used."""
    from pemj.common.cache import cache_dir

    shipped = _shipped_caes(config)
    if shipped:
        fingerprints = ", ".join(_fingerprint_of(path) for path in shipped)
        why = (f"the shipped CAE for this scene ({', '.join(path.name for path in shipped)}) was made from a dataset "
               f"with fingerprint {fingerprints}, and this dataset's differs (another MuJoCo or Mesa can render "
               "other bytes), so it is not used")
    else:
        why = "no CAE is cached or shipped for this dataset and these cae settings"
    return (f"pemj: CAE: {why}; training one now ({config.cae.epochs} epochs), cached in {cache_dir() / 'cae'} "
            "for later runs")


class _RunPreparation:
    """The preparation callback of ``pemj run`` (:data:`pemj.experiment.loop.Preparation`): the plan, printed when the
    first stage begins (after the run folder was checked and locked, so a refusal stays one line),
    :func:`_preparation`'s bars or log lines, a note before a CAE is trained, and the stages that did work,
    with their seconds."""

    STAGES = {"dataset": "loading the dataset (or scanning it)",
              "cae": "finding the CAE by the dataset's fingerprint (or training one)",
              "references": "the reference levels (from the cache, or encoding the frames and training F offline)"}
    """What each preparation stage does, for the heartbeat lines."""
    FINISHING = {"dataset": "writing the scanned dataset into the cache",
                 "cae": "saving the trained CAE into the cache", "offline": "caching the reference levels"}
    """What a stage does once its progress reached 100 % (a 24,964-frame scan takes a while to compress)."""

    def __init__(self, config, plan: list[str]) -> None:
        self.config = config
        self.plan = plan
        self.worked: dict[str, float] = {}
        self.doing = "checking the inputs"
        """What the preparation does now, for :class:`_Heartbeat`."""

    def __call__(self, stage: str):
        import time

        if self.plan:
            print("\n".join(self.plan), file=sys.stderr, flush=True)
            self.plan = []
        self.doing = self.STAGES.get(stage, stage)
        progress = _preparation(stage)
        began: list[float] = []

        def tracked(done: int, total: int) -> None:
            if not began:
                began.append(time.monotonic())
                if stage == "cae":
                    print(_training_note(self.config), file=sys.stderr, flush=True)
            self.worked[stage] = time.monotonic() - began[0]
            progress(done, total)
            if done >= total:
                self.doing = self.FINISHING.get(stage, f"finishing: {self.STAGES.get(stage, stage)}")

        return tracked


class _Heartbeat:
    """While a run prepares, into a log file (stderr not a terminal): a line every :data:`LOG_LINE_SECONDS` that
    says what the preparation does and how long it has taken, so that a log never goes quiet for longer."""

    def __init__(self, preparation: Any, prefix: str = "pemj: preparing") -> None:
        """``preparation``: anything whose ``doing`` says what is prepared now (:class:`_RunPreparation`, or a
        grid's :class:`_GridProgress`); ``prefix`` starts each line."""
        import threading
        import time

        self.preparation = preparation
        self.prefix = prefix
        self.began = time.monotonic()
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._beat, name="pemj-heartbeat", daemon=True)
        if not sys.stderr.isatty():
            self.thread.start()

    def _beat(self) -> None:
        import time

        while not self.stopped.wait(LOG_LINE_SECONDS):
            print(f"{self.prefix}: {self.preparation.doing} ({_duration(time.monotonic() - self.began)} so far)",
                  file=sys.stderr, flush=True)

    def stop(self) -> None:
        self.stopped.set()
        if self.thread.is_alive():
            self.thread.join(timeout=5)


@dataclass
class _Doing:
    """Something long that :class:`_Heartbeat` reports on: ``doing`` says what."""

    doing: str


def prepare_with_progress(config, prefix: str = "pemj: preparing"):
    """:func:`pemj.experiment.preparation.prepare` as ``pemj run`` does it, for the other commands that prepare a world
    (the
    benchmarks): a bar or a log line for each stage that works (scan, CAE, offline F), the note before a CAE is
    trained, and a heartbeat line every :data:`LOG_LINE_SECONDS` into a log, so that a scan of minutes is never
    silent. Returns the :class:`pemj.experiment.preparation.RunInputs`."""
    from pemj.experiment.preparation import prepare

    preparation = _RunPreparation(config, [])
    heartbeat = _Heartbeat(preparation, prefix)
    try:
        return prepare(config, preparation)
    finally:
        heartbeat.stop()


SMOKE_TEST_MAX_EPOCHS = 10
"""A CAE of fewer epochs than this (the paper's is 40) makes a smoke-test world, as configs/tiny.yaml's 2."""


def _smoke_test_note(config) -> str | None:
    """A note for a run in a smoke-test world (a coarser scan grid than the default 5 mm, or a CAE of a few
    epochs, as configs/tiny.yaml): its MSEs and reference levels carry no meaning; None for a real world."""
    from pemj.common.config import DatasetConfig

    d, c = config.dataset, config.cae
    coarse = d.grid_step_mm > DatasetConfig().grid_step_mm and not (d.path or d.authors_folder)
    if not coarse and c.epochs >= SMOKE_TEST_MAX_EPOCHS:
        return None
    return (f"pemj: note: this is a smoke-test world (a {d.grid_step_mm:g} mm scan grid, a {c.epochs}-epoch CAE): "
            "its MSEs and reference levels carry no meaning; it shows that the pipeline runs, nothing more")


def _final_mse_line(folder: Path, info: dict) -> str:
    """The last metrics row's test-set MSEs beside the run's reference levels (run.json's ``reference``)."""
    from pemj.experiment.runlog import RunLog

    metrics = RunLog(folder).read_metrics()
    if metrics["iteration"].size == 0:
        return "pemj: no metrics rows yet"
    forward, inverse = float(metrics["forward_mse"][-1]), float(metrics["inverse_mse"][-1])
    reference = info.get("reference") or {}

    def against(value: float, mean_key: str, what: str) -> str:
        mean = reference.get(mean_key)
        return f"{value:.4f} ({value / mean:.2f} x predicting the mean {what}, {mean:.4f})" if mean else f"{value:.4f}"

    line = (f"pemj: final test-set MSE (iteration {int(metrics['iteration'][-1])}): forward "
            f"{against(forward, 'forward_mean', 'code')}, inverse {against(inverse, 'inverse_mean', 'position')}")
    if reference.get("offline_forward") is not None:
        line += (f"; F and I trained offline on a uniform memory reach {reference['offline_forward']:.4f} and "
                 f"{reference['offline_inverse']:.4f}")
    elif not reference:
        line += " (this run recorded no reference levels)"
    return line


@_command("run")
def _cmd_run(args: argparse.Namespace) -> int:
    import time

    began = time.monotonic()
    from pemj.world.gl import ensure_backend

    ensure_backend(required=False)  # before mujoco loads; a world that renders requires it (pemj.experiment.loop)
    from pemj.common.config import build_config, config_from_dict
    from pemj.experiment.loop import (check_checkpoint, check_requirements, check_same_scene, check_world, resume_run,
                                      start_run)
    from pemj.presentation.plots import plot_run
    from pemj.experiment.preparation import check_inputs
    from pemj.experiment.runlog import RunLog

    if args.resume:
        if (args.config or args.sets or args.seed is not None or args.iterations is not None or args.out
                or _shortcut_sets(args)):
            raise PemjError("--resume continues a run exactly as it was configured; drop the other options (to run "
                            "longer, start a new run with the same --config and --seed, --iterations N and another "
                            "--out: its first iterations equal this run's)")
        folder = Path(args.resume)
        info = RunLog(folder).read_info()
        config = config_from_dict(RunLog(folder).read_config(), str(folder / "config.yaml"))
        done = int(info.get("iterations_done", 0))
        finished_before = info.get("status") == "finished" and done == config.run.iterations
        start = done if finished_before else RunLog(folder).checkpoint_iteration()
        if info.get("figures") is False:  # started with --no-plots: the run keeps its own choice
            args.no_plots = True
    else:
        sets = list(args.sets) + _shortcut_sets(args)
        if args.seed is not None:
            sets.append(f"run.seed={args.seed}")
        if args.iterations is not None:
            sets.append(f"run.iterations={args.iterations}")
        config = build_config(args.config, sets)
        folder = _run_folder(args, config.run.seed)
        if RunLog(folder).phase() != "new":
            raise PemjError(f"{folder} already holds a run; continue it with 'pemj run --resume {folder}' "
                            f"or pass another --out")
        check_world(config)
        info, start, finished_before = {}, 0, False
    if finished_before:  # a finished run is left as it is: nothing is written, the figures are not redrawn
        figures = (f"its figures are in {folder / 'figures'}; redraw them with 'pemj plot {folder}'"
                   if (folder / "figures").is_dir() else f"it has no figures yet; draw them with 'pemj plot {folder}'")
        print(f"pemj: {folder} had already finished its {start} iterations; nothing was run ({figures}; to run it "
              "longer, start a new run with --iterations N and another --out)")
        print(_final_mse_line(folder, info))
        return 0
    check_requirements(config)
    check_inputs(config)
    if args.resume:  # refused before the plan: a damaged metrics file, a checkpoint that does not fit it, a scene
        RunLog(folder).read_metrics()  # changed since the run began
        check_checkpoint(folder, config)
        check_same_scene(config, info, folder)
    preparation = _RunPreparation(config, _plan(config, folder, start, not args.no_plots, info.get("cae")))
    close, update = _progress_bar(config.run.iterations, start, _world_label(config.sim.world, config.sim.scene),
                                  config.memory.capacity)
    prepared: list[float] = []

    heartbeat = _Heartbeat(preparation)

    def first_then_update(iteration: int, row: dict) -> None:
        if not prepared:
            heartbeat.stop()
            if not args.resume:  # so that a resume keeps the run's choice (--no-plots or not)
                RunLog(folder).update_info(figures=not args.no_plots)
            prepared.append(time.monotonic() - began)
            print(_ready_line(folder, preparation, prepared[0], start, config.run.iterations, bool(args.resume)),
                  file=sys.stderr, flush=True)
        update(iteration, row)

    try:
        if args.resume:
            info = resume_run(folder, first_then_update, preparation)
        else:
            info = start_run(config, folder, first_then_update, preparation)
    except KeyboardInterrupt as stop:
        heartbeat.stop()
        close()
        raise type(stop)(_interrupted_line(folder, isinstance(stop, Terminated))) from None
    finally:
        heartbeat.stop()
        close()
    ran = time.monotonic() - began
    path = info.get("update_path", {})
    if path.get("kind") == "torch" and path.get("reason") != "models.compiled_adadelta is false":
        print(f"pemj: note: the updates ran on torch ops, not the compiled kernel ({path.get('reason')}); "
              "slower, and equal to kernel runs only up to the last bits", file=sys.stderr)
    for change in info.get("update_path_changes", []):
        print(f"pemj: note: resumed at iteration {change['at_iteration']} on another update path "
              f"({change['from'].get('kind')} on {change['from'].get('cpu')} -> {change['to'].get('kind')} on "
              f"{change['to'].get('cpu')}); the metrics are no longer bit-exact with an uninterrupted run",
              file=sys.stderr)
    total = info["iterations_done"]
    if info.get("ran") is False:  # it finished while this call waited for its lock: another process ran it
        print(f"pemj: {folder} finished its {total} iterations in another process while this one waited; "
              "nothing was run here")
        return 0
    if not args.no_plots:
        drawing = time.monotonic()
        print(f"pemj: drawing the figures into {folder / 'figures'}", file=sys.stderr, flush=True)
        drawer = _Doing("drawing the figures")
        beat = _Heartbeat(drawer, "pemj: figures")
        try:
            plot_run(folder)
        finally:
            beat.stop()
        RunLog(folder).update_info(figures_s=round(time.monotonic() - drawing, 3))
    wall = time.monotonic() - began
    loop = float(info.get("wall_s_last_session", 0.0))
    what = f"iterations {start} -> {total}" if start else f"{total} iterations"
    print(f"pemj: {folder} finished: {what} in {_duration(wall)} all told (preparation "
          f"{_duration(ran - loop)}, iterations {_duration(loop)}"
          + (f", figures {_duration(wall - ran)}" if not args.no_plots else "") + ")"
          + (f"; the iterations of all sessions took {_duration(sum(info.get('timings_s', {}).values()))}"
             if start else ""))
    print(_final_mse_line(folder, info))
    smoke = _smoke_test_note(config)
    if smoke:
        print(smoke)
    if args.no_plots:
        why = "the run was started with --no-plots" if args.resume and info.get("figures") is False else "--no-plots"
        print(f"pemj: no figures drawn ({why}); draw them with 'pemj plot {folder}'")
    else:
        print(f"pemj: figures in {folder / 'figures'}; redraw them with 'pemj plot {folder}'")
    return 0


def _interrupted_line(folder: Path, terminated: bool) -> str:
    """What a stopped run says: where it stopped, what it keeps, and the command that continues it."""
    from pemj.experiment.runlog import RunLog

    how = "terminated (SIGTERM)" if terminated else "interrupted"
    log = RunLog(folder)
    if not (folder / "run.json").is_file():
        return f"{how} before the run's first iteration; nothing was kept: run the same command again to start it"
    kept = log.checkpoint_iteration()
    try:
        reached = len(log.read_metrics()["iteration"])
    except PemjError:
        reached = kept
    dropped = max(reached - kept, 0)
    return (f"{how} at iteration {reached}; the run keeps its last checkpoint, iteration {kept}"
            + (f" (the {dropped} iterations after it are dropped and recomputed, to the same bits, when it resumes)"
               if dropped else "")
            + f": continue it with 'pemj run --resume {folder}'")


def _ready_line(folder: Path, preparation: _RunPreparation, seconds: float, start: int, total: int,
                resumed: bool) -> str:
    """Said at the first iteration: how long the preparation took and what it did (run.json's ``cae``)."""
    from pemj.experiment.runlog import RunLog

    done = []
    done.append(f"dataset scanned in {_duration(preparation.worked['dataset'])}" if "dataset" in preparation.worked
                else "dataset loaded")
    if "cae" in preparation.worked:
        done.append(f"CAE trained in {_duration(preparation.worked['cae'])}")
    elif not resumed:
        record = RunLog(folder).read_info().get("cae") or {}
        done.append(f"CAE {record.get('cae_source', 'loaded')} ({record.get('cae_file')})")
    else:
        done.append("CAE loaded")
    return f"pemj: ready after {_duration(seconds)} ({', '.join(done)}); iterations {start} -> {total}"


@_command("plot")
def _cmd_plot(args: argparse.Namespace) -> int:
    from pemj.presentation.plots import plot_run
    from pemj.experiment.runlog import RunLog

    state = RunLog(args.run_dir).state()
    from pemj.common.files import check_can_create

    check_can_create(Path(args.run_dir) / "figures", "the figures' folder")
    for path in plot_run(args.run_dir):
        print(path)
    print(f"pemj: {args.run_dir}: {state}", file=sys.stderr)
    return 0


@_command("grid")
def _cmd_grid(args: argparse.Namespace) -> int:
    from pemj.experiment.grid import plan_grid, run_grid

    specs = plan_grid(args.configs, args.seeds, args.iterations, [*args.sets, *_shortcut_sets(args)], args.compress,
                      args.with_configs)
    try:
        with _GridProgress(specs) as progress:
            data = run_grid(specs, args.out, args.workers, args.backend, args.address, progress.on_event,
                            driver_watchdog=True)
    except KeyboardInterrupt as stop:  # the workers are stopped and their runs marked: say how to go on
        how = "terminated (SIGTERM)" if isinstance(stop, Terminated) else "interrupted"
        raise type(stop)(f"grid {args.out} {how}; its unfinished runs are marked interrupted; the same command "
                         "continues it from their last checkpoints") from None
    failed = {name: run for name, run in data["runs"].items() if run.get("status") != "finished"}
    print(f"pemj: grid {args.out}: {len(specs) - len(failed)} of {len(specs)} runs finished "
          f"(wall {data['wall_s']:.0f} s, sum of this session's run times {data['run_wall_s_sum']:.0f} s)")
    for name, run in failed.items():
        print(f"  {'not run' if run.get('status') == 'busy' else 'failed'}: {name}: {run.get('error')}")
    return 1 if failed else 0


class _GridProgress:
    """One tqdm bar over every iteration of the grid.

    Work done before this session (skipped runs, the checkpointed part of resumed runs) counts as
    the bar's ``initial``, so the rate and the time left describe this session's work only. On a
    terminal the bar redraws up to 10 times a second; into a log file (stderr not a terminal) the bar
    draws nowhere and a plain line is written every 30 s and at the end instead of its carriage returns.
    In a log, the runs found finished are said once, in one line, when the grid's work begins (not a line
    per skipped run); the pace is measured from the first iteration reported (so the preparation, minutes
    on an empty cache, and the workers' start do not count in it), and the time left is given once the pace
    has been measured for :attr:`PACE_MIN_S`.
    """

    TERMINAL_INTERVAL_S = 0.1
    LOG_INTERVAL_S = 30.0
    PACE_MIN_S = 60.0

    def __init__(self, specs: list) -> None:
        from tqdm import tqdm

        from pemj.experiment.grid import PROGRESS_EVERY

        self._tqdm = tqdm
        self._every = PROGRESS_EVERY
        self._iterations = {spec.name: _iterations_of(spec) for spec in specs}
        self._bar = None
        self._reached: dict[str, int] = {}
        self._outcome = {"finished": 0, "failed": 0, "skipped": 0}
        self._terminal = sys.stderr.isatty()
        self._hidden = None
        self.doing: str | None = None
        """What the grid prepares now (a :attr:`_RunPreparation.STAGES` text), for :class:`_Heartbeat`."""
        self._heartbeat: _Heartbeat | None = None
        self._last_line = float("-inf")
        self._skips_said = False
        self._pace_from: tuple[float, int] | None = None
        """(monotonic time, iterations done this session) at the first iteration reported."""

    @property
    def bar(self):
        """The bar, made at the grid's first event (so an error before it prints one line only)."""
        if self._bar is None:
            import os

            if not self._terminal:
                self._hidden = open(os.devnull, "w")
            self._bar = self._tqdm(total=sum(self._iterations.values()), unit="it", dynamic_ncols=True,
                                   file=sys.stderr if self._terminal else self._hidden,
                                   mininterval=self.TERMINAL_INTERVAL_S, maxinterval=10.0)
        return self._bar

    def __enter__(self) -> "_GridProgress":
        return self

    def _prepared(self) -> None:
        """The preparation ended (a run started, or the grid stopped): no more heartbeat lines."""
        if self._heartbeat is not None:
            self._heartbeat.stop()
            self._heartbeat = None

    def __exit__(self, *exc_info) -> None:
        self._prepared()
        if self._bar is not None:
            self._log_line(final=True)
            self._bar.close()
        if self._hidden is not None:
            self._hidden.close()

    def _log_line(self, final: bool = False) -> None:
        """Into a log file: one plain line of the grid's progress, at most every :attr:`LOG_INTERVAL_S`."""
        import time

        now = time.monotonic()
        if self._terminal or (not final and now - self._last_line < self.LOG_INTERVAL_S):
            return
        self._last_line = now
        bar = self.bar
        pace = ""
        if self._pace_from is not None:
            began, done_then = self._pace_from
            elapsed, done = now - began, bar.n - bar.initial - done_then
            if done > 0 and elapsed > 0:
                rate = done / elapsed
                pace = f", {rate:.1f} it/s this session"
                if bar.n < bar.total and not final and elapsed >= self.PACE_MIN_S:
                    pace += f", about {(bar.total - bar.n) / rate / 60.0:.1f} min left"
        print(f"pemj: grid: {bar.n:,}/{bar.total:,} iterations ({bar.n / max(bar.total, 1):.0%}), "
              f"{self._outcome['finished'] + self._outcome['skipped']} of {len(self._iterations)} runs done, "
              f"{self._outcome['failed']} failed{pace}", file=sys.stderr, flush=True)

    def _say_skips(self) -> None:
        """Into a log file, once, when the grid's work begins: the runs found finished, in one line."""
        if self._skips_said or not self._outcome["skipped"]:
            return
        self._skips_said = True
        if not self._terminal:
            bar = self.bar
            print(f"pemj: grid: {self._outcome['skipped']} of {len(self._iterations)} runs already finished, "
                  f"left as they are ({bar.n:,} of {bar.total:,} iterations)", file=sys.stderr, flush=True)

    def _count_as_initial(self, amount: int) -> None:
        self.bar.initial += amount
        self.bar.n += amount
        self.bar.last_print_n += amount

    def on_event(self, kind: str, name: str, payload) -> None:
        """The grid's event callback: ``kind`` is start, progress, finished, skipped, failed, busy (another
        process writes the run's folder) or silent (a worker quiet for minutes: one line), and ``preparing``
        (``name``: a preparation stage) before the runs."""
        if kind != "skipped":
            self._say_skips()
        if kind == "preparing" and payload is not None:  # (done, total) of a stage that works
            done, total = payload
            self.doing = (_RunPreparation.FINISHING.get(name, f"finishing {name}") if done >= total else
                          f"{_RunPreparation.STAGES.get(name, name)}: {done:,}/{total:,} ({done / max(total, 1):.0%})")
            return
        if kind == "preparing":
            first = self.doing is None
            self.doing = _RunPreparation.STAGES.get(name, name)
            message = (f"pemj: grid: preparing the runs' inputs, once for all runs: {self.doing}" if first
                       else f"pemj: grid: preparing: {self.doing}")
            print(message, file=sys.stderr, flush=True)
            if first:
                self._heartbeat = _Heartbeat(self, "pemj: grid: preparing")  # beats into a log file only
            return
        self._prepared()
        if kind == "skipped":
            self._count_as_initial(self._iterations[name])
            self._reached[name] = self._iterations[name]
            self._outcome["skipped"] += 1
        elif kind == "progress":
            if name not in self._reached:
                self._count_as_initial(max(payload - self._every, 0))
                self._reached[name] = max(payload - self._every, 0)
            self._advance(name, payload)
            if self._pace_from is None:
                import time

                self._pace_from = (time.monotonic(), self.bar.n - self.bar.initial)
        elif kind == "finished":
            self._advance(name, self._iterations[name])
            self._outcome["finished"] += 1
        elif kind in ("failed", "busy"):
            self._outcome["failed"] += 1
            self._tqdm.write(f"pemj: run {name} {'failed' if kind == 'failed' else 'not run'}: {payload['error']}",
                             file=sys.stderr)
        elif kind == "silent":
            self._tqdm.write(silent_run_message(name, payload), file=sys.stderr)
        self.bar.set_postfix(done=self._outcome["finished"] + self._outcome["skipped"],
                             failed=self._outcome["failed"], refresh=False)
        if kind != "skipped":  # skips come in a burst at the start; :meth:`_say_skips` says them in one line
            self._log_line()

    def _advance(self, name: str, reached: int) -> None:
        step = reached - self._reached.get(name, 0)
        self._reached[name] = reached
        if step > 0:
            self.bar.update(step)


def silent_run_message(name: str, payload: dict) -> str:
    """The grid's line for a worker that is alive but quiet (the ``silent`` event of
    :func:`pemj.experiment.grid.run_grid`)."""
    from pemj.experiment.grid import SILENT_STOP_S

    stacks = f"; its stacks are in {payload['stacks']}" if payload.get("stacks") else ""
    if payload.get("node"):  # a Ray task: where it runs, alive or not, the driver cannot see
        worker = f"its Ray task (pid {payload.get('pid')} on {payload['node']}) is still running"
    else:
        worker = f"its worker (pid {payload.get('pid')}) is alive"
    return (f"pemj: run {name} has sent no progress for {payload['silent_s'] / 60.0:.1f} min; {worker}{stacks}; it "
            f"is stopped as hung after {SILENT_STOP_S / 60.0:.0f} min of silence")


def _iterations_of(spec) -> int:
    return spec.config().run.iterations


@_command("numerics")
def _cmd_numerics(args: argparse.Namespace) -> int:
    from pemj.common.numerics import shell_exports

    print("\n".join(shell_exports()))
    return 0


@_command("verify")
def _cmd_verify(args: argparse.Namespace) -> int:
    from pemj.world.gl import ensure_backend

    ensure_backend(required=False)
    from pemj.experiment.runlog import RunLog
    from pemj.experiment.verify import numerics_side_by_side, rows_to_verify, verify_run, version_differences

    folder = Path(args.run_dir)
    recorded = RunLog(folder).read_info()
    rows = rows_to_verify(folder, args.iterations)
    for change in version_differences(recorded):
        print(f"pemj: warning: {change} since the run was made; its bits may differ for that alone "
              "(install the run's versions with pip install -c constraints.txt, README)", file=sys.stderr)
    print(f"pemj: verify: rerunning the first {rows} iterations of {folder} with its own settings "
          f"(numerics here: {_numerics_line()})", file=sys.stderr, flush=True)
    sim = RunLog(folder).read_config().get("sim", {})
    close, update = _progress_bar(rows, 0, _world_label(sim.get("world", "gantry"), sim.get("scene")))
    try:
        result = verify_run(folder, rows, update, _preparation)
    finally:
        close()
    competence = f" and {result.competence_rows} competence rows" if result.competence_rows else ""
    if result.identical:
        print(f"identical: {result.rows} rows{competence}")
        return 0
    if result.first is None:
        iteration, column, ours, theirs = result.competence_first
        print(f"differs: the metrics are identical ({result.rows} rows), competence.csv is not: at iteration "
              f"{iteration}, column {column}: the run has {ours}, the rerun {theirs}")
    else:
        row, column, ours, theirs = result.first
        print(f"differs: row {row} (iteration {row}), column {column}: the run has {ours}, the rerun {theirs}; "
              f"largest relative difference over the {result.rows} rows: {result.largest_relative:.3g}")
    print("\n".join(numerics_side_by_side(result.recorded, result.rerun)))
    return 1


@_command("report")
def _cmd_report(args: argparse.Namespace) -> int:
    if args.worlds is None:
        if args.grid_dir is None:
            raise PemjError("pass GRID_DIR (a grid's report) or --worlds NAME=GRID_DIR NAME=GRID_DIR (two worlds)")
        if args.seeds is not None:
            raise PemjError("--seeds goes with --worlds; 'pemj report GRID_DIR' reports every finished seed")
        from pemj.presentation.report import build_report, verdict_summary

        beside = {}
        for item in args.beside or []:
            name, separator, folder = item.partition("=")
            if not separator or not name or not folder:
                raise PemjError(f"--beside takes NAME=GRID_DIR, e.g. v2=results/grid-v2, not {item!r}")
            beside[name] = folder
        path = build_report(args.grid_dir, progress=lambda line: print(f"pemj report: {line}", file=sys.stderr,
                                                                        flush=True), against=args.against,
                            beside=beside, experiments_only=args.experiments, out=args.out)
        for line in verdict_summary(path.parent):
            print(f"pemj report: {line}", file=sys.stderr)
        print(path)
        return 0
    if args.grid_dir is not None:
        raise PemjError("pass GRID_DIR or --worlds, not both")
    if args.against is not None or args.beside is not None:
        raise PemjError("--against and --beside go with GRID_DIR, not with --worlds")
    if args.out is None:
        raise PemjError("--worlds needs --out DIR, the folder the report goes to")
    from pemj.presentation.worlds_report import build_worlds_report

    print(build_worlds_report(args.worlds, args.out, args.experiments, args.seeds,
                              progress=lambda line: print(f"pemj report: {line}", file=sys.stderr, flush=True)))
    return 0


@_command("config")
def _cmd_config(args: argparse.Namespace) -> int:
    from pemj.common.config import build_config, describe_config, value_origins

    config = build_config(args.config, args.sets)
    print(describe_config(config, [*args.config, *(f"--set {item}" for item in args.sets)],
                          value_origins(args.config, args.sets)), end="")
    return 0


@_command("train-cae")
def _cmd_train_cae(args: argparse.Namespace) -> int:
    """Pretrain (or find) the CAE of the configured dataset; write its loss curve, decodings and history."""
    import json
    import platform

    import torch

    from pemj.learning.cae import (FrozenEncoder, cae_cache_path, load_cae, resolve_device, train_and_save,
                                   training_threads)
    from pemj.presentation.cae_plots import plot_loss_curve, plot_reconstructions
    from pemj.common.config import build_config
    from pemj.world.dataset import ensure_dataset
    from pemj.common.files import atomic_write_text, check_can_create
    from pemj.experiment.runlog import command_line

    sets = list(args.sets) + _shortcut_sets(args)
    if args.epochs is not None:
        sets.append(f"cae.epochs={args.epochs}")
    config = build_config(args.config, sets)
    device = resolve_device(config.cae.device)
    out = Path(args.out)
    check_can_create(out, "--out")
    if args.weights:
        check_can_create(args.weights, "--weights", "file")
    dataset = ensure_dataset(config, _preparation("dataset"))
    path = Path(args.weights) if args.weights else cae_cache_path(config, dataset)
    if path.exists() and not path.is_file():
        raise PemjError(f"--weights {path} is a folder; pass a file")
    if path.is_file() and not args.force:
        from pemj.learning.cae import dataset_fingerprint

        model, metadata = load_cae(path, {"architecture": config.cae.architecture, "code_size": config.cae.code_size})
        if args.weights:  # the cache's file names already say what this command would train
            wanted = {"epochs": config.cae.epochs, "seed": config.cae.seed,
                      "dataset_fingerprint": dataset_fingerprint(dataset)}
            other = [f"{key} {metadata[key]!r}, not {value!r}" for key, value in wanted.items()
                     if metadata.get(key) is not None and metadata[key] != value]
            if other:
                raise PemjError(f"{path} exists and was trained with other settings ({'; '.join(other)}); add "
                                "--force to retrain it, or pass another --weights")
        print(f"pemj: {path} exists; kept it (--force retrains)")
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        model, _, metadata = train_and_save(config, dataset, path, _preparation("cae"))
    epochs = list(range(1, len(metadata.get("train_loss", [])) + 1))
    history = {"epoch": epochs, "train_loss": metadata.get("train_loss", []), "val_loss": metadata.get("val_loss", [])}
    test = dataset.test_indices[:10]
    encoder = FrozenEncoder(model, "float32", metadata, device)
    out.mkdir(parents=True, exist_ok=True)
    plot_loss_curve(history, out / "loss_curve.png", f"CAE pretraining ({config.cae.architecture}, {config.sim.scene})")
    plot_reconstructions(dataset.frames[test], encoder.decode(encoder.encode(dataset.frames[test])),
                         out / "reconstructions.png")
    record = {"command": command_line(), "weights": str(path), "architecture": config.cae.architecture,
              "epochs": config.cae.epochs, "scene": config.sim.scene, "scene_hash": metadata.get("scene_hash"),
              "dataset_fingerprint": metadata.get("dataset_fingerprint"),
              "train_seconds": float(sum(metadata.get("seconds", []) or [0.0])),
              "final_train_loss": (metadata.get("train_loss") or [None])[-1],
              "final_test_loss": (metadata.get("val_loss") or [None])[-1],
              "machine": f"{platform.machine()}, torch {torch.__version__}, {training_threads(config.cae)} threads",
              "device": metadata.get("train_device"),
              "history": history}
    atomic_write_text(out / "history.json", json.dumps(record, indent=2) + "\n")
    print(f"pemj: CAE {path}: final test loss {record['final_test_loss']}, {record['train_seconds']:.0f} s of "
          f"training on {record['device'] or 'an unrecorded device'}; wrote {out}/loss_curve.png, "
          f"reconstructions.png, history.json")
    return 0


@_command("diagnose")
def _cmd_diagnose(args: argparse.Namespace) -> int:
    import json


    from pemj.learning.cae import ensure_cae
    from pemj.common.config import build_config
    from pemj.world.dataset import ensure_dataset
    from pemj.experiment.diagnose import World, diagnose, markdown_table
    from pemj.presentation.diagnose_plots import plot_learnability
    from pemj.common.files import atomic_write_text, check_can_create

    if args.updates < 1 or args.memory < 1:
        raise PemjError("--updates and --memory must be positive")
    if args.seed < 0:
        raise PemjError("--seed must not be negative")
    if args.dataset and args.jpeg_folder:
        raise PemjError("give --dataset or --jpeg-folder, not both")
    sets = list(args.sets)
    if args.dataset:
        sets.append(f"dataset.path={json.dumps(args.dataset)}")
    if args.jpeg_folder:
        sets.append(f"dataset.authors_folder={json.dumps(args.jpeg_folder)}")
    config = build_config(args.config, sets)
    stem = "-".join(Path(path).stem for path in args.config) or Path(config.sim.scene).stem
    out = Path(args.out) if args.out else Path("runs") / "diagnose" / stem
    check_can_create(out, "--out")
    dataset = ensure_dataset(config, _preparation("dataset"))
    encoder = ensure_cae(config, dataset, _preparation("cae"))
    world = World.of(dataset, encoder.encode, config.sim.motor_range_mm)
    result = diagnose(world, config.models, args.seed, args.memory, args.updates, progress=_preparation("offline"))
    if result["offline"]["memory_size"] < args.memory:
        print(f"pemj: diagnose: --memory {args.memory} is more than this scan's reachable training samples allow; "
              f"the offline models used a memory of {result['offline']['memory_size']}", file=sys.stderr)
    title = args.title or (config.dataset.authors_folder or config.dataset.path or config.sim.scene)
    result["source"] = {"scene": config.sim.scene, "scene_hash": dataset.manifest.get("scene_hash"),
                        "dataset": config.dataset.path, "jpeg_folder": config.dataset.authors_folder,
                        "camera": dataset.manifest.get("camera"),
                        "cae": {k: encoder.metadata.get(k) for k in ("dataset_fingerprint", "epochs", "seed")}
                        if getattr(encoder, "metadata", None) else None,
                        "cae_weights": config.cae.weights, "cae_architecture": config.cae.architecture,
                        "cae_epochs": config.cae.epochs, "title": title}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "diagnostics.json", json.dumps(result, indent=1, default=float) + "\n")
    atomic_write_text(out / "diagnostics.md", markdown_table(result, title))
    figure = plot_learnability(result, out / "learnability.png", title)
    c = result["criteria"]
    print(f"pemj: {title}: {'learnable' if result['learnable'] else 'not learnable'} "
          f"(offline F {c['forward_ratio']['value']:.2f} x predict-the-mean, limit {c['forward_ratio']['limit']}; "
          f"affine R2 {c['affine_r2']['value']:.2f}, limit {c['affine_r2']['limit']}); wrote {figure}")
    return 0


@_command("dataset")
def _cmd_dataset(args: argparse.Namespace) -> int:
    from pemj.world.gl import ensure_backend

    backend = ensure_backend()
    import numpy as np

    from pemj.world import dataset as ds
    from pemj.common.config import build_config

    from pemj.common.files import check_can_create

    config = build_config(args.config, args.sets)
    out = Path(args.out or config.dataset.path or ds.cache_path(config)).expanduser()
    check_can_create(out, "--out", "file")
    if args.jpeg_folder:
        check_can_create(args.jpeg_folder, "--jpeg-folder")
    for option, value in (("--contact-sheet", args.contact_sheet), ("--frame", args.frame),
                          ("--authors-pickle", args.authors_pickle)):
        if value:
            check_can_create(value, option, "file")
    if out.exists() and not args.force:
        data = ds.load_dataset(out, expected_scene_hash=ds.scene_hash(config.sim))
        print(f"pemj: {out} exists and matches the scene; kept it (--force rescans)")
    else:
        data = ds.scan(config.sim, config.dataset, progress=_preparation("dataset", f"scanning ({backend})"))
        ds.save_dataset(data, out)
        print(f"pemj: wrote {out} ({len(data):,} frames, test set of {len(data.test_indices)}, "
              f"scan {data.manifest['scan_wall_s']:.1f} s, {out.stat().st_size / 1e6:.1f} MB)")
    sheet = Path(args.contact_sheet) if args.contact_sheet else out.with_name(out.stem + "-contact.png")
    print(f"pemj: wrote {ds.contact_sheet(data, sheet)} (contact sheet)")
    if args.frame:
        places = data.places_mm()
        centre = int(np.argmin(np.sum((places - places.mean(axis=0)) ** 2, axis=1)))
        x, y = places[centre]
        print(f"pemj: wrote {ds.save_frame_png(data.frames[centre], args.frame)} "
              f"(frame at x={x:g} mm, y={y:g} mm, 8x)")
    if args.jpeg_folder:
        print(f"pemj: wrote {ds.write_jpeg_folder(data, args.jpeg_folder)} ({len(data):,} JPEG files)")
    if args.authors_pickle:
        print(f"pemj: wrote {ds.write_authors_pickle(data, args.authors_pickle)} ({len(data):,} frames in the authors' "
              "format)")
    return 0


@_command("bench")
def _cmd_bench(args: argparse.Namespace) -> int:
    import importlib

    args.sets = [*args.sets, *_shortcut_sets(args)]
    if args.repeats < 1:
        raise PemjError(f"--repeats must be at least 1, not {args.repeats}")
    if args.iterations is not None and args.part != "loop":
        raise PemjError(f"--iterations is for 'bench loop', not 'bench {args.part}'")
    if args.iterations is not None and args.iterations < 1:
        raise PemjError(f"--iterations must be at least 1, not {args.iterations}")
    name = f"pemj.bench.{args.part}"
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as error:
        if error.name != name:
            raise
        raise PemjError(f"benchmark '{args.part}' is not part of this pemj yet ({name} is missing)") from None
    return module.main(args)


_WRITE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS}
"""OS errors of a write that the machine, not pemj, refused: one line each (:func:`_write_error`)."""


def _write_error(error: OSError) -> str:
    """One line for a refused write: the file, why, and for a full disk the file system that is full and its free
    space (a full disk often leaves a few MB, reserved for root or below a block). A run's files
    are written atomically, so what was written before stays whole and a run resumes from its checkpoint."""
    import shutil

    from pemj.common.files import mount_point

    name = Path(error.filename) if error.filename else None
    where = f"{name}" if name else "a file"
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        full = "the file system" if name is None else f"the file system at {mount_point(name)}"
        free = f", {shutil.disk_usage(mount_point(name)).free / 1e6:,.1f} MB free" if name is not None else ""
        return (f"no space left to write {where} ({full} is full{free}); free some space there and run the same "
                "command again (a run continues with 'pemj run --resume RUN_DIR'; nothing written is lost)")
    return f"cannot write {where} ({error.strerror}); make it writable or choose another folder"


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    """How the command line shows a warning: one line, ``pemj: warning: …`` (no source line)."""
    return f"pemj: warning: {message}\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    import warnings

    warnings.formatwarning = _one_line_warning
    args = _parser().parse_args(argv)
    try:
        return _HANDLERS[args.command](args)
    except PemjError as error:
        print(f"pemj: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        if error.errno not in _WRITE_ERRORS:
            raise
        print(f"pemj: error: {_write_error(error)}", file=sys.stderr)
        return EXIT_USAGE
    except Terminated as stop:
        print(f"pemj: {str(stop) or 'terminated (SIGTERM)'}", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt as stop:
        print(f"pemj: {str(stop) or 'interrupted'}", file=sys.stderr)
        return EXIT_INTERRUPTED


def run_console() -> None:
    """The ``pemj`` console script and ``python -m pemj``: exit with :func:`main`'s status.

    After an interrupt that :func:`main` handled, the process ends at once with
    :data:`EXIT_INTERRUPTED` (the output flushed, the run's files already closed): CPython would
    otherwise end it by SIGINT instead whenever the KeyboardInterrupt had passed through an ``exec``
    of a string (a lazy import that builds a dataclass does one), whose flag for an unhandled
    interrupt outlives the handling.

    Output into a pipe whose reader has gone (``pemj numerics | head -1``) ends the command quietly with
    :data:`~pemj.common.errors.EXIT_BROKEN_PIPE`, as a shell's own tools do, instead of a traceback.

    A crash in C code (MuJoCo, Mesa, BLAS, numba) prints every thread's Python stack on stderr (faulthandler)
    instead of a bare "Segmentation fault", so that it says where it happened.
    """
    import faulthandler

    faulthandler.enable(all_threads=True)
    try:
        status = main()
    except BrokenPipeError:  # the reader went away (pemj … | head): stop quietly, as other Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(EXIT_BROKEN_PIPE) from None
    if status in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    raise SystemExit(status)


if __name__ == "__main__":
    run_console()
