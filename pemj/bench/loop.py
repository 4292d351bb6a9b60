"""``pemj bench loop``: the whole experiment loop, and where its time goes.

Runs the configured experiment (default: configs/exp4.yaml's settings if passed with
``--config``) for ``--iterations`` iterations into a temporary run folder, ``--repeats`` times,
and prints the median wall time per iteration, the share of each part of the loop (physics,
rendering, encoding, training, goal SOM, evaluation, monitoring, logging), and the projected
time of a full run. The dataset and CAE are prepared before timing starts.

The world is the configured one (``--set sim.world=lookup`` for the authors' look-up world, docs/worlds.md);
there "physics" is the Bresenham line and the grid rounding, and "rendering" the look-up of the frames. The
body is the scene's (``--set sim.scene=scene_v3_arm3.xml`` for the 3-joint arm, docs/bodies.md).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time

from pemj.common.config import build_config


def main(args: argparse.Namespace) -> int:
    from pemj.world.gl import ensure_backend

    backend = ensure_backend(required=False)
    from pemj.common.config import config_to_dict
    from pemj.experiment.loop import TIMED_PARTS, Experiment, build_world, needs_gl, run_experiment
    from pemj.experiment.preparation import resolve
    from pemj.cli.progress import prepare_with_progress
    from pemj.experiment.runlog import RunLog

    iterations = args.iterations or 200
    config = build_config(args.config, list(args.sets) + [f"run.iterations={iterations}",
                                                          f"run.checkpoint_every={iterations}"])
    full = build_config(args.config, list(args.sets)).run.iterations
    resolved = resolve(config)
    if needs_gl(config):
        backend = ensure_backend()
    inputs = prepare_with_progress(resolved, "pemj: bench: preparing")
    per_iteration, parts = [], []
    for repeat in range(args.repeats):
        experiment = Experiment(config, inputs, build_world(config, inputs.dataset))
        with tempfile.TemporaryDirectory(prefix="pemj-bench-") as folder:
            log = RunLog(folder)
            log.create(config_to_dict(config), {"seed": config.run.seed, "motor_names": list(experiment.motor_names)})
            started = time.perf_counter()
            run_experiment(experiment, log)
            wall = time.perf_counter() - started
        experiment.close()
        per_iteration.append(wall / iterations)
        parts.append({part: experiment.timings.seconds[part] / iterations for part in TIMED_PARTS})
        work = experiment.work.per_iteration()
    median = statistics.median(per_iteration)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, GL {backend or 'none'}")
    print(f"world: {config.sim.world}; body: {config.sim.scene} ({len(experiment.motor_names)} actuators: "
          f"{', '.join(experiment.motor_names)})")
    print(f"config: {' '.join(args.config) or 'defaults'}; {iterations} iterations x {args.repeats} repeats")
    print(f"per iteration (median): {median * 1e3:.1f} ms  ->  {full} iterations: {median * full / 60:.1f} min")
    for part in TIMED_PARTS:
        value = statistics.median(p[part] for p in parts)
        print(f"  {part:<11} {value * 1e3:7.2f} ms  {100 * value / median:5.1f} %")
    print(f"per iteration (means of the last repeat): {work['move_samples']:.1f} samples along the move, "
          f"{work['frames_rendered']:.1f} frames rendered, {work['training_samples']:.0f} training samples")
    if experiment.competence is not None and experiment.competence.measurements:
        _competence_projection(config, experiment, parts, median, full, work)
    return 0


def _competence_projection(config, experiment, parts, median, full, work) -> None:
    """The competence evaluation's cost per measurement and its share of a whole run of ``full`` iterations
    (a short bench run over-weights it: its measurement at iteration 0 counts against few iterations)."""
    import statistics

    iterations = config.run.iterations
    competence = statistics.median(p["competence"] for p in parts)
    per_measurement = competence * iterations / experiment.competence.measurements
    loop_only = median - competence
    count = experiment.competence.evaluations_in_run(full, work["move_samples"])
    share = count * per_measurement / (full * loop_only + count * per_measurement)
    e = config.evaluation
    print(f"competence: {len(experiment.test_goals)} goals, {per_measurement * 1e3:.0f} ms a measurement; a "
          f"{full}-iteration run at {work['move_samples']:.0f} samples an iteration makes {count:.0f} (every "
          f"{e.every} iterations and every {e.every_samples:,} samples): {100 * share:.1f} % of its time"
          + ("" if iterations >= full else
             f", at these {iterations} iterations' cost and pace (a whole run's later iterations train on a full "
             "memory and cost more, so its share is lower; a finished run's run.json timings_s has it)"))
