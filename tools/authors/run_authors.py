"""Run the authors' program as published, on pemj's frames, and collect what it logs (issue 37).

    python tools/authors/run_authors.py --authors-code ../shared/authors-code --work runs/authors \
        --experiment 4 --runs 5 --iterations 5000

``--authors-code`` is a checkout of guidoschillaci/prediction_error_dynamics (its ``scripts/`` folder is imported
from there; nothing of it is copied). ``--work`` must hold ``romi_data/compressed_dataset.pkl``, written by pemj from
its own frames (``pemj dataset --authors-pickle WORK/romi_data/compressed_dataset.pkl``); optionally
``pretrained_models/`` with their CAE files, else their program trains its own. Each run goes to
``WORK/exp<E>/run_<R>/`` as their driver lays it out, with ``harness.json`` (seeds drawn, wall times, the shims
applied, the versions) and ``observed.csv`` (samples, memory sizes and random commands per iteration, read
without touching their state: :class:`Observer`) beside their own logs.

This file runs in a virtual environment of its own (``requirements.txt``), not pemj's: their program needs
TensorFlow and Keras 2. It changes none of their files and none of their algorithm; the shims below only let
today's Python, NumPy, TensorFlow and doepy import their code (README.md lists each with its reason).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import platform
import sys
import time
import types
from pathlib import Path

PAPER_EXPERIMENTS = {e: {"fixed_goal_som": bool(e & 1), "fixed_expl_noise": bool(e & 2),
                         "random_cmd_rate": 0.03 if e & 4 else 0.0} for e in range(8)}
"""The paper's experiments 0-7 as the three factors of the authors' design (their doepy full factorial over
fixed_goal_som {0, 1}, fixed_expl_noise {0, 1}, random_cmd_rate {0, 0.03}, the first factor varying fastest):
exp4 = moving goals, adaptive noise, 3 % random commands; exp7 = fixed goals, fixed noise, 3 %."""

REMOVED_NUMPY_ALIASES = {"int": int, "float": float, "bool": bool, "object": object, "str": str, "complex": complex}
"""NumPy's aliases of Python's types, removed in NumPy 1.24 (``np.int`` and the like); their code uses ``np.int``
(``Cam_sim.round2mul``) and ``np.bool`` (``RomiDataLoader.load_data``)."""


def apply_shims() -> list[str]:
    """What today's libraries need for their code to import, and nothing else; returns what was applied."""
    import numpy as np

    applied = []
    for name, value in REMOVED_NUMPY_ALIASES.items():
        if name not in np.__dict__:
            setattr(np, name, value)
            applied.append(f"numpy.{name} -> {value.__name__}")
    import tf_keras

    keras_modules = {"tensorflow.python.keras": tf_keras, "tensorflow.python.keras.models": tf_keras.models,
                     "tensorflow.python.keras.layers": tf_keras.layers,
                     "tensorflow.python.keras.backend": tf_keras.backend}
    if not hasattr(tf_keras.models, "Input"):  # their models.py imports Input from models, as Keras 2.2 allowed
        tf_keras.models.Input = tf_keras.layers.Input
        applied.append("tf_keras.models.Input -> tf_keras.layers.Input")
    for name, module in keras_modules.items():
        sys.modules[name] = module
    applied.append("tensorflow.python.keras[.models, .layers, .backend] -> tf_keras")
    try:
        importlib.import_module("pyDOE")
    except ImportError:
        sys.modules["pyDOE"] = importlib.import_module("pyDOE2")
        applied.append("pyDOE -> pyDOE2 (doepy imports pyDOE)")
    import matplotlib

    matplotlib.use("Agg")
    applied.append("matplotlib backend Agg (no display)")
    return applied


def load_their_program(authors_code: Path) -> types.ModuleType:
    """Their ``scripts/main.py`` as a module (its ``__main__`` block does not run), with ``scripts/`` on the path."""
    scripts = authors_code / "scripts"
    if not (scripts / "main.py").is_file():
        raise SystemExit(f"{authors_code} holds no scripts/main.py; pass a checkout of "
                         "guidoschillaci/prediction_error_dynamics with --authors-code")
    sys.path.insert(0, str(scripts))
    return importlib.import_module("main")


OBSERVED_COLUMNS = ("iteration", "wall_s", "samples", "memory_fwd", "memory_inv", "random_command")
"""``observed.csv``: at the start of each iteration (their ``log_MSE`` call) the wall seconds since the first, the
samples generated so far (``len(pos)``), the two memories' sizes, and whether the previous iteration's command
was random (their ``random_cmd_flag``); one more row after the last iteration."""


class Observer:
    """Reads their program's state at each iteration's start without touching it: wraps their ``log_MSE`` (an
    instance attribute set on the one ``GoalBabbling``), calls it unchanged, draws no random number."""

    def __init__(self, babbling) -> None:
        self.babbling = babbling
        self.rows: list[tuple] = []
        self.began: float | None = None
        original = babbling.log_MSE

        def observed_log_mse(*args, **kwargs):
            self.record()
            return original(*args, **kwargs)

        babbling.log_MSE = observed_log_mse

    def record(self) -> None:
        now = time.perf_counter()
        self.began = now if self.began is None else self.began
        b = self.babbling
        self.rows.append((int(b.iteration), round(now - self.began, 4), len(b.pos),
                          len(b.models.memory_fwd.input_variables), len(b.models.memory_inv.input_variables),
                          int(bool(getattr(b, "random_cmd_flag", False)))))

    def write(self, path: Path) -> None:
        lines = [",".join(OBSERVED_COLUMNS)] + [",".join(str(value) for value in row) for row in self.rows]
        path.write_text("\n".join(lines) + "\n")


