"""What long work shows while it goes, in one place for every command and for :func:`pemj.api.run_grid`:
a progress bar on a terminal, and plain lines into a log file (every :data:`LOG_LINE_SECONDS`, with the
pace measured and the time left), for a run, a grid and the preparation of a world."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pemj.cli.durations import _duration
from pemj.cli.plan import _training_note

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

    def __init__(self, resolved, plan: list[str]) -> None:
        self.resolved = resolved
        """The run's :class:`pemj.experiment.preparation.ResolvedRun`."""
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
                    print(_training_note(self.resolved), file=sys.stderr, flush=True)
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


def prepare_with_progress(resolved, prefix: str = "pemj: preparing"):
    """:func:`pemj.experiment.preparation.prepare` of a resolved run as ``pemj run`` does it, for the other commands
    that prepare a world (the benchmarks): a bar or a log line for each stage that works (scan, CAE, offline F), the
    note before a CAE is trained, and a heartbeat line every :data:`LOG_LINE_SECONDS` into a log, so that a scan of
    minutes is never silent. Returns the :class:`pemj.experiment.preparation.RunInputs`."""
    from pemj.experiment.preparation import prepare

    preparation = _RunPreparation(resolved, [])
    heartbeat = _Heartbeat(preparation, prefix)
    try:
        return prepare(resolved, preparation)
    finally:
        heartbeat.stop()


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

        from pemj.experiment.grid.runs import PROGRESS_EVERY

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
    from pemj.experiment.grid.runs import SILENT_STOP_S

    stacks = f"; its stacks are in {payload['stacks']}" if payload.get("stacks") else ""
    if payload.get("node"):  # a Ray task: where it runs, alive or not, the driver cannot see
        worker = f"its Ray task (pid {payload.get('pid')} on {payload['node']}) is still running"
    else:
        worker = f"its worker (pid {payload.get('pid')}) is alive"
    return (f"pemj: run {name} has sent no progress for {payload['silent_s'] / 60.0:.1f} min; {worker}{stacks}; it "
            f"is stopped as hung after {SILENT_STOP_S / 60.0:.0f} min of silence")


def _iterations_of(spec) -> int:
    return spec.config().run.iterations
