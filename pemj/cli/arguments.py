"""The argument parser of every sub-command, and the flags they share."""

from __future__ import annotations

import argparse
import sys

from pemj.common.errors import EXIT_USAGE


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
