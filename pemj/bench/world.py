"""``pemj bench world``: how fast the gantry world renders, steps, moves and scans.

:func:`measure` returns the numbers; :func:`main` (the CLI part) prints them. Rendering and
stepping are timed as medians over ``repeats``; the scan is run once in full (about a minute),
or with ``--quick`` on a 31 × 31 corner of the grid and extrapolated to the full grid by points.
For the one-core figure run it pinned: ``taskset -c 0 pemj bench world``.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

from pemj.common.config import Config

RENDER_FRAMES = 1000
"""Frames per rendering repeat."""
PHYSICS_STEPS = 100_000
"""``mj_step`` calls per physics repeat."""
QUICK_GRID_MAX_MM = 150.0
"""``--quick`` scans 0..150 mm (31 × 31 = 961 points) and extrapolates."""
MOVE_SEED = 2020
"""Seed of the benchmark's random move targets."""
PREVIOUS_WORLD_SCENE = "scene_wide.xml"
"""World v2's scene, drawn in rotation beside the configured one when they differ (the v3 speed-up)."""
FRAMES_PER_MOVE = 20
"""Frames rendered after the fact per move, about what the loop uses."""


def _median_rate(count: int, durations: list[float]) -> float:
    return count / statistics.median(durations)


def measure(config: Config, repeats: int = 5, quick: bool = False) -> dict[str, Any]:
    """Time rendering, physics, a typical move and the scan; return a dict of figures (units in keys)."""
    import mujoco
    import numpy as np

    from pemj.world import dataset as ds
    from pemj.world.camera import Camera
    from pemj.world.sim import Gantry

    results: dict[str, Any] = {"repeats": repeats}
    with Gantry(config.sim) as gantry:
        results["gl_backend"] = gantry.camera.backend
        model, data = gantry.model, gantry.data
        qadr = [int(model.joint(axis).qposadr[0]) for axis in ("x", "y")]
        act = [int(model.actuator(axis).id) for axis in ("x", "y")]
        xs = np.linspace(0.0, 0.785, RENDER_FRAMES)

        def pose(x: float) -> None:
            data.qpos[qadr] = (x, 0.785 - x)
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)

        def render_line_of(world: Any) -> float:
            """The same diagonal drawn in another scene's gantry (its own model, data and camera)."""
            adr = [int(world.model.joint(axis).qposadr[0]) for axis in ("x", "y")]
            start = time.perf_counter()
            for x in xs:
                world.data.qpos[adr] = (x, 0.785 - x)
                mujoco.mj_kinematics(world.model, world.data)
                mujoco.mj_camlight(world.model, world.data)
                world.camera.render(world.data)
            return time.perf_counter() - start

        def render_line(camera: Any) -> float:
            start = time.perf_counter()
            for x in xs:
                pose(x)
                camera.render(data)
            return time.perf_counter() - start

        durations, unculled, previous_world = [], [], []
        other = None
        if Path(config.sim.scene).name != PREVIOUS_WORLD_SCENE:
            other = Gantry(dataclasses.replace(config.sim, scene=PREVIOUS_WORLD_SCENE))
        try:
            with Camera(model, gantry.camera.name, hide_occluded=False) as every_plane:
                for _ in range(repeats):  # in rotation, so that a drift of the machine's speed moves all alike
                    durations.append(render_line(gantry.camera))
                    unculled.append(render_line(every_plane))
                    if other is not None:
                        previous_world.append(render_line_of(other))
        finally:
            if other is not None:
                other.close()
        if previous_world:
            results["render_previous_world_frames_per_s"] = _median_rate(RENDER_FRAMES, previous_world)
        hidden = 0
        for x in xs:
            pose(x)
            hidden += bool(gantry.camera.hidden_planes(data))
        results["render_frames_per_s"] = _median_rate(RENDER_FRAMES, durations)
        results["render_every_plane_frames_per_s"] = _median_rate(RENDER_FRAMES, unculled)
        results["render_share_hiding_a_plane"] = hidden / RENDER_FRAMES

        durations = []
        for _ in range(repeats):
            gantry.reset()
            data.ctrl[act] = (0.75, 0.75)
            start = time.perf_counter()
            mujoco.mj_step(model, data, PHYSICS_STEPS)
            durations.append(time.perf_counter() - start)
        results["physics_steps_per_s"] = _median_rate(PHYSICS_STEPS, durations)

        rng = np.random.Generator(np.random.PCG64(MOVE_SEED))
        walls, rendered, sims, samples = [], [], [], []
        gantry.reset()
        for _ in range(max(repeats, 5)):
            target = rng.random(2)
            start = time.perf_counter()
            move = gantry.move(target)
            walls.append(time.perf_counter() - start)
            start = time.perf_counter()
            gantry.render_states(move, np.linspace(0, len(move) - 1, FRAMES_PER_MOVE).astype(int))
            rendered.append(time.perf_counter() - start)
            sims.append(move.duration_s)
            samples.append(len(move))
        results["move_wall_ms"] = 1e3 * statistics.median(walls)
        results["move_render_20_frames_ms"] = 1e3 * statistics.median(rendered)
        results["move_simulated_s"] = statistics.median(sims)
        results["move_samples"] = int(statistics.median(samples))

    full = config.dataset
    points = len(ds.grid_axis(full)) ** 2
    scanned = dataclasses.replace(full, grid_max_mm=QUICK_GRID_MAX_MM, test_size=1) if quick else full
    start = time.perf_counter()
    dataset = ds.scan(config.sim, scanned)
    wall = time.perf_counter() - start
    results["scan_points"] = points
    results["scan_measured_points"] = len(dataset)
    results["scan_s"] = wall * points / len(dataset)
    results["scan_extrapolated"] = quick
    return results


