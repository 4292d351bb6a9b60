"""pemj: intrinsic motivation grounded on multi-level prediction-error dynamics.

A re-implementation of Schillaci, Ciria & Lara, "Tracking Emotions: Intrinsic Motivation
Grounded on Multi-Level Prediction Error Dynamics" (ICDL-EpiRob 2020), in which the
authors' dataset look-up simulator is replaced by a MuJoCo gantry with a top-down camera.
"""

from pemj.common import numerics as _numerics
_numerics.pin()  # before anything imports NumPy, SciPy, numba or torch (pemj.common.numerics)

__version__ = "0.1.0"

GYMNASIUM_ENV_ID = "pemj/GantryCamera-v0"
"""The Gymnasium id of :class:`pemj.world.gym_env.GantryCameraEnv`; ``import pemj`` registers it when Gymnasium is
installed (``pip install 'pemj[gym]'``), so that ``gymnasium.make(GYMNASIUM_ENV_ID)`` finds it."""
GYMNASIUM_BODY_ENV_IDS = {"pemj/Arm3Camera-v0": "scene_v3_arm3.xml", "pemj/Arm7Camera-v0": "scene_v3_arm7.xml"}
"""The Gymnasium ids of the other shipped bodies (docs/bodies.md) → their scenes: the same environment class
with ``scene`` set, registered beside :data:`GYMNASIUM_ENV_ID`."""

API = ("make_config", "run_experiment", "resume_experiment", "load_metrics", "run_grid", "load_grid_metrics",
       "build_report", "build_worlds_report")
"""The functions of :mod:`pemj.api`, also reachable as ``pemj.<name>`` (imported on first use)."""
__all__ = ["GYMNASIUM_ENV_ID", "GYMNASIUM_BODY_ENV_IDS", *API]


def __getattr__(name: str):
    if name in API:
        from pemj import api

        return getattr(api, name)
    raise AttributeError(f"module 'pemj' has no attribute {name!r}")


def _register_gymnasium_env() -> None:
    """Register the environment by its entry point (nothing of pemj's is imported until it is made)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ModuleNotFoundError:
        return
    if GYMNASIUM_ENV_ID not in registry:
        register(id=GYMNASIUM_ENV_ID, entry_point="pemj.world.gym_env:GantryCameraEnv")
    for env_id, scene in GYMNASIUM_BODY_ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="pemj.world.gym_env:body_camera_env", kwargs={"body_scene": scene})


_register_gymnasium_env()
