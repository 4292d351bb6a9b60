"""The experiment: one run of the intrinsic-motivation loop (paper §2; AC §7.1).

Each iteration t (pemj's order, which follows the authors' code except where noted):

1. log the test-set MSE of F and I, measured before this iteration's training (AC §8.2);
2. select a goal from the goal slopes, in ``monitor.threshold_units`` (:class:`~pemj.motivation.monitor.GoalSelector`,
or
   the baseline rule ``selection.goal_rule`` names, :mod:`pemj.motivation.selection`; none under random motor babbling);
3. command: I(goal) + N(0, σ²) per actuator, or, with the greedy probability (always under random motor
   babbling), a uniform random command; both clamped to [0, 1]^N (AC §6.7; N = 2 on the gantry);
4. move the world to the command (``sim.world``): the gantry with real dynamics, whose samples
   are the measured carriage positions, one per ``sim.sample_spacing_mm`` of path; or the
   authors' look-up world, one sample per whole-mm point of a Bresenham line (AC §2.3, :mod:`pemj.world.lookup`);
5. offer every sample to the episodic memory, then render (or look up) and encode only the frames that
   are used: the newest ``models.recent_samples`` samples and those the memory takes;
6. every ``mse_update_period`` iterations: the forward MSE enters the MSE buffer, whose
   slope sets the goal-buffer size B and σ (AC §6.3–6.5);
7. on goal-directed iterations, the goal error ‖goal − F(I(goal))‖ (F before training, no
   noise, AC §6.2) enters that goal's buffer;
8. train F and I one epoch on the newest samples plus the memory (AC §3.6);
9. with moving goals, update the goal SOM with the newest codes (AC §5.2);
10. write one metrics row; every ``run.checkpoint_every`` iterations, a checkpoint.

The simulator, the learning stack and the monitor meet only here.
"""

from __future__ import annotations

import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pemj.common import numerics
from pemj.experiment.competence import CompetenceRecord, execute
from pemj.common.config import Config, config_to_dict
from pemj.common.errors import PemjError, Terminated
from pemj.motivation.monitor import (GoalErrorBuffers, GoalSelector, GoalSelectorFactory, MseMonitor, valence,
                          valence_scale)
from pemj.experiment.preparation import (Preparation, ResolvedRun, RunInputs, check_recorded_update_path, prepare,
                                         resolve)
from pemj.common.files import prepare_folder
from pemj.experiment.runlog import GANTRY_AXES, GOALS_FILE, MEMORY_FAR_SPACE, RUN_FILE, VIDEO_FILE, RunLock, RunLog
from pemj.common.seeding import Seeds
from pemj.motivation.selection import goal_selector_factory, observer, wants_current_errors

TIMED_PARTS = ("physics", "rendering", "encoding", "training", "goal_som", "evaluation", "monitoring", "logging",
               "competence")
"""Where an iteration's wall time goes; reported in run.json and by ``pemj bench loop``."""

Progress = Callable[[int, dict[str, Any]], None]
"""``progress(iteration, metrics_row)`` after each iteration (``iteration`` iterations done; the row's
``iteration`` is the one just run, ``iteration - 1``)."""
CheckpointListener = Callable[[int], None]
"""``on_checkpoint(iteration)`` once the checkpoint after ``iteration`` iterations is on disk, and after
``progress`` of that iteration: a listener that ships the folder then ships every listener's output
up to the checkpoint (e.g. the TensorBoard events, :mod:`pemj.experiment.tensorboard`)."""


@dataclass
class Timings:
    """Accumulated wall-clock seconds per part of the loop."""

    seconds: dict[str, float] = field(default_factory=lambda: {part: 0.0 for part in TIMED_PARTS})

    def add(self, part: str, since: float) -> float:
        now = time.perf_counter()
        self.seconds[part] += now - since
        return now


COUNTED_WORK = ("iterations", "move_samples", "frames_rendered", "training_samples")
"""What the loop counts beside its timings, so that cost can be read per unit of work: iterations counted,
samples recorded along the moves, frames rendered (or looked up, in the look-up world) and samples in
the online epochs (the recent window plus the memory)."""


@dataclass
class WorkCounts:
    """Accumulated counts of :data:`COUNTED_WORK`; :meth:`per_iteration` gives the means run.json reports."""

    counts: dict[str, int] = field(default_factory=lambda: {name: 0 for name in COUNTED_WORK})

    def add(self, move_samples: int, frames_rendered: int, training_samples: int) -> None:
        self.counts["iterations"] += 1
        self.counts["move_samples"] += move_samples
        self.counts["frames_rendered"] += frames_rendered
        self.counts["training_samples"] += training_samples

    def per_iteration(self) -> dict[str, float]:
        """Means per counted iteration (``{}`` before the first), and ``iterations_counted``: a run resumed
        from a checkpoint written before the counts existed counts from its resume on."""
        done = self.counts["iterations"]
        if done == 0:
            return {}
        return {"iterations_counted": done,
                **{name: round(self.counts[name] / done, 2) for name in COUNTED_WORK if name != "iterations"}}


