"""Shared fixtures: the ``gl`` marker's skip, small configs and small datasets others can reuse.

The GL backend is chosen here, at collection time and before any test module imports mujoco,
exactly as the CLI does at the process edge. Tests marked ``@pytest.mark.gl`` skip cleanly
(with the reason) where no backend works; everything else runs on the fake camera.
"""

from __future__ import annotations

import dataclasses

import pytest

from pemj.world import gl
from pemj.common.config import Config, DatasetConfig, SimConfig

gl.ensure_backend(required=False)

SMALL_GRID_MAX_MM = 60.0
"""Small test grid: 0..60 mm at 5 mm = 13 × 13 = 169 points (the full scan has 24,964)."""
SMALL_TEST_SIZE = 20
"""Test-set size of the small datasets."""


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("gl") is not None and not gl.backend():
        try:
            gl.ensure_backend()
        except Exception as error:  # the PemjError that names the packages to install
            pytest.skip(f"no offscreen GL backend: {error}")


@pytest.fixture
def sim_config() -> SimConfig:
    """The default simulator settings."""
    return SimConfig()


@pytest.fixture(scope="session")
def small_dataset_config() -> DatasetConfig:
    """A 13 × 13 grid over 0..60 mm with a 20-sample test set."""
    return DatasetConfig(grid_max_mm=SMALL_GRID_MAX_MM, test_size=SMALL_TEST_SIZE)


@pytest.fixture(scope="session")
def small_config(small_dataset_config: DatasetConfig) -> Config:
    """A full :class:`Config` whose dataset is the small grid (not validated: 60 mm < motor range)."""
    return dataclasses.replace(Config(), dataset=small_dataset_config)


@pytest.fixture(scope="session")
def small_dataset(small_dataset_config: DatasetConfig):
    """A real scan of the small grid (needs GL: skips without a backend). Do not modify it."""
    from pemj.world.dataset import scan

    if not gl.backend():
        pytest.skip("no offscreen GL backend for the scan")
    return scan(SimConfig(), small_dataset_config)


@pytest.fixture(scope="session")
def fake_dataset(small_dataset_config: DatasetConfig):
    """The small grid scanned with the fake camera (no GL needed). Do not modify it."""
    from pemj.world.dataset import scan

    return scan(SimConfig(), small_dataset_config, fake_camera=True)


@pytest.fixture
def pemj_cache(tmp_path, monkeypatch):
    """A private ``$PEMJ_CACHE`` folder for the test."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("PEMJ_CACHE", str(folder))
    return folder


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory):
    """A session-wide ``$PEMJ_CACHE`` holding the dataset and CAE of ``configs/tiny.yaml``.

    Built once (a 16 × 16 scan and a 2-epoch CAE, a few seconds), then shared by the loop,
    CLI and grid tests; subprocesses inherit it through the environment.
    """
    import os
    from pathlib import Path

    from pemj.learning.cae import ensure_cae
    from pemj.common.config import build_config
    from pemj.world.sources import dataset_of

    if not gl.backend():
        pytest.skip("no offscreen GL backend")
    folder = tmp_path_factory.mktemp("pemj-cache")
    previous = os.environ.get("PEMJ_CACHE")
    os.environ["PEMJ_CACHE"] = str(folder)
    config = build_config([Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml"])
    ensure_cae(config, dataset_of(config))
    yield folder
    if previous is None:
        os.environ.pop("PEMJ_CACHE", None)
    else:
        os.environ["PEMJ_CACHE"] = previous


def _default_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def take_sigint_as_ctrl_c():
    """A ``preexec_fn`` for a child that a test interrupts with SIGINT: the signal's default action, so
    that Python turns it into KeyboardInterrupt as on a user's Ctrl-C.

    A shell starts background jobs with SIGINT ignored (``pytest … &``, nohup, CI runners), and a child
    inherits that; a pemj started so rightly ignores SIGINT, and the test could not play the Ctrl-C.
    """
    return _default_sigint


@pytest.fixture(scope="session")
def fake_run_inputs(fake_dataset, tmp_path_factory):
    """``inputs_for(config)``: :class:`~pemj.experiment.preparation.RunInputs` on the fake-camera scan, with a CAE of
    ``config.cae`` trained on it in a private cache and reference levels without the offline F; no GL."""
    import os

    from pemj.learning.cae import ensure_cae
    from pemj.experiment.diagnose import World, run_references
    from pemj.experiment.preparation import RunInputs

    cache = tmp_path_factory.mktemp("fake-inputs-cache")

    def inputs_for(config: Config) -> RunInputs:
        previous = os.environ.get("PEMJ_CACHE")
        os.environ["PEMJ_CACHE"] = str(cache)
        try:
            encoder = ensure_cae(config, fake_dataset)
        finally:
            if previous is None:
                os.environ.pop("PEMJ_CACHE")
            else:
                os.environ["PEMJ_CACHE"] = previous
        world = World.of(fake_dataset, encoder.encode, config.sim.motor_range_mm)
        return RunInputs(fake_dataset, encoder, run_references(world, config.models, config.memory.capacity, 0))

    return inputs_for
