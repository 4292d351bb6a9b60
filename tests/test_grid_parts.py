"""Parts of the grid that need no GL: the progress bar and the folder swap."""

from pathlib import Path

import pytest

from pemj.cli.progress import _GridProgress
from pemj.experiment.grid import GridRecord, plan_grid
from pemj.experiment.grid.ray_tasks import _replace_folder, _tar_folder
from pemj.experiment.grid.runs import PROGRESS_EVERY
from pemj.common.files import recover_folder_swap

TINY = str(Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml")


def test_skipped_and_resumed_work_is_initial_not_rate():
    specs = plan_grid([TINY], 3, iterations=100)
    with _GridProgress(specs) as progress:
        progress.on_event("skipped", "tiny/seed0", None)
        progress.on_event("start", "tiny/seed1", None)
        progress.on_event("progress", "tiny/seed1", 60 + PROGRESS_EVERY)
        progress.on_event("start", "tiny/seed2", None)
        progress.on_event("progress", "tiny/seed2", PROGRESS_EVERY)
        progress.on_event("progress", "tiny/seed2", 3 * PROGRESS_EVERY)
        assert progress.bar.initial == 100 + 60
        assert progress.bar.n == 100 + 60 + PROGRESS_EVERY + 3 * PROGRESS_EVERY
        progress.on_event("finished", "tiny/seed1", {"status": "finished"})
        progress.on_event("failed", "tiny/seed2", {"status": "failed", "error": "RuntimeError: boom"})
        assert progress.bar.n == 100 + 100 + 3 * PROGRESS_EVERY
        assert progress.bar.total == 300


def test_a_resumed_grid_log_says_the_finished_runs_once_and_paces_from_the_first_iteration(monkeypatch, capsys):
    """Into a log: the runs found finished in one line (not "1 of 4 runs done" while six more are read), and a
    pace that leaves the preparation out, with no time left until the pace has been measured for a minute."""
    import re
    import time

    clock = [1000.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    specs = plan_grid([TINY], 4, iterations=100)
    with _GridProgress(specs) as progress:
        progress.on_event("skipped", "tiny/seed0", None)
        progress.on_event("skipped", "tiny/seed1", None)
        progress.on_event("preparing", "dataset", None)
        clock[0] += 300.0  # five minutes of scanning: not part of the pace
        progress.on_event("start", "tiny/seed2", None)
        progress.on_event("progress", "tiny/seed2", PROGRESS_EVERY)
        clock[0] += 40.0
        progress.on_event("progress", "tiny/seed2", 5 * PROGRESS_EVERY)
        clock[0] += 40.0
        progress.on_event("progress", "tiny/seed2", 9 * PROGRESS_EVERY)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "pemj: grid: 2 of 4 runs already finished, left as they are (200 of 400 iterations)"
    assert not any(re.search(r"\b1 of 4 runs done", line) for line in lines)
    paced = [line for line in lines if "it/s this session" in line]
    assert paced[0].endswith(f", {4 * PROGRESS_EVERY / 40.0:.1f} it/s this session"), "no time left before a minute"
    assert paced[1].endswith(f", {8 * PROGRESS_EVERY / 80.0:.1f} it/s this session, about "
                             f"{(400 - 200 - 9 * PROGRESS_EVERY) / (8 * PROGRESS_EVERY / 80.0) / 60.0:.1f} min left")
    final = lines[-1]
    assert final.startswith(f"pemj: grid: {200 + 9 * PROGRESS_EVERY}/400 iterations")
    assert final.endswith(f", {8 * PROGRESS_EVERY / 80.0:.1f} it/s this session")


def test_a_folder_swap_killed_between_its_renames_is_undone(tmp_path):
    folder = tmp_path / "exp0" / "seed0"
    folder.mkdir(parents=True)
    (folder / "metrics.csv").write_text("old\n")
    archive = _tar_folder(folder)
    (folder / "metrics.csv").write_text("newer\n")
    _replace_folder(archive, folder)
    assert (folder / "metrics.csv").read_text() == "old\n"
    assert sorted(p.name for p in folder.parent.iterdir()) == ["seed0"]

    folder.rename(folder.with_name(".seed0.previous"))
    (tmp_path / "exp0" / ".seed0.incoming").mkdir()
    recover_folder_swap(folder)
    assert (folder / "metrics.csv").read_text() == "old\n"
    assert sorted(p.name for p in folder.parent.iterdir()) == ["seed0"]


def test_grid_record_keeps_every_session(tmp_path):
    specs = plan_grid([TINY], 2, iterations=10)
    record = GridRecord(tmp_path, specs, "local", 2)
    record.update("tiny/seed0", status="finished", ran_this_session=True, wall_s=3.0)
    record.finish(4.0)
    record = GridRecord(tmp_path, specs, "local", 2)
    record.update("tiny/seed0", ran_this_session=False)
    record.update("tiny/seed1", status="finished", ran_this_session=True, wall_s=5.0)
    record.finish(6.0)
    history = record.data["session_history"]
    assert [(s["wall_s"], s["run_wall_s_sum"], s["runs"]) for s in history] == [(4.0, 3.0, 1), (6.0, 5.0, 1)]
    assert record.data["sessions"] == 2 and record.data["wall_s"] == 6.0


def test_a_grid_of_fewer_seeds_into_the_folder_keeps_the_other_runs_records(tmp_path):
    """`pemj grid --seeds 2` into a folder an earlier `--seeds 3` filled: seed2's record (its wall time) is kept
    under other_runs, not dropped, and comes back to runs when a later plan holds it again."""
    three = plan_grid([TINY], 3, iterations=10)
    record = GridRecord(tmp_path, three, "local", 1)
    record.update("tiny/seed2", status="finished", ran_this_session=True, wall_s=7.0)
    record.finish(8.0)
    record = GridRecord(tmp_path, plan_grid([TINY], 2, iterations=10), "local", 1)
    assert sorted(record.data["runs"]) == ["tiny/seed0", "tiny/seed1"]
    assert record.data["other_runs"]["tiny/seed2"]["wall_s"] == 7.0
    record.finish(1.0)
    record = GridRecord(tmp_path, three, "local", 1)
    assert record.data["runs"]["tiny/seed2"]["wall_s"] == 7.0 and "other_runs" not in record.data


class _EndedProcess:
    """A local worker's process that has already ended with ``exitcode`` (negative: killed by that signal)."""

    def __init__(self, exitcode: int):
        self.exitcode = exitcode

    def is_alive(self) -> bool:
        return False

    def join(self) -> None:
        pass


def _mailbox(sent: dict[str, list], left_open: tuple[str, ...] = ()):
    """A driver's mailbox whose workers (run names) sent these messages, then ended (their pipes closed) unless
    named in ``left_open``; returns it and the open sending ends."""
    import multiprocessing

    from pemj.experiment.grid.local import _Mailbox, send_message

    mailbox = _Mailbox(multiprocessing.get_context("spawn"))
    writers = {}
    for name, messages in sent.items():
        writer = mailbox.open(name)
        for message in messages:
            send_message(writer, message)
        if name in left_open:
            writers[name] = writer
        else:
            writer.close()
    return mailbox, writers


_FINISHED = {"status": "finished", "error": None, "wall_s": 1.0, "iterations": 10}


def test_a_worker_that_ends_before_its_report_is_read_loses_no_row(tmp_path):
    """A worker process can exit before the driver has read its last messages (under load it often does); the
    driver then reads its pipe to the end, relaying every row and progress before its report (they were dropped,
    and a listener such as a logger lost rows), and the live worker's messages are relayed too, in its order."""
    from pemj.experiment.grid.local import _run_local_loop, send_message

    specs = plan_grid([TINY], 2, iterations=10)
    record = GridRecord(tmp_path, specs, "local", 2)
    mailbox, writers = _mailbox({
        "tiny/seed0": [("row", "tiny/seed0", {"iteration": 8}), ("row", "tiny/seed0", {"iteration": 9}),
                       ("done", "tiny/seed0", _FINISHED)],
        "tiny/seed1": [("row", "tiny/seed1", {"iteration": 0}), ("progress", "tiny/seed1", 1),
                       ("row", "tiny/seed1", {"iteration": 1})]}, left_open=("tiny/seed1",))
    heard = []
    active = {"tiny/seed0": (_EndedProcess(0), 0.0), "tiny/seed1": (_HungProcess(), 0.0)}
    live = active["tiny/seed1"][0]

    def on_event(kind, name, payload):
        heard.append((kind, name))
        if (kind, name) == ("finished", "tiny/seed0"):  # the live worker ends once the ended one is recorded
            live.alive = False
            live.exitcode = 0
            send_message(writers["tiny/seed1"], ("done", "tiny/seed1", _FINISHED))
            writers["tiny/seed1"].close()

    _run_local_loop(specs, tmp_path, 2, record, on_event, None, mailbox, [], active, set())
    assert [event for event in heard if event[1] == "tiny/seed0"] == [
        ("row", "tiny/seed0"), ("row", "tiny/seed0"), ("finished", "tiny/seed0")]
    assert [event for event in heard if event[1] == "tiny/seed1"] == [
        ("row", "tiny/seed1"), ("progress", "tiny/seed1"), ("row", "tiny/seed1"), ("finished", "tiny/seed1")]
    assert {record.data["runs"][name]["status"] for name in ("tiny/seed0", "tiny/seed1")} == {"finished"}


def test_a_worker_dead_in_mid_message_silences_only_its_own_pipe(tmp_path):
    """With one queue for all, a worker killed while it held the queue's write lock would have silenced every
    other worker; now a garbled message ends only its own pipe: the other's messages still come."""
    import os

    from pemj.experiment.grid.local import _FRAME, _run_local_loop

    specs = plan_grid([TINY], 2, iterations=10)
    record = GridRecord(tmp_path, specs, "local", 2)
    mailbox, writers = _mailbox({"tiny/seed0": [("progress", "tiny/seed0", 10)],
                                 "tiny/seed1": [("progress", "tiny/seed1", 10), ("done", "tiny/seed1", _FINISHED)]},
                                left_open=("tiny/seed0",))
    os.write(writers["tiny/seed0"].fileno(), _FRAME.pack(1000) + b"half a message")  # 14 bytes of 1000
    writers["tiny/seed0"].close()
    heard = []
    _run_local_loop(specs, tmp_path, 2, record, lambda kind, name, payload: heard.append((kind, name)), None,
                    mailbox, [], {"tiny/seed0": (_EndedProcess(-9), 0.0), "tiny/seed1": (_EndedProcess(0), 0.0)},
                    set())
    assert ("progress", "tiny/seed0") in heard and ("failed", "tiny/seed0") in heard
    assert ("progress", "tiny/seed1") in heard and ("finished", "tiny/seed1") in heard
    assert record.data["runs"]["tiny/seed0"]["error"].startswith("worker process was killed by SIGKILL")
    assert record.data["runs"]["tiny/seed1"]["status"] == "finished"


def test_bad_arguments_fail_before_anything_is_written(tmp_path):
    from pemj.common.errors import PemjError
    from pemj.experiment.grid import run_grid

    specs = plan_grid([TINY], 1, iterations=10)
    out = tmp_path / "grid"
    with pytest.raises(PemjError, match="--workers must be at least 1, not 0"):
        run_grid(specs, out, workers=0)
    with pytest.raises(PemjError, match="--backend must be local or ray"):
        run_grid(specs, out, backend="slurm")
    assert not out.exists()


@pytest.mark.ray
def test_a_bad_ray_address_fails_before_anything_is_written(tmp_path):
    pytest.importorskip("ray")
    from pemj.common.errors import PemjError
    from pemj.experiment.grid import run_grid

    out = tmp_path / "grid"
    with pytest.raises(PemjError, match="--address must be HOST:PORT"):
        run_grid(plan_grid([TINY], 1, iterations=10), out, backend="ray", address="head-node")
    assert not out.exists()


@pytest.mark.ray
def test_an_unreachable_ray_cluster_is_a_quick_one_line_error(tmp_path):
    import socket
    import time

    import pytest

    pytest.importorskip("ray")
    from pemj.common.errors import PemjError
    from pemj.experiment.grid import run_grid

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        free_port = probe.getsockname()[1]
    specs = plan_grid([TINY], 1, iterations=10)
    out = tmp_path / "grid"
    began = time.perf_counter()
    with pytest.raises(PemjError, match=f"nothing answers at ray://127.0.0.1:{free_port}.*ray get-auth-token"):
        run_grid(specs, out, backend="ray", address=f"ray://127.0.0.1:{free_port}")
    assert time.perf_counter() - began < 10
    assert not out.exists()


def test_the_ray_backend_without_ray_is_a_one_line_error(tmp_path):
    """Ray is not in the test extra: where it is missing, `pemj grid --backend ray` says how to add it, in one
    line, and writes nothing."""
    import subprocess
    import sys

    hide_ray = "import sys; sys.modules['ray'] = None; from pemj.cli import main; raise SystemExit(main(sys.argv[1:]))"
    out = tmp_path / "grid"
    result = subprocess.run([sys.executable, "-c", hide_ray, "grid", "--configs", TINY, "--seeds", "1", "--backend",
                             "ray", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == ["pemj: error: the ray backend needs Ray: pip install 'pemj[ray]'"]
    assert not out.exists()


def test_a_worker_killed_by_a_signal_leaves_its_stack_and_a_one_line_error(tmp_path):
    """A crash in C code kills a worker without a Python exception: the worker's crash log (faulthandler) gets
    every thread's stack, and the driver's error names the signal, the log and how to go on."""
    import subprocess
    import sys

    from pemj.experiment.grid.runs import crash_log_path, worker_exit_error

    folder = tmp_path / "exp0" / "seed0"
    log = crash_log_path(folder)
    assert log == tmp_path / "exp0" / "seed0.crash.log"
    crash = ("import ctypes, pathlib, sys\n"
             "from pemj.experiment.grid.runs import crash_log\n"
             "with crash_log(pathlib.Path(sys.argv[1])):\n"
             "    ctypes.string_at(0)\n")
    ended = subprocess.run([sys.executable, "-c", crash, str(log)], capture_output=True, text=True, timeout=60)
    assert ended.returncode == -11
    text = log.read_text()
    assert "Segmentation fault" in text and "line 4" in text
    error = worker_exit_error(ended.returncode, log)
    assert error == (f"worker process was killed by SIGSEGV before reporting; its stack is in {log}; the same "
                     "command resumes the run from its last checkpoint")
    assert worker_exit_error(3, tmp_path / "none.crash.log") == (
        "worker process exited with code 3 before reporting; the same command resumes the run from its last "
        "checkpoint")


def test_a_worker_that_ends_cleanly_leaves_no_crash_log(tmp_path):
    import faulthandler
    import signal

    from pemj.experiment.grid.runs import STACK_SIGNAL, crash_log, crash_log_path

    log = crash_log_path(tmp_path / "exp0" / "seed0")
    was_enabled = faulthandler.is_enabled()
    disposition = signal.getsignal(STACK_SIGNAL)
    try:
        with crash_log(log):
            assert faulthandler.is_enabled()
        assert not log.exists()
        assert signal.getsignal(STACK_SIGNAL) == signal.SIG_IGN  # a late request is ignored, not fatal
    finally:
        signal.signal(STACK_SIGNAL, disposition)  # this process's children must not inherit the ignore
    if was_enabled:
        faulthandler.enable()


def test_the_driver_marks_a_worker_killed_by_a_signal_failed_with_where_its_stack_is(tmp_path):
    from pemj.experiment.grid.local import _run_local_loop
    from pemj.experiment.grid.runs import crash_log_path

    specs = plan_grid([TINY], 1, iterations=10)
    record = GridRecord(tmp_path, specs, "local", 1)
    log = crash_log_path(tmp_path / "tiny" / "seed0")
    log.parent.mkdir(parents=True)
    log.write_text("Fatal Python error: Segmentation fault\n")
    heard = []
    _run_local_loop(specs, tmp_path, 1, record, lambda kind, name, payload: heard.append((kind, name, payload)),
                    None, _mailbox({"tiny/seed0": []})[0], [], {"tiny/seed0": (_EndedProcess(-11), 0.0)}, set())
    assert [(kind, name) for kind, name, _ in heard] == [("failed", "tiny/seed0")]
    error = record.data["runs"]["tiny/seed0"]["error"]
    assert error.startswith("worker process was killed by SIGSEGV before reporting; its stack is in ")
    assert str(log) in error


class _HungProcess:
    """A local worker's process that is alive and silent until it is killed."""

    def __init__(self, pid: int | None = None):
        self.pid = pid
        self.alive = True
        self.exitcode = None

    def is_alive(self) -> bool:
        return self.alive

    def kill(self) -> None:
        self.alive = False
        self.exitcode = -9

    def join(self, timeout: float | None = None) -> None:
        pass


def _local_runs(tmp_path, active, finished=None):
    from pemj.experiment.grid.local import _LocalRuns

    specs = plan_grid([TINY], 1, iterations=10)
    record = GridRecord(tmp_path, specs, "local", 1)
    heard = []
    runs = _LocalRuns(tmp_path, record, lambda kind, name, payload: heard.append((kind, name, payload)), active,
                      set() if finished is None else finished)
    return runs, record, heard


def test_a_silent_worker_is_reported_once_then_stopped_as_hung_so_the_grid_ends(tmp_path, monkeypatch):
    """A worker that is alive but sends nothing (a hang in C code, a lost queue) used to keep the driver waiting
    forever, the log silent: it is now reported once after SILENT_WARN_S, then killed and failed after
    SILENT_STOP_S. The times are given, not waited for."""
    import time

    from pemj.experiment import grid
    monkeypatch.setattr(grid.runs, "STACK_WAIT_S", 0.0)
    hung = _HungProcess()
    quiet_since = time.perf_counter() - grid.runs.SILENT_WARN_S - 1
    runs, record, heard = _local_runs(tmp_path, {"tiny/seed0": (hung, quiet_since)})
    for _ in range(3):
        runs.watch_silent()
    assert [(kind, name) for kind, name, _ in heard] == [("silent", "tiny/seed0")]
    assert heard[0][2]["stacks"] is None and heard[0][2]["silent_s"] > grid.runs.SILENT_WARN_S
    runs.heard["tiny/seed0"] = time.perf_counter() - grid.runs.SILENT_STOP_S - 1
    runs.watch_silent()
    assert [(kind, name) for kind, name, _ in heard] == [("silent", "tiny/seed0"), ("failed", "tiny/seed0")]
    assert not hung.alive and not runs.active
    error = record.data["runs"]["tiny/seed0"]["error"]
    assert error.startswith("worker process sent no progress for ") and "was stopped as hung" in error
    assert error.endswith("the same command resumes the run from its last checkpoint")


def test_a_whole_silent_loop_ends_with_the_hung_run_failed(tmp_path, monkeypatch):
    from pemj.experiment import grid
    from pemj.experiment.grid.local import _run_local_loop

    monkeypatch.setattr(grid.runs, "SILENT_WARN_S", 0.0)
    monkeypatch.setattr(grid.runs, "SILENT_STOP_S", 0.0)
    monkeypatch.setattr(grid.runs, "STACK_WAIT_S", 0.0)
    specs = plan_grid([TINY], 1, iterations=10)
    record = GridRecord(tmp_path, specs, "local", 1)
    mailbox, writers = _mailbox({"tiny/seed0": []}, left_open=("tiny/seed0",))  # alive, silent
    heard = []
    _run_local_loop(specs, tmp_path, 1, record, lambda kind, name, payload: heard.append((kind, name)), None,
                    mailbox, [], {"tiny/seed0": (_HungProcess(), 0.0)}, set())
    assert heard == [("failed", "tiny/seed0")]
    writers["tiny/seed0"].close()


def test_a_worker_that_reported_but_does_not_exit_is_killed_and_its_run_left_as_reported(tmp_path):
    import time

    from pemj.experiment import grid
    lingering = _HungProcess()
    began = time.perf_counter() - grid.runs.SILENT_STOP_S - 1
    runs, record, heard = _local_runs(tmp_path, {"tiny/seed0": (lingering, began)})
    runs.take("done", "tiny/seed0", {"status": "finished", "error": None, "wall_s": 1.0, "iterations": 10})
    runs.heard["tiny/seed0"] = began
    runs.watch_silent()
    assert [kind for kind, _, _ in heard] == ["finished"] and not lingering.alive and not runs.active
    assert record.data["runs"]["tiny/seed0"]["status"] == "finished"


def test_only_a_worker_that_set_its_handler_is_sent_the_stack_signal(tmp_path, monkeypatch):
    """Before its handler is set (still importing, or a crash log left by an earlier worker), SIGUSR1 would end
    a worker: the driver signals only after the worker's ``armed`` message."""
    import time

    from pemj.experiment import grid
    sent = []
    monkeypatch.setattr(grid.os, "kill", lambda pid, signum: sent.append((pid, signum)))
    worker = _HungProcess(pid=4242)
    runs, _, heard = _local_runs(tmp_path, {"tiny/seed0": (worker, time.perf_counter() - grid.runs.SILENT_WARN_S - 1)})
    runs.watch_silent()
    assert sent == [] and heard[-1][2]["stacks"] is None
    runs.take("armed", "tiny/seed0", 4242)
    runs.heard["tiny/seed0"] = time.perf_counter() - grid.runs.SILENT_WARN_S - 1
    runs.watch_silent()
    assert sent == [(4242, grid.runs.STACK_SIGNAL)] and heard[-1][2]["stacks"].endswith("seed0.crash.log")


def test_a_late_report_after_the_driver_ended_a_run_changes_nothing(tmp_path):
    runs, record, heard = _local_runs(tmp_path, {})
    runs.end_unreported("tiny/seed0", "worker process was killed by SIGKILL before reporting", 0.0)
    runs.take("done", "tiny/seed0", {"status": "finished", "error": None, "wall_s": 1.0, "iterations": 10})
    assert [kind for kind, _, _ in heard] == ["failed"]
    assert record.data["runs"]["tiny/seed0"]["status"] == "failed"


def test_an_ended_worker_whose_run_finished_is_recorded_finished_though_its_report_was_lost(tmp_path):
    from pemj.experiment.runlog import RunLog

    folder = tmp_path / "tiny" / "seed0"
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text("{}\n")
    RunLog(folder).write_info({"status": "finished", "iterations_done": 10})
    runs, record, heard = _local_runs(tmp_path, {})
    runs.end_unreported("tiny/seed0", "worker process exited with code 0 before reporting", 0.0)
    assert [kind for kind, _, _ in heard] == ["finished"]
    assert record.data["runs"]["tiny/seed0"]["status"] == "finished"
    assert RunLog(folder).read_info()["status"] == "finished"


def test_an_old_crash_log_is_not_named_for_a_new_crash(tmp_path):
    from pemj.experiment.grid.runs import crash_log_path, silent_worker_error, worker_exit_error

    log = crash_log_path(tmp_path / "exp0" / "seed0")
    log.parent.mkdir(parents=True)
    log.write_text("Fatal Python error: Segmentation fault\n")
    size = log.stat().st_size
    assert "its stack is in" not in worker_exit_error(-9, log, since=size)
    assert "its stacks are in" not in silent_worker_error(1800.0, log, since=size)
    with open(log, "a") as handle:
        handle.write("Current thread 0x1 (most recent call first):\n")
    assert f"its stack is in {log}" in worker_exit_error(-6, log, since=size)


def test_the_grid_log_line_for_a_silent_worker_names_it_its_pid_and_its_stacks():
    from pemj.cli.progress import silent_run_message
    from pemj.experiment.grid.runs import SILENT_STOP_S

    line = silent_run_message("exp0/seed3", {"silent_s": 300.0, "pid": 4242, "stacks": "/g/exp0/seed3.crash.log"})
    assert line == ("pemj: run exp0/seed3 has sent no progress for 5.0 min; its worker (pid 4242) is alive; its "
                    f"stacks are in /g/exp0/seed3.crash.log; it is stopped as hung after {SILENT_STOP_S / 60:.0f} "
                    "min of silence")
    assert "stacks" not in silent_run_message("exp0/seed3", {"silent_s": 300.0, "pid": 4242, "stacks": None})


def test_asked_for_its_stacks_a_worker_writes_them_into_its_crash_log_and_goes_on(tmp_path):
    """STACK_SIGNAL makes a worker inside crash_log write every thread's stack and continue (no exit); after
    the block a late one is ignored, not fatal."""
    import subprocess
    import sys
    import time

    from pemj.experiment.grid.runs import ask_for_stacks, crash_log_path

    log = crash_log_path(tmp_path / "exp0" / "seed0")
    waiting = ("import os, pathlib, signal, sys\n"
               "from pemj.experiment.grid.runs import STACK_SIGNAL, crash_log\n"
               "signal.signal(STACK_SIGNAL, signal.SIG_DFL)\n"
               "with crash_log(pathlib.Path(sys.argv[1])):\n"
               "    print('ready', flush=True)\n"
               "    sys.stdin.readline()\n"
               "os.kill(os.getpid(), STACK_SIGNAL)\n"
               "print('went on', flush=True)\n")
    worker = subprocess.Popen([sys.executable, "-c", waiting, str(log)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert worker.stdout.readline() == "ready\n"
        assert ask_for_stacks(worker, armed=True)
        deadline = time.monotonic() + 60
        while 'File "<string>", line' not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        stack = log.read_text()  # where it waits: printing (line 5) or reading (line 6)
        assert stack.startswith("Current thread ") and 'File "<string>", line' in stack
        worker.stdin.write("go on\n")
        worker.stdin.close()
        assert worker.wait(timeout=60) == 0
        assert worker.stdout.read() == "went on\n"
    finally:
        worker.kill()
        worker.stdout.close()
    assert log.is_file()


def test_a_worker_found_ended_is_failed_even_if_its_pipe_stays_open_with_half_a_message(tmp_path, monkeypatch):
    """The driver reads an ended worker's pipe to its end for its last report; a process the worker left behind
    holding the pipe open must not keep it reading (DRAIN_S), not even with half a message in it (a worker killed
    while writing), which a blocking read would wait on for ever."""
    import os
    import time

    from pemj.experiment import grid
    from pemj.experiment.grid.local import _FRAME, _run_local_loop

    monkeypatch.setattr(grid.runs, "DRAIN_S", 0.2)
    specs = plan_grid([TINY], 1, iterations=10)
    record = GridRecord(tmp_path, specs, "local", 1)
    mailbox, writers = _mailbox({"tiny/seed0": [("progress", "tiny/seed0", 10)]}, left_open=("tiny/seed0",))
    os.write(writers["tiny/seed0"].fileno(), _FRAME.pack(10_000) + b"x" * 5000)
    heard = []
    began = time.monotonic()
    _run_local_loop(specs, tmp_path, 1, record, lambda kind, name, payload: heard.append((kind, name)), None,
                    mailbox, [], {"tiny/seed0": (_EndedProcess(-6), 0.0)}, set())
    assert time.monotonic() - began < 30
    assert heard == [("progress", "tiny/seed0"), ("failed", "tiny/seed0")]
    assert record.data["runs"]["tiny/seed0"]["error"].startswith("worker process was killed by SIGABRT")
    writers["tiny/seed0"].close()


def test_a_stuck_driver_writes_its_threads_stacks_to_stderr():
    """If the driver's own loop stops (where no worker check can run), faulthandler's timer writes its stacks."""
    import subprocess
    import sys
    import time

    stuck = ("import time\n"
             "from pemj.experiment import grid\n"
             "grid.runs.DRIVER_SILENT_S = 0.2\n"
             "with grid.local._driver_watchdog() as tick:\n"
             "    tick()\n"
             "    time.sleep(120)\n")
    driver = subprocess.Popen([sys.executable, "-c", stuck], stderr=subprocess.PIPE, text=True)
    written = []
    try:
        deadline = time.monotonic() + 120
        while not any("line 6" in line for line in written) and time.monotonic() < deadline:
            line = driver.stderr.readline()
            if not line:  # it ended: nothing more will come
                break
            written.append(line)
    finally:
        driver.kill()
        driver.wait(timeout=60)
        driver.stderr.close()
    assert "Timeout (0:00:00.200000)!\n" in written and any("line 6" in line for line in written)


def test_a_finished_run_left_uncompressed_is_compressed_when_a_compressing_grid_skips_it(tmp_path):
    """A worker lost after its run finished but before --compress gzipped its metrics (its run is then recorded
    finished): the next grid with --compress finds it finished and compresses it."""
    import yaml

    from pemj.common.config import config_to_dict
    from pemj.experiment.grid import run_grid
    from pemj.experiment.runlog import RunLog

    spec = plan_grid([TINY], 1, iterations=10, compress=True)[0]
    folder = tmp_path / spec.folder
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text(yaml.safe_dump(config_to_dict(spec.config())))
    RunLog(folder).write_info({"status": "finished", "iterations_done": 10})
    (folder / "metrics.csv").write_text("iteration\n0\n")
    heard = []
    run_grid([spec], tmp_path, 1, on_event=lambda kind, name, payload: heard.append(kind))
    assert heard == ["skipped"]
    assert (folder / "metrics.csv.gz").is_file() and not (folder / "metrics.csv").exists()


def test_a_worker_whose_pipe_is_broken_stops_as_interrupted_by_its_drivers_end():
    """send_message into a pipe no driver reads any more (the driver was killed) raises Terminated, which stops
    the run at the end of its iteration, marked interrupted, instead of letting the worker run on orphaned."""
    import multiprocessing

    from pemj.common.errors import Terminated
    from pemj.experiment.grid.local import send_message
    from pemj.experiment.grid.runs import DRIVER_GONE

    reader, writer = multiprocessing.Pipe(duplex=False)
    reader.close()
    with pytest.raises(Terminated, match=DRIVER_GONE):
        send_message(writer, ("progress", "tiny/seed0", 10))
    writer.close()


def test_a_message_larger_than_a_pipe_comes_whole_and_a_killed_workers_pipe_is_closed(tmp_path):
    """A message over the pipe's 64 KiB (a large row) is written by the worker while the driver reads, in pieces
    that the driver puts together; and a worker the silence check killed has its pipe closed at once, so nothing
    it sent is relayed after its run ended."""
    import threading

    from pemj.experiment.grid.local import send_message

    mailbox, writers = _mailbox({"tiny/seed0": [], "tiny/seed1": []}, left_open=("tiny/seed0", "tiny/seed1"))
    big = ("row", "tiny/seed0", {"goals": "g" * 200_000})
    sender = threading.Thread(target=send_message, args=(writers["tiny/seed0"], big))
    sender.start()
    got = []
    for _ in range(200):
        got.extend(mailbox.receive(0.05))
        if got:
            break
    sender.join(timeout=30)
    assert got == [big]
    send_message(writers["tiny/seed1"], ("progress", "tiny/seed1", 10))
    mailbox.keep_only({"tiny/seed0"})
    assert mailbox.receive(0.05) == []
    for writer in writers.values():
        writer.close()
    mailbox.close_all()


def _fake_ray(monkeypatch, messages: list):
    """A stand-in for Ray's API as run_ray uses it: tasks that never end, a queue holding ``messages``; returns
    the list of futures cancelled (future, force)."""
    import sys
    import time
    import types

    class Empty(Exception):
        pass

    class Queue:
        def __init__(self):
            self.items = list(messages)

        def get_nowait(self):
            if not self.items:
                raise Empty
            return self.items.pop(0)

        def shutdown(self, force=False):
            pass

    cancelled = []
    passes = []

    def wait(remaining, num_returns=1, timeout=None):
        passes.append(1)
        assert len(passes) < 3000, "the grid never stopped its silent task"  # about 30 s: fail, never hang
        time.sleep(0.01)
        return [], list(remaining)

    task = types.SimpleNamespace(remote=lambda spec, *args: f"future of {spec.name}")
    ray = types.ModuleType("ray")
    ray.put = lambda data: data
    ray.remote = lambda **options: (lambda function: task)
    ray.wait = wait
    ray.cancel = lambda future, force=False: cancelled.append((future, force))
    util = types.ModuleType("ray.util")
    queue_module = types.ModuleType("ray.util.queue")
    queue_module.Empty, queue_module.Queue = Empty, Queue
    ray.util = util
    util.queue = queue_module
    for name, module in [("ray", ray), ("ray.util", util), ("ray.util.queue", queue_module)]:
        monkeypatch.setitem(sys.modules, name, module)
    return cancelled


def test_a_silent_ray_task_is_reported_once_then_cancelled_and_its_run_failed(tmp_path, monkeypatch):
    """The Ray backend had no silence check: a task hung on its node kept the grid waiting forever. A started
    task quiet for SILENT_WARN_S is now reported once, with its pid and node, and after SILENT_STOP_S cancelled
    (force) and its run failed; the times are given, not waited for."""
    from pemj.experiment import grid
    from pemj.cli.progress import silent_run_message

    monkeypatch.setattr(grid.runs, "SILENT_WARN_S", 0.0)
    monkeypatch.setattr(grid.runs, "SILENT_STOP_S", 0.3)
    cancelled = _fake_ray(monkeypatch, [("started", "tiny/seed0", {"pid": 4242, "node": "node-7"})])
    specs = plan_grid([TINY], 1, iterations=10)
    record = GridRecord(tmp_path, specs, "ray", 1)
    heard = []
    from pemj.experiment.runlog import RunLog

    folder = tmp_path / "tiny" / "seed0"  # the driver's copy, as of the task's last checkpoint
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text("{}\n")
    RunLog(folder).write_info({"status": "running", "iterations_done": 5})
    grid.ray_tasks.run_ray(specs, tmp_path, {}, record, lambda kind, name, payload: heard.append((kind, name, payload)))
    assert RunLog(folder).read_info()["status"] == "failed"
    assert [(kind, name) for kind, name, _ in heard] == [("start", "tiny/seed0"), ("silent", "tiny/seed0"),
                                                         ("failed", "tiny/seed0")]
    line = silent_run_message("tiny/seed0", heard[1][2])
    assert "its Ray task (pid 4242 on node-7) is still running" in line
    assert cancelled == [("future of tiny/seed0", True)]
    error = record.data["runs"]["tiny/seed0"]["error"]
    assert error.startswith("Ray task sent no progress for ") and "cancelled as hung" in error


def test_a_ray_task_waiting_for_a_cpu_is_not_taken_for_a_hung_one():
    """Silence counts from a task's "started" message: one queued on a busy cluster has sent nothing and is left
    alone however long it waits; a started one is warned once per silence, and again after it spoke."""
    from pemj.experiment import grid
    from pemj.experiment.grid.ray_tasks import _Silence

    silence = _Silence()
    silence.heard("exp0/seed1", 0.0)
    late = grid.runs.SILENT_WARN_S + 1
    running = ["exp0/seed0", "exp0/seed1"]  # seed0 never started
    assert silence.check(late, running) == (["exp0/seed1"], [])
    assert silence.check(late + 1, running) == ([], [])  # once per silence
    silence.heard("exp0/seed1", late + 2)
    assert silence.check(2 * late + 2, running) == (["exp0/seed1"], [])  # a new silence, warned again
    assert silence.check(late + 2 + grid.runs.SILENT_STOP_S, running) == ([], ["exp0/seed1"])
    assert silence.check(1e9, ["exp0/seed0"]) == ([], [])