class RecentWindow:
    """The newest ``size`` (motor (N,), code) samples of the whole sample stream (AC §3.6)."""

    def __init__(self, size: int, code_size: int, motor_size: int = 2) -> None:
        self.size = size
        self.motor = np.zeros((0, motor_size))
        self.codes = np.zeros((0, code_size), dtype=np.float32)

    def extend(self, motor: np.ndarray, codes: np.ndarray) -> None:
        self.motor = np.concatenate([self.motor, motor])[-self.size:]
        self.codes = np.concatenate([self.codes, codes])[-self.size:]

    def state(self) -> dict[str, np.ndarray]:
        return {"motor": self.motor.copy(), "codes": self.codes.copy()}

    def restore(self, state: dict[str, np.ndarray]) -> None:
        self.motor, self.codes = state["motor"].copy(), state["codes"].copy()


class Experiment:
    """One run, assembled from parts it is given: runs, checkpoints and logs.

    ``inputs``: the dataset, encoder and reference levels (:func:`pemj.experiment.preparation.prepare`);
    ``gantry``: the world and its camera (:class:`pemj.world.sim.Body`, the gantry or another body, a fake camera for
    tests without GL, or :class:`pemj.world.lookup.LookupWorld`; anything with their ``motor_names``/``reset``/``move``/
    ``render_states``/``state``/``restore``/``normalise``/``position``/``close``).
    ``goal_selector``: the goal-selection rule's factory (:data:`pemj.motivation.monitor.GoalSelectorFactory`);
    None: the rule ``selection.goal_rule`` names (:mod:`pemj.motivation.selection`; the paper's
    :class:`~pemj.motivation.monitor.GoalSelector` by default). ``selection.command_rule`` ``random_motor`` pursues no
    goal.
    The experiment takes over the gantry and closes it in :meth:`close`. Building one does no
    scanning, pretraining or file access; it encodes the test set and, with fixed goals, the
    training frames for the goal SOM.
    """

    def __init__(self, config: Config, inputs: RunInputs, gantry: Any,
                 goal_selector: GoalSelectorFactory | None = None) -> None:
        from pemj.learning.goals import GoalSOM
        from pemj.learning.memory import EpisodicMemory
        from pemj.learning.training import OnlineLearner

        self.config = config
        seeds = Seeds(config.run.seed)
        self.dataset, self.encoder, self.reference = inputs.dataset, inputs.encoder, inputs.reference
        test = self.dataset.test_indices
        self.gantry = gantry
        self.motor_names = tuple(gantry.motor_names)
        """The body's actuators (docs/bodies.md): ``x``, ``y`` on the gantry; N = their number."""
        self.motor_size = len(self.motor_names)
        if self.dataset.motor_size != self.motor_size:
            raise PemjError(f"the dataset holds {self.dataset.motor_size}-actuator poses, the body of "
                            f"{config.sim.scene} has {self.motor_size} actuators; use the body's own dataset "
                            "(clear dataset.path)")
        self.test_motor = self.gantry.normalise(self.dataset.positions_mm[test])
        looks = self.dataset.look_mm
        self.test_look_mm = None if looks is None else np.asarray(looks[test], dtype=np.float64)
        """Where the camera looks at each test pose, (n_test, 2) mm: the desk points the memory coverage counts
        (None: an older dataset of a body other than the gantry that did not record them)."""
        self.test_codes = self.encoder.encode(self.dataset.frames[test])
        self.gantry.reset()
        self.learner = OnlineLearner(config.models, seeds.torch_seed("models"), motor_size=self.motor_size)
        self.goal_som = GoalSOM(config.goals, config.cae.code_size, seeds.torch_seed("som"))
        if config.goals.fixed and inputs.initial_goals is not None:  # a rerun from a test-set file
            self.goal_som.restore({"weights": np.asarray(inputs.initial_goals, dtype=np.float64).reshape(
                config.goals.grid, config.goals.grid, config.cae.code_size), "pretrained": True})
        elif config.goals.fixed:
            train = self.dataset.train_indices()
            self.goal_som.pretrain(self.encoder.encode(self.dataset.frames[train]))
        self.n_goals = config.goals.grid ** 2
        self.memory = EpisodicMemory(config.memory, seeds.generator("memory"), motor_size=self.motor_size)
        self.memory_look_mm = np.full((self.memory.capacity, 2), np.nan)
        """Where the camera looked at each memory slot's sample, (capacity, 2) mm; NaN for a slot filled before a
        resume from a checkpoint that did not keep it."""
        if goal_selector is not None and config.selection.goal_rule != "paper":
            raise PemjError(f"a goal_selector factory replaces selection.goal_rule, which is "
                            f"{config.selection.goal_rule}; pass one of them, not both")
        self.selector = (goal_selector or goal_selector_factory(config))(self.n_goals, config.monitor,
                                                                         seeds.generator("goals"))
        self.observe_goal_error = observer(self.selector)
        self.random_motor = config.selection.command_rule == "random_motor"
        self.goal_buffers = GoalErrorBuffers(self.n_goals, config.monitor)
        self.mse_monitor = MseMonitor(config.monitor)
        self.command_rng = seeds.generator("command")
        self.window = RecentWindow(config.models.recent_samples, config.cae.code_size, self.motor_size)
        self.previous_command = self.gantry.normalise(self.gantry.position)
        self.iteration = 0
        self.stage_seconds = dict(inputs.stage_seconds)
        """Seconds the preparation of ``inputs`` took per stage (:class:`~pemj.experiment.preparation.RunInputs`)."""
        self.timings = Timings()
        self.work = WorkCounts()
        self.video_iterations: list[int] = []
        self.video_frames: list[np.ndarray] = []
        self.goal_history: list[tuple[int, np.ndarray, np.ndarray]] = []
        every = config.run.iterations // config.run.video_frames if config.run.video_frames else 0
        self.video_every = max(every, 1) if config.run.video_frames else 0
        self.competence: CompetenceRecord | None = None
        """The competence evaluations (:mod:`pemj.experiment.competence`), with ``evaluation.competence``."""
        self.test_goals = None
        if config.evaluation.competence:
            from pemj.world.outcome_goals import build_test_goals

            self.test_goals = inputs.test_goals if inputs.test_goals is not None else build_test_goals(
                self.gantry, config.evaluation)
            self.test_goal_codes = self.encoder.encode(self.test_goals.frames)
            self.competence = CompetenceRecord(config.evaluation, config.run.iterations,
                                               goal_look_mm=self.test_goals.look_mm,
                                               baseline_mm=dict(self.test_goals.baseline_mm))

    def memory_far_share(self) -> float | None:
        """Share of test points whose look point lies farther than :data:`pemj.experiment.diagnose.MEMORY_FAR_MM` from
        every
        memory sample's, on the desk (mm); None when a look point is unknown (a slot resumed from an older
        checkpoint on a body other than the gantry, or a dataset without them)."""
        from pemj.experiment.diagnose import memory_far_share

        looks = self.memory_look_mm[:len(self.memory)]
        if self.test_look_mm is None or np.isnan(looks).any():
            return None
        return memory_far_share(self.test_look_mm, looks)

    # --- one iteration -------------------------------------------------------------------------

    def step(self) -> dict[str, Any]:
        """Run iteration ``self.iteration`` and return its metrics row."""
        config, monitor_config = self.config, self.config.monitor
        t = self.iteration
        clock = time.perf_counter()
        forward_mse, inverse_mse = self.learner.evaluate(self.test_motor, self.test_codes)
        clock = self.timings.add("evaluation", clock)

        goal = None if self.random_motor else self._select_goal()
        if goal is None:
            intended = np.full(self.motor_size, np.nan)
        else:
            goal_code = self.goal_som.goals[goal]
            intended = np.clip(self.learner.predict_inverse(goal_code[None])[0], 0.0, 1.0)
        draw_greedy = self.command_rng.random()
        noise = self.command_rng.normal(0.0, 1.0, size=self.motor_size) * self.mse_monitor.sigma
        uniform = self.command_rng.random(self.motor_size)
        random_command = self.random_motor or draw_greedy < config.run.greedy_probability
        if random_command and t == 0 and monitor_config.authors_crash_on_first_random:
            raise PemjError("iteration 0 was a random command: the authors' code exits here "
                            "(docs/authors-code.md §6.7); set monitor.authors_crash_on_first_random=false to go on")
        command = uniform if random_command else np.clip(intended + noise, 0.0, 1.0)
        clock = self.timings.add("monitoring", clock)

        move = self.gantry.move(command)
        clock = self.timings.add("physics", clock)
        n_samples = len(move.positions)
        plan = self.memory.plan(n_samples)
        recent = range(max(0, n_samples - config.models.recent_samples), n_samples)
        used = sorted(set(recent) | {index for index, _ in plan})
        frames = self.gantry.render_states(move, used)
        clock = self.timings.add("rendering", clock)
        codes = self.encoder.encode(frames)
        clock = self.timings.add("encoding", clock)
        code_of = {index: codes[k] for k, index in enumerate(used)}
        for index, slot in plan:
            self.memory.write(slot, move.positions[index], code_of[index])
            self.memory_look_mm[slot] = move.look_mm[index]
        recent_codes = np.stack([code_of[index] for index in recent])
        self.window.extend(move.positions[recent.start:], recent_codes)

        mse_updated = t % monitor_config.mse_update_period == 0 and not (
            random_command and monitor_config.authors_skip_updates_on_random)
        if mse_updated:
            self.goal_buffers.resize(self.mse_monitor.update(forward_mse, self.goal_buffers.max_size))
        goal_error = None
        if not random_command:
            predicted = self.learner.predict_forward(intended[None])[0]
            goal_error = float(np.linalg.norm(goal_code - predicted))
            self.goal_buffers.append(goal, goal_error)
        if self.observe_goal_error is not None and goal is not None:
            self.observe_goal_error(goal, goal_error)
        slopes = self.goal_buffers.slopes()
        scaled_slopes = self.goal_buffers.scaled_slopes()
        clock = self.timings.add("monitoring", clock)

        train_motor = np.concatenate([self.window.motor, self.memory.motor])
        train_codes = np.concatenate([self.window.codes, self.memory.codes])
        self.learner.update(train_motor, train_codes)
        clock = self.timings.add("training", clock)
        self.work.add(n_samples, len(used), len(train_motor))
        if not config.goals.fixed:
            self.goal_som.update(self.window.codes)
        clock = self.timings.add("goal_som", clock)

        range_mm = config.sim.motor_range_mm
        path_mm = float(np.sum(np.linalg.norm(np.diff(move.look_mm, axis=0), axis=1)))
        if self.competence is not None:
            self.competence.experience.add(n_samples, len(plan), path_mm, getattr(move, "duration_s", 0.0))
        row = {
            "iteration": t,
            "forward_mse": forward_mse,
            "inverse_mse": inverse_mse,
            "goal": goal,
            "goal_error": goal_error,
            "random_command": random_command,
            "sigma": self.mse_monitor.sigma,
            "mse_slope": self.mse_monitor.slope,
            "mse_updated": mse_updated,
            "buffer_size": self.goal_buffers.max_size,
            "amplitude_mm": float(np.linalg.norm(command - self.previous_command) * range_mm),
            "path_mm": path_mm,
            **{f"command_{name}": command[k] for k, name in enumerate(self.motor_names)},
            **{f"intended_{name}": None if goal is None else intended[k] for k, name in enumerate(self.motor_names)},
            **{f"position_{name}": move.positions[-1, k] for k, name in enumerate(self.motor_names)},
            "settled": move.settled,
            "samples": n_samples,
            "memory_size": len(self.memory),
            "valence_system": valence(self.mse_monitor.scaled_slope, valence_scale(monitor_config)),
            "valence_goal": None if goal is None else valence(scaled_slopes[goal], valence_scale(monitor_config)),
            "mse_slope_scaled": self.mse_monitor.scaled_slope,
            "goal_slope_scaled": None if goal is None else scaled_slopes[goal],
            "look_x_mm": move.look_mm[-1, 0], "look_y_mm": move.look_mm[-1, 1],
            "heading_deg": move.heading_deg[-1],
        }
        lengths = self.goal_buffers.lengths()
        for g in range(self.n_goals):
            row[f"slope_goal_{g}"] = slopes[g]
            row[f"buffer_goal_{g}"] = lengths[g]
        if self.video_every and t % self.video_every == 0:
            self.video_iterations.append(t)
            self.video_frames.append(frames[-1])
        self.previous_command = command
        self.iteration += 1
        return row

    def _select_goal(self) -> int:
        """The goal rule's goal for this iteration; a rule that asks for them (:mod:`pemj.motivation.selection`) also
        gets
        every goal's current error ‖g − F(I(g))‖, (n_goals,) float64, from the models as they are now."""
        slopes = self.goal_buffers.scaled_slopes()
        if not wants_current_errors(self.selector):
            return self.selector.select(slopes)
        goals = np.asarray(self.goal_som.goals)
        commands = np.clip(self.learner.predict_inverse(goals), 0.0, 1.0)
        errors = np.linalg.norm(goals - self.learner.predict_forward(commands), axis=1).astype(np.float64)
        return self.selector.select(slopes, current_errors=errors)

    def evaluate_competence(self) -> bool:
        """Measure competence (:mod:`pemj.experiment.competence`) if a schedule asks for it after the iterations done so
        far;
        True when it did. Draws no random number and leaves the world and the models as they were."""
        if self.competence is None:
            return False
        points = self.competence.due(self.iteration)
        if not points:
            return False
        commands = self.learner.predict_inverse(self.test_goal_codes)
        reach = execute(commands, self.gantry, self.encoder.encode, self.test_goals, self.test_goal_codes)
        self.competence.add(self.iteration, points, reach)
        return True

    def close(self) -> None:
        """Free the camera's GL context (before interpreter exit, where OSMesa cannot free it)."""
        self.gantry.close()

    # --- goals for the exploration map ----------------------------------------------------------

    def record_goals(self) -> None:
        """Keep the goal codes, where I sends them and where the camera would look there: (n_goals, 32),
        (n_goals, N) and (n_goals, 2) mm."""
        goals = np.array(self.goal_som.goals, dtype=np.float64)
        commands = np.clip(self.learner.predict_inverse(goals), 0.0, 1.0)
        self.goal_history.append((self.iteration, goals, commands, self.gantry.look_at(commands)))

    # --- checkpoints ----------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        return {
            "iteration": self.iteration,
            "learner": self.learner.state(),
            "goal_som": self.goal_som.state(),
            "memory": self.memory.state(),
            "memory_look_mm": self.memory_look_mm[:len(self.memory)].copy(),
            "selector": self.selector.state(),
            "goal_buffers": self.goal_buffers.state(),
            "mse_monitor": self.mse_monitor.state(),
            "command_rng": self.command_rng.bit_generator.state,
            "gantry": self.gantry.state(),
            "window": self.window.state(),
            "previous_command": self.previous_command.copy(),
            "video": (list(self.video_iterations), [f.copy() for f in self.video_frames]),
            "goal_history": list(self.goal_history),
            "timings": dict(self.timings.seconds),
            "work_counts": dict(self.work.counts),
            "update_path": self.learner.update_path,
            **({"competence": self.competence.state()} if self.competence is not None else {}),
        }

    STATE_FIELDS = ("iteration", "learner", "goal_som", "memory", "selector", "goal_buffers", "mse_monitor",
                    "command_rng", "gantry", "window", "previous_command", "video", "goal_history", "timings")
    """What :meth:`restore` needs of a checkpoint (:meth:`state` writes these and more)."""

    def restore(self, state: dict[str, Any]) -> None:
        self.iteration = int(state["iteration"])
        self.learner.restore(state["learner"])
        self.goal_som.restore(state["goal_som"])
        self.memory.restore(state["memory"])
        self.memory_look_mm[:] = np.nan
        if "memory_look_mm" in state:
            self.memory_look_mm[:len(self.memory)] = state["memory_look_mm"]
        elif self.motor_names == GANTRY_AXES:  # an older checkpoint; on the gantry, look point = carriage
            self.memory_look_mm[:len(self.memory)] = self.memory.motor * self.config.sim.motor_range_mm
        self.selector.restore(state["selector"])
        self.goal_buffers.restore(state["goal_buffers"])
        self.mse_monitor.restore(state["mse_monitor"])
        self.command_rng.bit_generator.state = state["command_rng"]
        self.gantry.restore(state["gantry"])
        self.window.restore(state["window"])
        self.previous_command = np.array(state["previous_command"])
        self.video_iterations, self.video_frames = list(state["video"][0]), list(state["video"][1])
        self.goal_history = list(state["goal_history"])
        self.timings.seconds.update(state["timings"])
        self.work.counts.update(state.get("work_counts", {}))
        if self.competence is not None:
            if "competence" not in state:
                raise KeyError("competence (the checkpoint was written by a run without the competence evaluation)")
            self.competence.restore(state["competence"])

    def save_arrays(self, log: RunLog) -> None:
        if self.goal_history:
            looks = [entry[3] for entry in self.goal_history if len(entry) > 3]
            log.save_arrays(GOALS_FILE, {
                "iterations": np.array([entry[0] for entry in self.goal_history]),
                "goals": np.stack([entry[1] for entry in self.goal_history]),
                "commands": np.stack([entry[2] for entry in self.goal_history]),
                # a run resumed from a checkpoint of before the bodies has no look points for its earlier entries
                **({"looks_mm": np.stack(looks)} if len(looks) == len(self.goal_history) else {}),
            })
        if self.video_frames:
            log.save_arrays(VIDEO_FILE, {"iterations": np.array(self.video_iterations),
                                         "frames": np.stack(self.video_frames)})


