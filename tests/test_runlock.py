"""The run lock (pemj.experiment.runlog.RunLock): one writer for certain, under a stress of processes released at once,
with no lock before and with a stale lock file before; and a killed holder's lock free at once."""

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time

import pytest

from pemj.common.errors import PemjError
from pemj.experiment.runlog import LOCK_FILE, RunLock

PROCESSES = 6
TRIALS = 30
HOLD_S = 0.01


def _contender(folder, start, inside_name, results):
    """Wait for ``start``, try the lock once; while holding it, claim ``inside`` exclusively (a second
    holder at the same time fails that claim), then let go."""
    start.wait()
    lock = RunLock(folder)
    try:
        lock.acquire()
    except PemjError:
        results.put("refused")
        return
    inside = os.path.join(folder, inside_name)
    try:
        fd = os.open(inside, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        results.put("two holders")
        lock.release()
        return
    time.sleep(HOLD_S)
    os.close(fd)
    os.unlink(inside)
    lock.release()
    results.put("held")


@pytest.mark.parametrize("before", ["no lock", "stale lock", "empty lock"])
def test_processes_released_at_once_never_hold_the_lock_together(tmp_path, before):
    context = multiprocessing.get_context("fork")
    outcomes = []
    for trial in range(TRIALS):
        folder = tmp_path / f"trial{trial}"
        folder.mkdir()
        if before == "stale lock":  # what a SIGKILLed writer leaves: its file, locked by nobody
            (folder / LOCK_FILE).write_text(json.dumps({"pid": 999999, "host": "gone", "since": "then"}))
        elif before == "empty lock":
            (folder / LOCK_FILE).write_text("")
        start, results = context.Event(), context.Queue()
        workers = [context.Process(target=_contender, args=(str(folder), start, "inside", results))
                   for _ in range(PROCESSES)]
        for worker in workers:
            worker.start()
        start.set()
        for worker in workers:
            worker.join(timeout=30)
        outcomes.append([results.get(timeout=5) for _ in workers])
    assert not any("two holders" in trial for trial in outcomes)
    assert all(trial.count("held") >= 1 for trial in outcomes), "someone always gets the lock"
    assert all(len(trial) == PROCESSES for trial in outcomes)


def test_a_killed_holder_leaves_a_lock_that_reads_dead_and_is_free_at_once(tmp_path):
    code = ("import sys, time; from pathlib import Path; from pemj.experiment.runlog import RunLock; "
            "RunLock(Path(sys.argv[1])).acquire(); print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        seen = RunLock(tmp_path).holder()
        assert seen["alive"] is True and seen["pid"] == holder.pid
        with pytest.raises(PemjError, match=f"being written by another pemj process \\(pid {holder.pid}"):
            RunLock(tmp_path).acquire()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    assert (tmp_path / LOCK_FILE).exists(), "SIGKILL gave the holder no chance to remove its file"
    assert RunLock(tmp_path).holder() is None
    with RunLock(tmp_path) as lock:
        assert lock.held and RunLock(tmp_path).holder()["alive"] is True
    assert not (tmp_path / LOCK_FILE).exists()