def run_one(program: types.ModuleType, work: Path, experiment: int, run: int, iterations: int) -> dict:
    """One run of their program for the paper's ``experiment``, laid out as their driver lays it out."""
    import numpy as np

    folder = work / f"exp{experiment}" / f"run_{run}"
    for sub in ("models", "results", "plots"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    parameters = program.Parameters()
    parameters.set("doe_experiment_id", experiment)
    parameters.set("run_id", run)
    parameters.set("directory_romi_dataset", str(work / "romi_data") + "/")
    parameters.set("directory_main", str(folder) + "/")
    parameters.set("directory_models", str(folder / "models") + "/")
    parameters.set("directory_pretrained_models", str(work / "pretrained_models") + "/")
    parameters.set("directory_results", str(folder / "results") + "/")
    parameters.set("directory_plots", str(folder / "plots") + "/")
    for key, value in PAPER_EXPERIMENTS[experiment].items():
        parameters.set(key, value)
    parameters.set("single_run_duration", iterations)
    pretrained = work / "pretrained_models"
    som_trained_here = PAPER_EXPERIMENTS[experiment]["fixed_goal_som"] and not (pretrained / "goal_som.h5").is_file()
    if som_trained_here:  # their repository ships no goal_som.h5; their own offline path makes it (AC §4.2)
        parameters.set("train_som_offline", True)
    pretrained.mkdir(exist_ok=True)  # their initialise draws decoded test frames there
    for name in ("autoencoder.h5", "encoder.h5", "decoder.h5", "goal_som.h5"):
        if (pretrained / name).is_file():
            (folder / "models" / name).write_bytes((pretrained / name).read_bytes())
    started = time.perf_counter()
    babbling = program.GoalBabbling(parameters)
    prepared = time.perf_counter()
    os.chdir(folder)
    babbling.initialise(parameters)
    seed_state = np.random.get_state()  # their initialise reseeds from the clock: record what it drew
    observer = Observer(babbling)
    began = time.perf_counter()
    exit_code = None
    with (folder / "program.log").open("a") as log, contextlib.redirect_stdout(log):
        try:
            babbling.run_babbling()
        except SystemExit as stop:  # their program exits on a random command at iteration 0 (AC §6.7)
            exit_code = stop.code
    observer.record()
    ended = time.perf_counter()
    observer.write(folder / "observed.csv")
    babbling.clear_session()
    done = observer.rows[-1][0]
    return {"experiment": experiment, "run": run, "iterations": iterations, "iterations_done": done,
            "exited": exit_code, "goal_som_trained_offline_here": som_trained_here,
            "numpy_seed_after_initialise": {"key_head": [int(k) for k in seed_state[1][:4]], "pos": int(seed_state[2])},
            "wall_s": {"loading": round(prepared - started, 3), "initialise": round(began - prepared, 3),
                       "iterations": round(ended - began, 3)},
            "s_per_iteration": round((ended - began) / max(done, 1), 4)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--authors-code", required=True, type=Path, help="a checkout of their repository")
    parser.add_argument("--work", required=True, type=Path, help="holds romi_data/compressed_dataset.pkl")
    parser.add_argument("--experiment", type=int, required=True, choices=range(8), help="the paper's 0-7")
    parser.add_argument("--runs", type=int, default=5, help="runs (their own number: 5)")
    parser.add_argument("--first-run", type=int, default=0, help="the first run's number (to continue)")
    parser.add_argument("--iterations", type=int, default=5000, help="iterations a run (theirs: 5000)")
    args = parser.parse_args()
    work = args.work.resolve()
    if not (work / "romi_data" / "compressed_dataset.pkl").is_file():
        raise SystemExit(f"{work}/romi_data/compressed_dataset.pkl is missing; write it with pemj: pemj dataset "
                         f"--authors-pickle {work}/romi_data/compressed_dataset.pkl")
    shims = apply_shims()
    program = load_their_program(args.authors_code.resolve())
    import numpy as np
    import tensorflow as tf

    records = []
    for run in range(args.first_run, args.first_run + args.runs):
        finished = work / f"exp{args.experiment}" / f"run_{run}" / "harness.json"
        if finished.is_file() and json.loads(finished.read_text()).get("iterations") == args.iterations:
            print(f"harness: exp{args.experiment} run {run}: finished before, left as it is", flush=True)
            continue  # their program cannot resume: a run killed before its harness.json is run again whole
        record = run_one(program, work, args.experiment, run, args.iterations)
        record.update(shims=shims, versions={"python": platform.python_version(), "numpy": np.__version__,
                                             "tensorflow": tf.__version__},
                      machine=platform.processor() or platform.machine(), cores=os.cpu_count())
        folder = work / f"exp{args.experiment}" / f"run_{run}"
        (folder / "harness.json").write_text(json.dumps(record, indent=2) + "\n")
        records.append(record)
        ended = f", exited at iteration {record['iterations_done']}" if record["exited"] is not None else ""
        print(f"harness: exp{args.experiment} run {run}: {record['iterations_done']} iterations, "
              f"{record['s_per_iteration'] * 1000:.0f} ms an iteration{ended}; their output in {folder}/program.log",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