def report(results: dict[str, Any]) -> list[str]:
    """The figures as lines of text."""
    import mujoco

    threads = os.environ.get("LP_NUM_THREADS", "unset")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    r = results
    scan_note = (f"extrapolated from {r['scan_measured_points']:,} points" if r["scan_extrapolated"]
                 else "measured, full grid")
    return [
        f"pemj bench world: GL {r['gl_backend']}, mujoco {mujoco.__version__}, "
        f"{platform.processor() or platform.machine()}, "
        f"{cores} core(s) usable, LP_NUM_THREADS {threads}",
        f"render 64x64      {r['render_frames_per_s']:9,.0f} frames/s  (median of {r['repeats']} x {RENDER_FRAMES} "
        f"along a diagonal; {r['render_every_plane_frames_per_s']:,.0f} frames/s drawing every plane, in rotation; "
        f"{r['render_share_hiding_a_plane']:.0%} of the poses leave a hidden plane out)",
        *([f"render, world v2  {r['render_previous_world_frames_per_s']:9,.0f} frames/s  ({PREVIOUS_WORLD_SCENE}, the "
           f"same poses in rotation: this scene's frame costs "
           f"{r['render_previous_world_frames_per_s'] / r['render_frames_per_s']:.2f} x v2's)"]
          if "render_previous_world_frames_per_s" in r else []),
        f"physics           {r['physics_steps_per_s']:9,.0f} steps/s   "
        f"(median of {r['repeats']} x {PHYSICS_STEPS:,} mj_step)",
        f"typical move      {r['move_wall_ms']:9.1f} ms wall   ({r['move_simulated_s']:.2f} s simulated, "
        f"{r['move_samples']} samples; +{r['move_render_20_frames_ms']:.1f} ms for {FRAMES_PER_MOVE} frames "
        "after the fact)",
        f"full scan         {r['scan_s']:9.1f} s         ({r['scan_points']:,} points, {scan_note})",
    ]


def main(args: Any) -> int:
    """CLI entry: ``args`` has ``config``, ``sets``, ``repeats`` and ``quick``."""
    from pemj.common.config import build_config
    from pemj.common.errors import PemjError
    from pemj.world.gl import ensure_backend

    ensure_backend()
    if args.repeats < 1:
        raise PemjError(f"--repeats must be at least 1, not {args.repeats}")
    config = build_config(args.config, args.sets)
    from pemj.world.sim import require_gantry

    require_gantry(config.sim, "pemj bench world")
    for line in report(measure(config, args.repeats, getattr(args, "quick", False))):
        print(line)
    return 0
