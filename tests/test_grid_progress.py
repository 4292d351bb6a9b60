"""The grid's progress bar counts only this session's work in its rate."""

from pathlib import Path

from pemj.cli import _GridProgress
from pemj.grid import PROGRESS_EVERY, plan_grid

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
