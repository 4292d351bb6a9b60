"""Choose the offscreen OpenGL backend once, at the process edge, before ``import mujoco``.

MuJoCo's Python bindings read ``MUJOCO_GL`` when ``mujoco`` is first imported and PyOpenGL reads
``PYOPENGL_PLATFORM`` when ``OpenGL`` is first imported; neither can change afterwards. So
:func:`ensure_backend` runs before either import (``pemj.world.camera`` and ``pemj.world.sim`` call it at the
top): it takes ``MUJOCO_GL`` if set, else tries EGL and then OSMesa, each in a short subprocess
that renders a frame through a real MuJoCo GL context, sets both variables for this process (and its children),
and records the backend that works. Only :mod:`pemj.world.camera` ever creates a context.

Where no backend works, the physics still runs (``MUJOCO_GL=disable``), and anything that needs
frames raises a one-line :class:`~pemj.common.errors.PemjError` that names the packages to install.
"""

from __future__ import annotations

import os
import subprocess
import sys

from pemj.common.errors import PemjError

CANDIDATES = ("egl", "osmesa")
"""Backends tried, in order, when ``MUJOCO_GL`` is not set: EGL (Mesa or a GPU driver), then OSMesa."""
VALID = ("egl", "osmesa", "glfw")
"""Values of ``MUJOCO_GL`` pemj accepts (glfw needs a display)."""
PACKAGES = "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa)"
"""What to install on Debian/Ubuntu when no backend works."""
LLVMPIPE_THREADS = "0"
"""Rasteriser threads of Mesa's llvmpipe; ``LP_NUM_THREADS`` is set to this unless the user set it. 0 rasterises in
the calling thread: the frames are the same bytes as with 1 or 2 (``tests/test_gl.py``; arm3's exp0/seed4 resumed
from iteration 1500 gave the same 5000 metrics rows with 0 and 1), and a 64×64 frame is no slower (1,747 / 1,719 /
2,047 µs with 0 / 1 / 2 under load, docs/world.md; 466–792 against 320–380 frames/s with 0 against 1 beside a
2-worker grid, 2026-12-22). It replaced 1 after three workers of arm3's grid died of heap corruption inside
``mjr_render`` at random (results/bodies/README.md): with 0 there is no rasteriser thread to race with. That the
thread caused them is not shown."""
PROBE_TIMEOUTS_S = (60.0, 180.0)
"""Seconds each try of a probe subprocess may take, in turn (llvmpipe start-up is well under one on a quiet machine;
on one with a load average of 15–37 the first try of 60 s ran out): a probe that gives no answer is tried again
with more time, and one that never answers is not taken for a missing library (:func:`_choose`)."""
TIMED_OUT = "no answer"
"""How :func:`probe` starts its answer for a probe that ran out of time (not a failure of the backend)."""

_PROBE = (
    "import mujoco\n"
    "model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"0.1\"/></worldbody></mujoco>')\n"
    "data = mujoco.MjData(model)\n"
    "mujoco.mj_forward(model, data)\n"
    "renderer = mujoco.Renderer(model, 16, 16)\n"
    "renderer.update_scene(data)\n"
    "renderer.render()\n"
    "renderer.close()\n"
)
"""What a probe does: render one frame offscreen, as pemj's camera will (a bare context can be made
where rendering then fails)."""

_state: dict[str, str | None] = {"backend": None, "error": None}


def _environment(name: str) -> dict[str, str]:
    """The environment variables that select backend ``name`` for mujoco and PyOpenGL."""
    env = {"MUJOCO_GL": name}
    if name in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = name
    return env


def probe(name: str) -> str | None:
    """Try to create a MuJoCo GL context with backend ``name`` in a subprocess.

    Returns None when it works, else the last line of the subprocess's error output.
    """
    env = {**os.environ, **_environment(name)}
    if name == "glfw":
        env.pop("PYOPENGL_PLATFORM", None)
        if not env.get("DISPLAY") and not env.get("WAYLAND_DISPLAY"):
            return "glfw needs a display and DISPLAY is not set"
    waited = []
    for timeout in PROBE_TIMEOUTS_S:
        try:
            result = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                                    text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            waited.append(timeout)
            continue
        if result.returncode == 0:
            return None
        lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
        return lines[-1] if lines else f"exit status {result.returncode}"
    return (f"{TIMED_OUT} in {' + '.join(f'{t:.0f}' for t in waited)} s over {len(waited)} tries"
            f"{_load_note()}")


def _load_note() -> str:
    """ ", load average N" where the system says it (a probe that does not answer on a loaded machine)."""
    try:
        return f", load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    except OSError:
        return ""


def _choose() -> None:
    """Fill ``_state`` once: the working backend, or the error message that explains why none works."""
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if "mujoco" in sys.modules:
        if requested in VALID:
            _state["backend"] = requested
        else:
            _state["error"] = ("mujoco was imported before pemj chose a GL backend; set MUJOCO_GL=egl "
                               "or MUJOCO_GL=osmesa, or import pemj.world.camera before mujoco")
        return
    if requested:
        if requested not in VALID:
            raise PemjError(f"MUJOCO_GL={requested} is not supported; use one of {', '.join(VALID)}, "
                            "or leave it unset to try EGL, then OSMesa")
        failure = probe(requested)
        if failure is None or failure.startswith(TIMED_OUT):
            if failure is not None:  # slow, not broken: the camera's first frame will tell
                import warnings

                warnings.warn(f"pemj: the {requested} probe gave {failure}; the machine is busy, not missing a "
                              f"library: using {requested}, as MUJOCO_GL asks", stacklevel=3)
            _state["backend"] = requested
            os.environ.update(_environment(requested))
        else:
            _state["error"] = (f"MUJOCO_GL={requested} is set but no {requested} context can be created "
                               f"({failure}); {PACKAGES}, or unset MUJOCO_GL")
            os.environ["MUJOCO_GL"] = "disable"
        return
    failures = []
    for name in CANDIDATES:
        failure = probe(name)
        if failure is None:
            _state["backend"] = name
            os.environ.update(_environment(name))
            return
        failures.append(f"{name}: {failure}")
    if any(f.split(": ", 1)[1].startswith(TIMED_OUT) for f in failures):
        _state["error"] = (f"no offscreen GL backend answered in time ({'; '.join(failures)}): the machine is too "
                           "busy to tell, which is not a missing library; run the command again when it is less "
                           "loaded, or set MUJOCO_GL=egl (or osmesa): a backend you name whose probe does not "
                           "answer is taken as busy and used")
    else:
        _state["error"] = f"no offscreen GL backend works ({'; '.join(failures)}); {PACKAGES}"
    os.environ["MUJOCO_GL"] = "disable"


def ensure_backend(required: bool = True) -> str:
    """Choose the GL backend (once per process) and return its name: ``egl``, ``osmesa`` or ``glfw``.

    With ``required=False`` (what the module imports use) a missing backend returns ``""``
    and leaves mujoco importable for physics only; with ``required=True`` it raises a one-line
    :class:`PemjError` naming the packages to install.
    """
    if _state["backend"] is None and _state["error"] is None:
        os.environ.setdefault("LP_NUM_THREADS", LLVMPIPE_THREADS)
        _choose()
    if _state["backend"] is not None:
        return _state["backend"]
    if required:
        raise PemjError(_state["error"])
    return ""


def backend() -> str | None:
    """The backend recorded by :func:`ensure_backend`, or None if none has been chosen or none works."""
    return _state["backend"]
