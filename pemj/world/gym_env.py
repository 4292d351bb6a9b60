"""pemj's worlds as Gymnasium environments: ``pemj/GantryCamera-v0`` (:data:`pemj.GYMNASIUM_ENV_ID`), and the
arms ``pemj/Arm3Camera-v0`` and ``pemj/Arm7Camera-v0`` (:data:`pemj.GYMNASIUM_BODY_ENV_IDS`, docs/bodies.md): the
same class with another body's scene.

An action is a target p ∈ [0, 1]^N for a body of N actuators (normalised motor units; on the gantry N = 2 and
p = mm / ``sim.motor_range_mm``); a step is one move, exactly as pemj's own loop makes it
(:meth:`pemj.experiment.loop.Experiment.step`): in the ``gantry`` world (default; MuJoCo, any body)
:meth:`pemj.world.sim.Body.move`
with the true dynamics and frames from :meth:`pemj.world.sim.Body.render_states`; in the ``lookup`` world (the authors'
simulator, 2-D only, no GL) :meth:`pemj.world.lookup.LookupWorld.move`, frames looked up in the scan. Nothing about a
move is re-implemented here.

* The action space is [0, 1]^N, pemj's own command units (the paper's normalised motor space), not the
  [−1, 1]^N that stable-baselines3 recommends: a policy that wants [−1, 1] wraps the environment in
  ``gymnasium.wrappers.RescaleAction(env, -1, 1)``.
* Observation: ``{"frame": (64, 64, 1) uint8, "position": (N,) float32}``: the settled grayscale frame of
  the camera ``down``, channels last as image libraries expect (``frame_channel_axis=False`` gives the bare
  (64, 64) frame), and the measured joint positions, normalised. Commands reach [0, 1]^N; in the gantry
  world the position space spans the joints' ranges (the gantry's −5..790 mm), since a settled joint sits
  within its settle tolerance of its target and may end a hair outside [0, 1]; in the look-up world it is [0, 1]².
* ``info`` of a step has a fixed size, so that vector environments stack it: ``samples`` (the move's number
  of path samples), ``settled``, ``target`` (N,) the clamped command, ``look_mm`` (2,) where the camera looks
  (mm on the desk) and ``heading_deg`` its heading (0 on the gantry), and in the gantry world ``duration_s``,
  the simulated duration of the move, s. With ``path_info=True`` it also holds the path: ``positions`` (n, N)
  float64 (start, one per ``sim.sample_spacing_mm`` of path, end; normalised) and, in the gantry world,
  ``times_s`` (n,) their simulated times; with ``path_frames=True`` (which implies ``path_info``) also
  ``frames`` (n, 64, 64) uint8, every sample's frame. Path entries vary in length: a vector environment
  cannot stack them.
* Reward: 0.0 (the motivation is intrinsic), or ``reward(observation, action, info) -> float``.
* Episodes never end by themselves (``terminated`` and ``truncated`` are False): a run of the
  paper is one long episode of 5000 moves. Pass ``max_episode_steps`` to :func:`gymnasium.make`
  for a time limit.
* ``reset(seed=…)`` seeds the environment's ``np_random``, which draws the start position
  uniformly in [0, 1]^N; ``reset(options={"position": (p1, …, pN)})`` starts at a given one.
* ``render_mode="rgb_array"``: :meth:`render` returns the carriage camera's view in colour,
  ``render_size`` × ``render_size`` × 3 uint8 (a second renderer; the scene's offscreen buffer
  must be at least that large, 256 px in the shipped scenes); in the look-up world, the frame enlarged.
* GL is opened at the first reset or step, not when the environment is made: Gymnasium's vector
  environments build one in the parent process and fork, which a live GL context does not survive.

The world defaults to pemj's default scene (``sim.scene``); ``scene``, ``config_files`` and
``overrides`` choose another, as ``pemj run --config/--set`` do. ``world`` (or ``sim.world``) picks the
world by name in :data:`WORLDS`. The environment reads the ``sim`` section (and ``dataset`` in the look-up
world, whose frames come from the scan or ``dataset.authors_folder``); an override of any other key would be
ignored, so it is refused in one line.

Needs ``pip install 'pemj[gym]'``, and an offscreen GL backend for the gantry world (see :mod:`pemj.world.gl`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ModuleNotFoundError as error:
    raise ModuleNotFoundError("pemj.world.gym_env needs Gymnasium: pip install 'pemj[gym]'",
                              name="gymnasium") from error

from pemj.world.camera import FRAME_SIZE, Camera
from pemj.common.config import Config
from pemj.common.errors import PemjError
from pemj.world.sim import CAMERA_NAME, Body

RENDER_SIZE = 256
"""Default side of the ``rgb_array`` view, pixels (the shipped scenes' offscreen buffer)."""
RENDER_FPS = 1
"""``metadata["render_fps"]`` for video wrappers: one rendered frame per move."""


def _gantry_world(config: Config) -> Body:
    """The MuJoCo re-simulation of the scene's body (:mod:`pemj.world.sim`), its GL camera opened later (module
    docstring)."""
    return Body(config.sim, render=False)


def _lookup_world(config: Config) -> Any:
    """The authors' look-up world (:mod:`pemj.world.lookup`) over the scan of ``config`` (or its JPEG folder), its
    inputs resolved and checked once (:func:`pemj.world.sources.resolve_world`: a body with other than 2 actuators
    is refused there)."""
    from pemj.world.dataset import ensure_dataset
    from pemj.world.lookup import LookupWorld
    from pemj.world.sources import resolve_world

    sources = resolve_world(config)
    if not sources.scan_cached:
        return LookupWorld(config.sim, _scan_announced(config, sources), config.dataset.grid_step_mm)
    return LookupWorld(config.sim, ensure_dataset(config, sources), config.dataset.grid_step_mm)


def _scan_announced(config: Config, sources: Any) -> Any:
    """The scan a look-up world reads, made now (it is not cached: ``sources`` name its cache file): said first as a
    warning, with its size, the time it takes and how to avoid it, and its progress logged to the ``pemj`` logger
    (INFO, every :data:`SCAN_LOG_SECONDS`), as a library says what it does."""
    import logging
    import time
    import warnings

    from pemj.world.dataset import ensure_dataset, grid_axis
    from pemj.common.speed_figures import SCAN_FRAMES, SCAN_S

    frames = len(grid_axis(config.dataset)) ** 2
    warnings.warn(f"pemj: the look-up world reads the scan of {config.sim.scene}, which is not cached yet: scanning "
                  f"its {frames:,} frames now (about {frames * SCAN_S / SCAN_FRAMES / 60:.0f} min on a quiet 2-core "
                  f"machine, once; then cached in {sources.dataset_path}); to use frames you have, pass "
                  "overrides={'dataset.path': FILE} or {'dataset.authors_folder': DIR}", stacklevel=4)
    logger = logging.getLogger("pemj")
    last = [time.monotonic()]

    def progress(done: int, total: int) -> None:
        if done >= total or time.monotonic() - last[0] >= SCAN_LOG_SECONDS:
            last[0] = time.monotonic()
            logger.info("scanning %s for the look-up world: %d/%d frames (%.0f%%)", config.sim.scene, done, total,
                        100.0 * done / max(total, 1))

    return ensure_dataset(config, sources, progress)


SCAN_LOG_SECONDS = 30.0
"""Seconds between the scan's progress lines on the ``pemj`` logger."""


WORLDS: dict[str, Callable[[Config], Any]] = {"gantry": _gantry_world, "lookup": _lookup_world}
"""The worlds a step can move in, by name (``sim.world``'s values)."""
SECTIONS_READ = {"gantry": ("sim",), "lookup": ("sim", "dataset")}
"""The config sections each world reads; an override elsewhere would be ignored, and is refused."""

Reward = Callable[[dict, np.ndarray, dict], float]
"""``reward(observation, action, info) -> float`` of one step; the default reward is 0."""


def _check_overrides(overrides: Sequence[str], world: str) -> None:
    """Refuse an override the environment would not honour: a key outside :data:`SECTIONS_READ`, or the look-up
    world's frames (``dataset.authors_folder``) asked of the gantry world."""
    for assignment in overrides:
        key = assignment.split("=", 1)[0].strip()
        section = key.split(".", 1)[0]
        if world == "gantry" and key == "dataset.authors_folder":
            raise PemjError("dataset.authors_folder gives the look-up world's frames; the gantry world renders its "
                            "own: add world='lookup' (or sim.world=lookup)")
        if section not in SECTIONS_READ[world]:
            raise PemjError(f"the environment ({world} world) reads only the {' and '.join(SECTIONS_READ[world])} "
                            f"section{'s' if len(SECTIONS_READ[world]) > 1 else ''}; the override {key} would be "
                            "ignored, leave it out")


class GantryCameraEnv(gymnasium.Env):
    """The 2-axis gantry with its top-down camera, in the gantry or the look-up world, or another body of the
    MuJoCo world (``scene``: ``scene_v3_arm3.xml`` …, module docstring).

    ``render_mode``: None or ``"rgb_array"``. ``config``: a full :class:`~pemj.common.config.Config`
    (only its ``sim`` section, and ``dataset`` in the look-up world, is used); or ``config_files`` and
    ``overrides`` (dotted keys, e.g. ``{"sim.scene": "scene.xml"}`` or ``["sim.scene=scene.xml"]``) applied
    over the defaults, as :func:`pemj.api.make_config` does. ``scene``: a shortcut for ``sim.scene``.
    ``world``: a key of :data:`WORLDS` (default: the config's ``sim.world``). ``path_info`` / ``path_frames``:
    the move's path / also every sample's frame in ``info``. ``frame_channel_axis``: the frame as (64, 64, 1)
    (default) or (64, 64). ``reward``: see :data:`Reward`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, render_mode: str | None = None, *, config: Config | None = None,
                 config_files: Sequence[str | Path] = (), overrides: Mapping[str, Any] | Sequence[str] = (),
                 scene: str | None = None, path_info: bool = False, path_frames: bool = False,
                 reward: Reward | None = None, render_size: int = RENDER_SIZE, world: str | None = None,
                 frame_channel_axis: bool = True) -> None:
        from pemj.common.config import build_config, override_sets

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise PemjError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        if config is not None and (config_files or overrides):
            raise PemjError("give config, or config_files and overrides, not both")
        if reward is not None and not callable(reward):
            raise PemjError("reward must be a function reward(observation, action, info) -> float")
        sets = override_sets(overrides)
        config = config if config is not None else build_config(list(config_files), sets)
        if scene is not None:
            config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, scene=scene))
        chosen = config.sim.world != type(config.sim)().world  # sim.world set by a file or an override
        if world is not None and chosen and world != config.sim.world:
            raise PemjError(f"world={world!r} and sim.world={config.sim.world!r} disagree; give one of them")
        world = world if world is not None else config.sim.world
        if world not in WORLDS:
            raise PemjError(f"world must be one of {', '.join(WORLDS)}, not {world!r}")
        _check_overrides(sets, world)
        config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, world=world))
        self.config = config
        self.render_mode = render_mode
        self.path_frames = bool(path_frames)
        self.path_info = bool(path_info) or self.path_frames
        self.frame_channel_axis = bool(frame_channel_axis)
        self.reward_function = reward
        self.world = world
        self.render_size = int(render_size)
        self.gantry = WORLDS[world](config)
        self._view: Camera | None = None
        n = self.motor_size = int(self.gantry.motor_size)
        if world == "gantry":
            reach = self.gantry.normalise(self.gantry.joint_range.T).T.astype(np.float32)
        else:
            reach = np.array([[0.0, 1.0], [0.0, 1.0]], dtype=np.float32)
        frame_shape = (FRAME_SIZE, FRAME_SIZE, 1) if self.frame_channel_axis else (FRAME_SIZE, FRAME_SIZE)
        self.action_space = spaces.Box(0.0, 1.0, shape=(n,), dtype=np.float32)
        self.observation_space = spaces.Dict({
            "frame": spaces.Box(0, 255, shape=frame_shape, dtype=np.uint8),
            "position": spaces.Box(reach[:, 0], reach[:, 1], shape=(n,), dtype=np.float32),
        })

    def _open_gl(self) -> None:
        """The gantry world's cameras, opened on first use (module docstring)."""
        if self.world != "gantry":
            return
        self.gantry.open_camera()
        if self.render_mode == "rgb_array" and self._view is None:
            self._view = Camera(self.gantry.model, CAMERA_NAME, size=self.render_size)

    def _observation(self, frame: np.ndarray) -> dict[str, np.ndarray]:
        position = self.gantry.normalise(self.gantry.position).astype(np.float32)
        space = self.observation_space["position"]
        frame = frame[:, :, None] if self.frame_channel_axis else frame
        return {"frame": np.ascontiguousarray(frame), "position": np.clip(position, space.low, space.high)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Seed (when ``seed`` is given), put the carriage at rest at the start and return (observation, {})."""
        super().reset(seed=seed)
        options = options or {}
        n = self.motor_size
        if "position" in options:
            start = np.asarray(options["position"], dtype=np.float64)
            if start.shape != (n,) or not np.all(np.isfinite(start)) or np.any((start < 0) | (start > 1)):
                raise PemjError(f"options['position'] must be {n} numbers in [0, 1], not {options['position']!r}")
        else:
            start = self.np_random.uniform(0.0, 1.0, size=n)
        self._open_gl()
        self.gantry.reset(self.gantry.normalised_to_mm(start))
        return self._observation(self.gantry.render()), {}

    def step(self, action: Sequence[float] | np.ndarray):
        """One move to ``action`` (N,) in [0, 1]^N (clamped); returns (observation, reward, False, False, info)."""
        command = np.asarray(action, dtype=np.float64)
        if command.shape != (self.motor_size,) or not np.all(np.isfinite(command)):
            raise PemjError(f"an action is {self.motor_size} finite numbers in [0, 1], not "
                            f"{np.asarray(action).tolist()!r}")
        self._open_gl()
        move = self.gantry.move(command)
        samples = np.arange(len(move)) if self.path_frames else np.array([len(move) - 1])
        frames = self.gantry.render_states(move, samples)
        observation = self._observation(frames[-1].copy())
        info: dict[str, Any] = {"samples": len(move), "settled": bool(move.settled),
                                "target": self.gantry.mm_to_normalised(move.target_mm),
                                "look_mm": np.array(move.look_mm[-1]), "heading_deg": float(move.heading_deg[-1])}
        if self.world == "gantry":
            info["duration_s"] = move.duration_s
        if self.path_info:
            info["positions"] = move.positions
            if self.world == "gantry":
                info["times_s"] = move.times_s
        if self.path_frames:
            info["frames"] = frames
        reward = 0.0 if self.reward_function is None else float(self.reward_function(observation, command, info))
        return observation, reward, False, False, info

    def render(self) -> np.ndarray | None:
        """The carriage camera's current view, (render_size, render_size, 3) uint8; None without a render mode."""
        if self.render_mode is None:
            return None
        if self.world != "gantry":
            frame = self.gantry.render()
            scale = max(self.render_size // FRAME_SIZE, 1)
            return np.repeat(np.repeat(frame, scale, axis=0), scale, axis=1)[:, :, None].repeat(3, axis=2)
        self._open_gl()
        return self._view.render_rgb(self.gantry.data)

    def close(self) -> None:
        """Free the GL contexts (idempotent)."""
        if self._view is not None:
            self._view.close()
            self._view = None
        self.gantry.close()


def body_camera_env(*, body_scene: str, scene: str | None = None, config: Config | None = None,
                    config_files: Sequence[str | Path] = (), overrides: Mapping[str, Any] | Sequence[str] = (),
                    **options: Any) -> GantryCameraEnv:
    """The environment of a shipped body's id (``pemj/Arm3Camera-v0`` …, :data:`pemj.GYMNASIUM_BODY_ENV_IDS`):
    :class:`GantryCameraEnv` on ``body_scene``. Another scene asked of such an id (``scene=``, ``sim.scene`` in
    ``overrides``, a ``config`` or config file whose scene is another) is refused in one line instead of giving
    a world the id does not name; ``pemj/GantryCamera-v0`` takes any scene."""
    from pemj.common.config import SimConfig, build_config, override_sets

    from pemj import GYMNASIUM_ENV_ID

    sets = override_sets(overrides)
    resolved = config if config is not None else build_config(list(config_files), sets)
    given = [scene] if scene is not None else []
    if resolved.sim.scene != SimConfig().scene or any(item.split("=", 1)[0].strip() == "sim.scene" for item in sets):
        given.append(resolved.sim.scene)  # set by a config, a config file or an override (even to the default)
    other = [name for name in given if Path(name).name != Path(body_scene).name]
    if other:
        raise PemjError(f"this environment id is the body of {body_scene}, not {other[0]}; for another scene make "
                        f"{GYMNASIUM_ENV_ID} with scene={other[0]!r}")
    return GantryCameraEnv(config=config, config_files=config_files, overrides=overrides, scene=body_scene,
                           **options)
