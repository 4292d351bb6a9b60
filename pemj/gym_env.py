"""The gantry world as a Gymnasium environment: ``pemj/GantryCamera-v0`` (:data:`pemj.GYMNASIUM_ENV_ID`).

An action is a target position p ∈ [0, 1]² (normalised motor units, p = mm / ``sim.motor_range_mm``);
a step is one move of the gantry with the true dynamics, :meth:`pemj.sim.Gantry.move`, exactly as
pemj's own loop makes it (:meth:`pemj.loop.Experiment.step`), and its frames come from
:meth:`pemj.sim.Gantry.render_states`, as the loop's do. Nothing about the move is re-implemented here.

* Observation: ``{"frame": (64, 64) uint8, "position": (2,) float32}``: the settled grayscale
  frame of the carriage camera and the measured carriage position, normalised. Commands reach
  [0, 1]²; the position space spans the joint range (−5..790 mm), since a settled carriage sits
  within ``sim.settle_position_mm`` of its target and may end a hair below 0.
* ``info`` of a step: ``positions`` (n, 2) float64, the move's path samples (start, one per
  ``sim.sample_spacing_mm`` of path, end), normalised; ``times_s`` (n,) their simulated times, s;
  ``duration_s`` the simulated duration of the move, s; ``settled`` whether it settled before
  ``sim.move_timeout_s``; ``target`` (2,) the clamped command; with ``path_frames=True`` also
  ``frames`` (n, 64, 64) uint8, the frame at every sample.
* Reward: 0.0 (the motivation is intrinsic), or ``reward(observation, action, info) -> float``.
* Episodes never end by themselves (``terminated`` and ``truncated`` are False): a run of the
  paper is one long episode of 5000 moves. Pass ``max_episode_steps`` to :func:`gymnasium.make`
  for a time limit.
* ``reset(seed=…)`` seeds the environment's ``np_random``, which draws the start position
  uniformly in [0, 1]²; ``reset(options={"position": (x, y)})`` starts at a given one.
* ``render_mode="rgb_array"``: :meth:`render` returns the carriage camera's view in colour,
  ``render_size`` × ``render_size`` × 3 uint8 (a second renderer; the scene's offscreen buffer
  must be at least that large, 256 px in the shipped scenes).

The world defaults to pemj's default scene (``sim.scene``); ``scene``, ``config_files`` and
``overrides`` choose another, as ``pemj run --config/--set`` do. Worlds are looked up by name in
:data:`WORLDS`; a second world (one that moves through ``move``/``render_states``/``reset`` as
:class:`~pemj.sim.Gantry` does) is added there.

Needs ``pip install 'pemj[gym]'`` and an offscreen GL backend (see :mod:`pemj.gl`).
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
    raise ModuleNotFoundError("pemj.gym_env needs Gymnasium: pip install 'pemj[gym]'", name="gymnasium") from error

from pemj.camera import FRAME_SIZE, Camera
from pemj.config import Config
from pemj.errors import PemjError
from pemj.sim import AXES, CAMERA_NAME, MM_PER_M, Gantry

RENDER_SIZE = 256
"""Default side of the ``rgb_array`` view, pixels (the shipped scenes' offscreen buffer)."""
RENDER_FPS = 1
"""``metadata["render_fps"]`` for video wrappers: one rendered frame per move."""
WORLDS: dict[str, Callable[[Config], Gantry]] = {"gantry": lambda config: Gantry(config.sim, render=True)}
"""The worlds a step can move in, by name: ``gantry``, the MuJoCo re-simulation of :mod:`pemj.sim`."""

Reward = Callable[[dict, np.ndarray, dict], float]
"""``reward(observation, action, info) -> float`` of one step; the default reward is 0."""


class GantryCameraEnv(gymnasium.Env):
    """The 2-axis gantry with its top-down camera (module docstring: spaces, info, seeding).

    ``render_mode``: None or ``"rgb_array"``. ``config``: a full :class:`~pemj.config.Config`
    (only its ``sim`` section is used); or ``config_files`` and ``overrides`` (dotted keys, e.g.
    ``{"sim.scene": "scene.xml"}`` or ``["sim.scene=scene.xml"]``) applied over the defaults, as
    :func:`pemj.api.make_config` does. ``scene``: a shortcut for ``sim.scene``. ``path_frames``:
    also return every path sample's frame in ``info["frames"]``. ``reward``: see :data:`Reward`.
    ``world``: a key of :data:`WORLDS`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, render_mode: str | None = None, *, config: Config | None = None,
                 config_files: Sequence[str | Path] = (), overrides: Mapping[str, Any] | Sequence[str] = (),
                 scene: str | None = None, path_frames: bool = False, reward: Reward | None = None,
                 render_size: int = RENDER_SIZE, world: str = "gantry") -> None:
        from pemj.config import build_config, override_sets

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise PemjError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        if world not in WORLDS:
            raise PemjError(f"world must be one of {', '.join(WORLDS)}, not {world!r}")
        if config is not None and (config_files or overrides):
            raise PemjError("give config, or config_files and overrides, not both")
        if reward is not None and not callable(reward):
            raise PemjError("reward must be a function reward(observation, action, info) -> float")
        config = config if config is not None else build_config(list(config_files), override_sets(overrides))
        if scene is not None:
            config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, scene=scene))
        self.config = config
        self.render_mode = render_mode
        self.path_frames = bool(path_frames)
        self.reward_function = reward
        self.world = world
        self.gantry = WORLDS[world](config)
        self._view: Camera | None = None
        try:
            if render_mode == "rgb_array":
                self._view = Camera(self.gantry.model, CAMERA_NAME, size=int(render_size))
        except BaseException:
            self.gantry.close()
            raise
        model = self.gantry.model
        joints = [model.joint(axis).id for axis in AXES]
        reach = (model.jnt_range[joints] * MM_PER_M / config.sim.motor_range_mm).astype(np.float32)
        self.action_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Dict({
            "frame": spaces.Box(0, 255, shape=(FRAME_SIZE, FRAME_SIZE), dtype=np.uint8),
            "position": spaces.Box(reach[:, 0], reach[:, 1], shape=(2,), dtype=np.float32),
        })

    def _observation(self, frame: np.ndarray) -> dict[str, np.ndarray]:
        position = self.gantry.mm_to_normalised(self.gantry.position_mm).astype(np.float32)
        space = self.observation_space["position"]
        return {"frame": frame, "position": np.clip(position, space.low, space.high)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Seed (when ``seed`` is given), put the carriage at rest at the start and return (observation, {})."""
        super().reset(seed=seed)
        options = options or {}
        if "position" in options:
            start = np.asarray(options["position"], dtype=np.float64)
            if start.shape != (2,) or not np.all(np.isfinite(start)) or np.any((start < 0) | (start > 1)):
                raise PemjError(f"options['position'] must be two numbers in [0, 1], not {options['position']!r}")
        else:
            start = self.np_random.uniform(0.0, 1.0, size=2)
        self.gantry.reset(self.gantry.normalised_to_mm(start))
        return self._observation(self.gantry.render()), {}

    def step(self, action: Sequence[float] | np.ndarray):
        """One move to ``action`` (2,) in [0, 1]² (clamped); returns (observation, reward, False, False, info)."""
        command = np.asarray(action, dtype=np.float64)
        if command.shape != (2,) or not np.all(np.isfinite(command)):
            raise PemjError(f"an action is two finite numbers in [0, 1], not {np.asarray(action).tolist()!r}")
        move = self.gantry.move(command)
        samples = np.arange(len(move)) if self.path_frames else np.array([len(move) - 1])
        frames = self.gantry.render_states(move, samples)
        observation = self._observation(frames[-1].copy())
        info: dict[str, Any] = {"positions": move.positions, "times_s": move.times_s,
                                "duration_s": move.duration_s, "settled": move.settled,
                                "target": self.gantry.mm_to_normalised(move.target_mm)}
        if self.path_frames:
            info["frames"] = frames
        reward = 0.0 if self.reward_function is None else float(self.reward_function(observation, command, info))
        return observation, reward, False, False, info

    def render(self) -> np.ndarray | None:
        """The carriage camera's current view, (render_size, render_size, 3) uint8; None without a render mode."""
        if self._view is None:
            return None
        return self._view.render_rgb(self.gantry.data)

    def close(self) -> None:
        """Free the GL contexts (idempotent)."""
        if self._view is not None:
            self._view.close()
            self._view = None
        self.gantry.close()

