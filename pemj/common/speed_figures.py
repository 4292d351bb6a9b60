"""The time figures that the plan, the README and the docs quote: measured once, kept here, read everywhere.

Each figure is a median measured on one machine, named in :data:`MACHINE`, with the command that measures it
(README, "Speed"). :func:`readme_phrases` gives the phrases the README's first-run paragraph uses, and a test
(tests/test_docs.py) checks that the README says exactly them, so the plan (``pemj run``), the README and the
docs cannot drift apart. On a loaded or older 2-core machine every figure can be :data:`LOADED_SLOWDOWN` times
longer (measured: with the grid loading both cores, a first run's preparation took 3 min 45 s against
about 1 min 40 s quiet, and an iteration 98 ms against 59.5 ms).
"""

from __future__ import annotations

MACHINE = "the quiet 2-core Intel Xeon VM pemj was developed on (EGL, world v2)"
"""Where the figures were measured (README, "Speed"); world v3's frames cost about half of v2's."""
SCAN_FRAMES = 24_964
"""Frames of the full 5 mm scan."""
SCAN_S = 83.0
"""Seconds of the full scan of the default scene, measured in full (``pemj dataset``)."""
CAE_IDLE_S = 300.0
"""Seconds to pretrain the default CAE, 40 epochs on 24,764 frames, on the idle machine (``pemj train-cae``)."""
CAE_LOADED_S = 720.0
"""The same under load (the grid on both cores)."""
OFFLINE_UPDATE_S = 0.011
"""Seconds of one update of F and I on 1,016 samples, the compiled epoch (``pemj bench learning``)."""
REFERENCE_UPDATES = 1500
"""Offline updates of the reference levels (``run.reference_updates``)."""
ITERATION_S = 0.0595
"""Seconds of an iteration of experiment 4 (``pemj bench loop --config configs/exp4.yaml --iterations 5000``)."""
RUN_ITERATIONS = 5000
"""Iterations of a paper run."""
LOADED_SLOWDOWN = "2 to 3"
"""How many times longer each figure can be on a loaded or older 2-core machine (module docstring)."""


def minutes(seconds: float) -> str:
    """``5.0 min`` (one decimal)."""
    return f"{seconds / 60.0:.1f} min"


def readme_phrases() -> dict[str, str]:
    """The phrases of the README's first-run paragraph, by what they time."""
    return {
        "scan": f"{SCAN_FRAMES:,} frames: {SCAN_S:.0f} s on {MACHINE}",
        "cae": f"{minutes(CAE_IDLE_S)} idle, {minutes(CAE_LOADED_S)} under load",
        "references": f"about {REFERENCE_UPDATES * OFFLINE_UPDATE_S:.0f} s",
        "iterations": f"{RUN_ITERATIONS} iterations ({minutes(RUN_ITERATIONS * ITERATION_S)} on that machine)",
        "slowdown": f"{LOADED_SLOWDOWN} times longer",
    }
