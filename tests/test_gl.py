"""GL backend choice: recorded once, validated, and a one-line error naming packages when none works."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pemj.world import gl
def _run(code: str, **env: str | None) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (the backend choice is once per process)."""
    environment = dict(os.environ)
    for key, value in env.items():
        if value is None:
            environment.pop(key, None)
        else:
            environment[key] = value
    return subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.gl
def test_backend_is_recorded_and_exported():
    name = gl.ensure_backend()
    assert name in gl.VALID
    assert gl.backend() == name
    assert os.environ["MUJOCO_GL"] == name
    if name in ("egl", "osmesa"):
        assert os.environ["PYOPENGL_PLATFORM"] == name


def test_unsupported_value_is_a_one_line_error():
    result = _run("from pemj.world import gl\n"
                  "from pemj.common.errors import PemjError\n"
                  "try:\n    gl.ensure_backend()\nexcept PemjError as e:\n    print('ERR', e)\n",
                  MUJOCO_GL="vulkan")
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip()
    assert line.startswith("ERR MUJOCO_GL=vulkan is not supported") and "\n" not in line


NO_BACKEND = (
    "import os\n"
    "from pemj.world import gl\n"
    "from pemj.common.errors import PemjError\n"
    "gl.probe = lambda name: 'simulated failure'\n"
    "print('OPTIONAL', repr(gl.ensure_backend(required=False)), os.environ['MUJOCO_GL'], gl.backend())\n"
    "try:\n    gl.ensure_backend()\nexcept PemjError as e:\n    print('ERR', e)\n"
    "from pemj.common.config import SimConfig\n"
    "from pemj.world.sim import Gantry\n"
    "g = Gantry(SimConfig(), render=False)\n"
    "print('PHYSICS', g.move([0.1, 0.1]).settled)\n"
    "try:\n    Gantry(SimConfig())\nexcept PemjError as e:\n    print('CAMERA', e)\n"
)


def test_no_backend_names_the_packages_and_keeps_physics():
    result = _run(NO_BACKEND, MUJOCO_GL=None, PYOPENGL_PLATFORM=None)
    assert result.returncode == 0, result.stderr
    lines = dict(line.split(" ", 1) for line in result.stdout.strip().splitlines())
    assert lines["OPTIONAL"] == "'' disable None"
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    set_up = readme.split("<!-- setup-commands -->")[1].split("<!-- /setup-commands -->")[0]
    named = {word for word in set_up.split() if word.startswith("lib")}
    assert {"libosmesa6", "libegl1", "libegl-mesa0", "libgl1-mesa-dri"} <= named
    for key in ("ERR", "CAMERA"):
        assert named <= set(lines[key].replace("(", " ").split()), f"{key} does not name every README package"
        assert "egl: simulated failure" in lines[key] and "osmesa: simulated failure" in lines[key]
    assert lines["PHYSICS"] == "True"


def test_broken_requested_backend_is_reported():
    code = NO_BACKEND.split("from pemj.common.config")[0]
    result = _run(code, MUJOCO_GL="osmesa")
    assert result.returncode == 0, result.stderr
    assert "MUJOCO_GL=osmesa is set but no osmesa context can be created (simulated failure)" in result.stdout


@pytest.mark.gl
def test_llvmpipe_gives_the_same_frames_on_any_number_of_rasteriser_threads():
    """pemj sets LP_NUM_THREADS to LLVMPIPE_THREADS (0: no rasteriser thread) unless the user set it; the frames of
    poses that turn the view (arm3) are the same bytes with 0, 1 and 2 threads."""
    code = ("import hashlib, os\n"
            "import numpy as np\n"
            "from pemj.common.config import build_config\n"
            "from pemj.world.sim import Body\n"
            "config = build_config([], ['sim.scene=scene_v3_arm3.xml'])\n"
            "commands = np.random.default_rng(7).random((6, 3))\n"
            "with Body(config.sim, render=True) as body:\n"
            "    frames = []\n"
            "    for command in commands:\n"
            "        move = body.move(command)\n"
            "        frames.append(body.render_states(move, np.linspace(0, len(move.positions) - 1, 4).astype(int)))\n"
            "frames = np.concatenate(frames)\n"
            "digest = hashlib.sha256(frames.tobytes()).hexdigest()\n"
            "print(os.environ['LP_NUM_THREADS'], digest, int(frames.std() > 5))\n")
    seen = {}
    for threads in (None, "1", "2"):
        result = _run(code, LP_NUM_THREADS=threads)
        assert result.returncode == 0, result.stderr[-2000:]
        count, digest, varied = result.stdout.split()
        assert count == (threads or gl.LLVMPIPE_THREADS) and varied == "1"
        seen[count] = digest
    assert len(set(seen.values())) == 1, seen