def _checkpoint(experiment: Experiment, log: RunLog, status: str) -> None:
    log.flush_metrics()
    experiment.save_arrays(log)
    log.save_checkpoint(experiment.state())
    log.update_info(status=status, iterations_done=experiment.iteration,
                    timings_s={k: round(v, 3) for k, v in experiment.timings.seconds.items()},
                    work_per_iteration=experiment.work.per_iteration(),
                    memory_far_share=experiment.memory_far_share(), memory_far_space=MEMORY_FAR_SPACE)


class InterruptAtIterationEnd:
    """Ctrl-C (SIGINT) or SIGTERM during a run's iterations stops the run at the end of the current iteration.

    While entered, in the main thread and only for a signal whose handler is Python's default (SIGINT not
    ignored, as in a background job, and no program's own handler), the handler just records the request;
    :meth:`check`, called between iterations, then raises KeyboardInterrupt (SIGINT) or
    :class:`~pemj.common.errors.Terminated` (SIGTERM) from pemj's own code. So the interrupt is never raised inside
    a library's C code, which may swallow it (numba, torch and MuJoCo call back into Python) and let the run
    go on. A second signal raises at once, for a step that does not end.
    """

    DEFAULTS = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
    """The handlers this replaces: Python's own for SIGINT, the system's (end the process) for SIGTERM."""

    def __init__(self) -> None:
        self.requested: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "InterruptAtIterationEnd":
        if threading.current_thread() is threading.main_thread():
            for number, default in self.DEFAULTS.items():
                if signal.getsignal(number) is default:
                    self._previous[number] = signal.signal(number, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested is not None:
            self._raise(signum)
        self.requested = signum

    @staticmethod
    def _raise(signum: int) -> None:
        raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    def check(self) -> None:
        """Raise KeyboardInterrupt (or Terminated) if a Ctrl-C (or SIGTERM) came since entering."""
        if self.requested is not None:
            self._raise(self.requested)

    def __exit__(self, *exc: object) -> None:
        for number, previous in self._previous.items():
            signal.signal(number, previous)
        self._previous = {}


def run_experiment(experiment: Experiment, log: RunLog, progress: Progress | None = None,
                   resuming: bool = False, on_checkpoint: CheckpointListener | None = None) -> dict[str, Any]:
    """Run ``experiment`` to ``run.iterations``, writing into ``log``; returns run.json's content.

    Resumes from the log's checkpoint when there is one. Metrics rows after the checkpoint
    are discarded and recomputed, so the final metrics equal those of an uninterrupted run.
    ``on_checkpoint(iteration)`` is called after every checkpoint written (the last one included).
    With ``run.tensorboard``, a :class:`pemj.experiment.tensorboard.ScalarWriter` listens to the same two events
    before them and writes the scalars into ``RUN_DIR``.
    """
    checkpoint = log.load_checkpoint()
    if checkpoint is not None:
        try:
            experiment.restore(checkpoint)
        except (KeyError, ValueError, TypeError, IndexError) as error:
            raise PemjError(f"{log.folder}'s checkpoint does not fit this run ({type(error).__name__}: "
                            f"{str(error).splitlines()[0] if str(error) else 'damaged'}); delete checkpoint.npz "
                            "to restart the run from iteration 0") from None
        _note_update_path_change(log, checkpoint.get("update_path"), experiment)
        _note_numerics_change(log, experiment)
        _note_encode_device_change(log, experiment)
    else:
        experiment.record_goals()
    log.open_metrics(keep_rows=experiment.iteration)
    _competence(experiment, log, start=True)
    started = time.perf_counter()
    already = experiment.timings.seconds.copy()
    scalars = None
    try:
        with InterruptAtIterationEnd() as interrupt:
            if resuming:
                log.update_info(resumed=log.read_info().get("resumed", 0) + 1)
            if experiment.config.run.tensorboard:
                from pemj.experiment.tensorboard import ScalarWriter

                scalars = ScalarWriter(log.folder)
                progress = _chain(scalars.progress, progress)
                on_checkpoint = _chain(scalars.on_checkpoint, on_checkpoint)
            _loop(experiment, log, progress, on_checkpoint, interrupt)
    except KeyboardInterrupt as stop:
        log.close()
        cause = str(stop) or ("SIGTERM" if isinstance(stop, Terminated) else "SIGINT")  # a stop may name its cause
        log.update_info(status="interrupted", error=f"interrupted ({cause}); continue it with pemj run --resume")
        raise
    except Exception as error:
        log.close()
        log.update_info(status="failed", error=f"{type(error).__name__}: {error}".splitlines()[0])
        raise
    finally:
        log.close()
        if scalars is not None:
            scalars.close()
    wall = time.perf_counter() - started
    spent = {k: experiment.timings.seconds[k] - already[k] for k in TIMED_PARTS}
    return log.update_info(status="finished", error=None, iterations_done=experiment.iteration,
                           memory_far_share=experiment.memory_far_share(), memory_far_space=MEMORY_FAR_SPACE,
                           wall_s_last_session=round(wall, 3),
                           timings_s={k: round(v, 3) for k, v in experiment.timings.seconds.items()},
                           work_per_iteration=experiment.work.per_iteration(),
                           timings_last_session_s={k: round(v, 3) for k, v in spent.items()})


def _chain(first: Callable[..., None], then: Callable[..., None] | None) -> Callable[..., None]:
    """A listener that calls ``first``, then ``then`` (when given), with the same arguments."""
    if then is None:
        return first

    def both(*args: Any) -> None:
        first(*args)
        then(*args)

    return both


def numerics_record() -> dict[str, Any]:
    """This process's numeric environment for run.json's ``numerics`` (:func:`pemj.common.numerics.record`, with
    torch's read-back)."""
    from pemj.learning.training import torch_kernels

    return numerics.record(torch_kernels())


def _note_numerics_change(log: RunLog, experiment: Experiment) -> None:
    """Record in run.json's ``numerics_changes`` a resume on other numerics than the run started on (portable
    against native, or native on another CPU kind): the metrics are then no longer bit-exact with an
    uninterrupted run. Runs from before the record carry none."""
    info = log.read_info()
    before = info.get("numerics")
    if before is None:
        return
    now = numerics_record()
    if numerics.signature(before) == numerics.signature(now):
        return
    changes = info.get("numerics_changes", [])
    log.update_info(numerics_changes=[*changes, {"at_iteration": experiment.iteration,
                                                 "from": numerics.signature(before), "to": numerics.signature(now)}])


def _note_encode_device_change(log: RunLog, experiment: Experiment) -> None:
    """Record in run.json's ``encode_device_changes`` a resume that encodes on another device than the run
    started on (``cae.device: auto`` on a machine with another GPU, or none): codes then differ in the last
    bits, and the run is no longer bit-exact with an uninterrupted one. Runs from before the record carry none."""
    info = log.read_info()
    before = (info.get("cae") or {}).get("encode_device")
    now = experiment.encoder.metadata.get("encode_device")
    if before is None or now is None or before == now:
        return
    changes = info.get("encode_device_changes", [])
    log.update_info(encode_device_changes=[*changes, {"at_iteration": experiment.iteration, "from": before,
                                                      "to": now}])


def _note_update_path_change(log: RunLog, before: dict | None, experiment: Experiment) -> None:
    """Record in run.json's ``update_path_changes`` a resume whose update arithmetic (compiled epoch or
    autograd, numba or torch version, CPU) differs from the checkpoint's: the run goes on, but is no longer
    bit-exact with an uninterrupted one. Checkpoints from before this record carry none and are not compared."""
    now = experiment.learner.update_path
    if before is None or before == now:
        return
    changes = log.read_info().get("update_path_changes", [])
    log.update_info(update_path_changes=[*changes, {"at_iteration": experiment.iteration, "from": before, "to": now}])


def _loop(experiment: Experiment, log: RunLog, progress: Progress | None,
          on_checkpoint: CheckpointListener | None, interrupt: InterruptAtIterationEnd) -> None:
    """Iterate to ``run.iterations``, logging every row and checkpointing every ``run.checkpoint_every``;
    after each iteration ``progress``, then, after a checkpoint, ``on_checkpoint`` (both timed as logging);
    before each iteration, a Ctrl-C that came is raised (:class:`InterruptAtIterationEnd`)."""
    config = experiment.config
    while experiment.iteration < config.run.iterations:
        interrupt.check()
        row = experiment.step()
        _competence(experiment, log)
        clock = time.perf_counter()
        log.append_metrics(row)
        due = experiment.iteration % config.run.checkpoint_every == 0 or experiment.iteration == config.run.iterations
        if due:
            experiment.record_goals()
            _checkpoint(experiment, log, "running")
        if progress is not None:
            progress(experiment.iteration, row)
        if due and on_checkpoint is not None:
            on_checkpoint(experiment.iteration)
        experiment.timings.add("logging", clock)


def _competence(experiment: Experiment, log: RunLog, start: bool = False) -> None:
    """Evaluate competence when a schedule asks for it, and write competence.csv (timed as ``competence``); at the
    ``start`` of a session, also write the rows the checkpoint holds (a resume cuts the file back to them)."""
    clock = time.perf_counter()
    if experiment.competence is None:
        return
    if experiment.evaluate_competence() or start:
        experiment.competence.write(log.folder)
    experiment.timings.add("competence", clock)


def check_checkpoint(folder: str | Path, config: Config) -> None:
    """Refuse in one line, before a resume's plan, a checkpoint that cannot be restored: damaged, another run's, or
    lacking a field the experiment restores (e.g. written by hand, or by a pemj that kept less); a run with the
    competence evaluation also needs its competence record. A folder without a checkpoint passes."""
    log = RunLog(folder)
    state = log.load_checkpoint()
    if state is None:
        return
    needed = Experiment.STATE_FIELDS + (("competence",) if config.evaluation.competence else ())
    missing = [name for name in needed if name not in state]
    if missing:
        raise PemjError(f"{Path(folder) / 'checkpoint.npz'} lacks {', '.join(missing)}, so the run cannot go on from "
                        "it; delete it to restart the run from iteration 0")


def needs_gl(config: Config) -> bool:
    """Whether ``config``'s world renders its frames (``sim.world: gantry``); the look-up world reads them
    from the dataset. (A scan that is not cached yet needs GL in either world.)"""
    return config.sim.world == "gantry"


def build_world(config: Config, dataset: Any) -> Any:
    """The world ``sim.world`` names: the scene's body (:class:`~pemj.world.sim.Body`, the gantry by default) with the
    GL camera, or a :class:`~pemj.world.lookup.LookupWorld` over ``dataset`` (no GL)."""
    if config.sim.world == "lookup":
        from pemj.world.lookup import LookupWorld

        return LookupWorld(config.sim, dataset, config.dataset.grid_step_mm)
    from pemj.world.sim import Body

    return Body(config.sim, render=True)


def _assemble(resolved: ResolvedRun, preparation: Preparation | None, inputs: RunInputs | None,
              gantry: Any | None, goal_selector: GoalSelectorFactory | None) -> Experiment:
    """An :class:`Experiment` from the given parts; the missing ones are prepared (:func:`prepare`)
    or built (:func:`build_world`). A world that renders needs GL, checked before anything is prepared."""
    config = resolved.config
    if gantry is None and needs_gl(config):
        from pemj.world.gl import ensure_backend

        ensure_backend()
    inputs = inputs if inputs is not None else prepare(resolved, preparation)
    return Experiment(config, inputs, gantry if gantry is not None else build_world(config, inputs.dataset),
                      goal_selector)


def goal_selector_name(factory: GoalSelectorFactory | None) -> str | None:
    """What run.json's ``goal_selector`` records: None for the paper's rule, else the factory's import name."""
    if factory is None or factory is GoalSelector:
        return None
    return f"{getattr(factory, '__module__', None)}.{getattr(factory, '__qualname__', type(factory).__qualname__)}"


def start_run(config: Config, folder: str | Path, progress: Progress | None = None,
              preparation: Preparation | None = None, *, inputs: RunInputs | None = None,
              gantry: Any | None = None, on_checkpoint: CheckpointListener | None = None,
              goal_selector: GoalSelectorFactory | None = None, resolved: ResolvedRun | None = None) -> dict[str, Any]:
    """Assemble an experiment, create its run folder, and run it from iteration 0.

    ``inputs`` and ``gantry``: the parts to assemble it from (default: :func:`pemj.experiment.preparation.prepare`
    and the world ``sim.world`` names, :func:`build_world`); ``on_checkpoint``: see :func:`run_experiment`;
    ``goal_selector`` replaces the paper's goal-selection rule (:class:`Experiment`), and run.json then
    records its name as ``goal_selector`` (absent for the paper's rule).
    ``resolved``: the run's inputs as :func:`pemj.experiment.preparation.resolve` gave them for ``config`` (a caller
    that printed a plan from them hands them down); None resolves them here. Either way every input is checked
    before the folder is made; run.json records ``world`` and the scene's hash.
    The folder is locked (:class:`~pemj.experiment.runlog.RunLock`) before anything else, so two runs started on
    one folder at once give one run and one refusal. If the run cannot start, a folder this call
    created is removed again: bad input leaves nothing behind.
    """
    from datetime import datetime, timezone

    from pemj.world.gl import backend

    created_at = datetime.now(timezone.utc).isoformat(timespec="seconds")
    resolved = resolved if resolved is not None else resolve(config)
    if resolved.config != config:
        raise ValueError("start_run's resolved= was resolved from another config than the one it is to run")
    folder = Path(folder)
    created = prepare_folder(folder)
    lock = RunLock(folder)
    lock.acquire()
    started = False
    try:
        if (folder / RUN_FILE).exists():
            raise PemjError(f"{folder} already holds a run; continue it with 'pemj run --resume {folder}' "
                            f"or pass another --out")
        experiment = _assemble(resolved, preparation, inputs, gantry, goal_selector)
        selector_name = goal_selector_name(goal_selector)
        try:
            log = RunLog(folder)
            log.create(config_to_dict(config), {
                "created": created_at,
                "stage_times_s": dict(experiment.stage_seconds),
                "seed": config.run.seed,
                "world": config.sim.world,
                "motor_names": list(experiment.motor_names),
                "gl_backend": backend() if needs_gl(config) else None,
                "dataset_scene_hash": experiment.dataset.manifest.get("scene_hash"),
                "scene_hash": resolved.world.scene_hash,
                "compiled_adadelta": experiment.learner.uses_compiled_kernels,
                "update_path": experiment.learner.update_path,
                "numerics": numerics_record(),
                "cae": {**{key: experiment.encoder.metadata.get(key)
                           for key in ("cae_file", "cae_source", "dataset_fingerprint", "scene_hash", "epochs", "seed",
                                       "train_device", "encode_device")}, "device": config.cae.device},
                "reference": experiment.reference,
                **({"goal_selector": selector_name} if selector_name else {}),
            })
            started = True
            return run_experiment(experiment, log, progress, on_checkpoint=on_checkpoint)
        finally:
            experiment.close()
    except BaseException:
        if created and not started:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    finally:
        lock.release()


def check_same_scene(resolved: ResolvedRun, info: dict[str, Any], folder: str | Path) -> None:
    """Refuse, in one line, to resume a run whose scene files changed since it started (an edited MJCF, a gain
    changed): the rest of the run would go on in another world, with a rescan and a new CAE, and say nothing.
    Compared with run.json's ``scene_hash``; a run made before that field with its scanned dataset's. Nothing to
    compare where the scene does not matter (the look-up world over given frames)."""
    now = resolved.world.scene_hash
    if now is None:
        return
    recorded = info.get("scene_hash")
    if recorded is None and resolved.world.scanned:
        recorded = info.get("dataset_scene_hash")
    if recorded is not None and now != recorded:
        raise PemjError(f"the files of {resolved.config.sim.scene} changed since {folder} started (scene hash "
                        f"{recorded} then, {now} now), so resuming would go on in another world; restore them as they "
                        "were, or start a new run")


def resume_run(folder: str | Path, progress: Progress | None = None,
               preparation: Preparation | None = None, *, inputs: RunInputs | None = None,
               gantry: Any | None = None, on_checkpoint: CheckpointListener | None = None,
               goal_selector: GoalSelectorFactory | None = None, resolved: ResolvedRun | None = None) -> dict[str, Any]:
    """Continue the run in ``folder`` from its last checkpoint (or from the start if it has none),
    holding its lock; ``resumed`` in run.json counts the resumes that got going. The other
    arguments are those of :func:`start_run` (``resolved``, if given, was resolved from the folder's
    config.yaml); ``goal_selector`` must be the rule the run was started with (run.json's ``goal_selector``)."""
    from pemj.common.config import config_from_dict

    log = RunLog(folder)
    info = log.read_info()
    started_with = info.get("goal_selector")
    if started_with != goal_selector_name(goal_selector):
        if started_with is None:
            raise PemjError(f"{folder} was started with the paper's goal selection; resume it without goal_selector")
        raise PemjError(f"{folder} was started with goal selector {started_with}; resume it from Python with "
                        "pemj.api.resume_experiment(folder, goal_selector=<that factory>)")
    config = config_from_dict(log.read_config(), str(Path(folder) / "config.yaml"))
    if info.get("status") == "finished" and info.get("iterations_done") == config.run.iterations:
        return {**info, "ran": False}  # a finished run is left as it is, and needs no write access
    with RunLock(Path(folder)):
        log.remove_stale_temporaries()
        info = log.read_info()
        if info.get("status") == "finished" and info.get("iterations_done") == config.run.iterations:
            return {**info, "ran": False}  # it finished while this call waited for its lock
        resolved = resolved if resolved is not None else resolve(config)
        check_recorded_update_path(info)
        check_same_scene(resolved, info, folder)
        experiment = _assemble(resolved, preparation, inputs, gantry, goal_selector)
        log.update_info(stage_times_s_last_session=dict(experiment.stage_seconds))
        try:
            return run_experiment(experiment, log, progress, resuming=True, on_checkpoint=on_checkpoint)
        finally:
            experiment.close()
