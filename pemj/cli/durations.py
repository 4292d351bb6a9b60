"""Durations as the command line writes them: ``1 min 30 s``, ``about 2 h 5 min``."""

from __future__ import annotations


def _duration(seconds: float) -> str:
    """``48 s``, ``6 min 12 s``, ``1 h 5 min``."""
    seconds = max(float(seconds), 0.0)
    if seconds < 60:
        return f"{seconds:.0f} s" if seconds >= 1 else f"{seconds:.1f} s"
    if seconds < 3600:
        minutes, rest = int(seconds // 60), int(seconds % 60)
        return f"{minutes} min {rest} s" if rest else f"{minutes} min"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60)} min"


def _about(seconds: float) -> str:
    """A time estimate: ``a few seconds`` below 5 s, else ``about 6 min 12 s``."""
    return "a few seconds" if seconds < 5 else f"about {_duration(seconds)}"
