"""``pemj run``: one experiment, or a resumed one."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pemj.cli.arguments import _shortcut_sets
from pemj.cli.durations import _duration
from pemj.cli.plan import _plan, _smoke_test_note
from pemj.cli.progress import _Doing, _Heartbeat, _progress_bar, _RunPreparation, _world_label
from pemj.cli.registry import _command
from pemj.common.errors import PemjError, Terminated


def _run_folder(args: argparse.Namespace, seed: int) -> Path:
    if args.out:
        return Path(args.out)
    stem = "-".join(Path(path).stem for path in args.config) or "default"
    return Path("runs") / f"{stem}-seed{seed}"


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
    from pemj.experiment.loop import check_checkpoint, check_same_scene, resume_run, start_run
    from pemj.experiment.preparation import check_recorded_update_path, resolve
    from pemj.experiment.runlog import RunLog
    from pemj.presentation.plots import plot_run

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
        info, start, finished_before = {}, 0, False
    if finished_before:  # a finished run is left as it is: nothing is written, the figures are not redrawn
        figures = (f"its figures are in {folder / 'figures'}; redraw them with 'pemj plot {folder}'"
                   if (folder / "figures").is_dir() else f"it has no figures yet; draw them with 'pemj plot {folder}'")
        print(f"pemj: {folder} had already finished its {start} iterations; nothing was run ({figures}; to run it "
              "longer, start a new run with --iterations N and another --out)")
        print(_final_mse_line(folder, info))
        return 0
    resolved = resolve(config)  # every input checked once, before the plan, and handed down
    if args.resume:  # refused before the plan: a damaged metrics file, a checkpoint that does not fit it, a scene
        RunLog(folder).read_metrics()  # changed since the run began, arithmetic this version no longer has
        check_recorded_update_path(info)
        check_checkpoint(folder, config)
        check_same_scene(resolved, info, folder)
    preparation = _RunPreparation(resolved, _plan(resolved, folder, start, not args.no_plots, info.get("cae")))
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
            info = resume_run(folder, first_then_update, preparation, resolved=resolved)
        else:
            info = start_run(config, folder, first_then_update, preparation, resolved=resolved)
    except KeyboardInterrupt as stop:
        heartbeat.stop()
        close()
        raise type(stop)(_interrupted_line(folder, isinstance(stop, Terminated))) from None
    finally:
        heartbeat.stop()
        close()
    ran = time.monotonic() - began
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
