"""The plan a run prints before it starts: what is cached, what will be built, and about how long it takes."""

from __future__ import annotations

import os
from pathlib import Path

from pemj.cli.durations import _about
from pemj.common import speed_figures
from pemj.common.errors import PemjError

SCAN_FRAMES_PER_S = speed_figures.SCAN_FRAMES / speed_figures.SCAN_S
"""Frames a scan of the default scene renders and settles per second (:mod:`pemj.common.speed_figures`); for the
plan."""


CAE_S_PER_FRAME_EPOCH = speed_figures.CAE_IDLE_S / (40 * (speed_figures.SCAN_FRAMES - 200))
"""CAE pretraining seconds per training frame and epoch, idle (:mod:`pemj.common.speed_figures`); for the plan."""


OFFLINE_UPDATE_S = speed_figures.OFFLINE_UPDATE_S
"""Seconds of one update of F and I on 1,016 samples (:mod:`pemj.common.speed_figures`); for the plan."""


ITERATION_S = speed_figures.ITERATION_S
"""Seconds of an iteration of experiment 4 (:mod:`pemj.common.speed_figures`); for the plan."""


def _caes_in(folder: Path, resolved) -> list[Path]:
    """CAE files in ``folder`` named for the resolved run's scene and cae settings
    (:func:`pemj.learning.cae.cae_cache_path`), whatever data they were trained on; any scene's for a dataset given
    as a file or JPEG folder."""
    c = resolved.config.cae
    scene = resolved.world.scene_hash if resolved.world.scanned else "*"
    return sorted(folder.glob(f"cae-{c.architecture}-e{c.epochs}-s{c.seed}-{scene}-*.pt"))


def _shipped_caes(resolved) -> list[Path]:
    """Shipped CAE files for the resolved run's scene and cae settings (none for given weights, or a dataset given
    as a file or folder)."""
    from pemj.learning import cae
    if resolved.cae_weights is not None or not resolved.world.scanned:
        return []
    return _caes_in(cae.SHIPPED_DIR, resolved)


LOADED_FACTOR = 1.5
"""A load average above this many times the cores makes the plan say that its quiet-machine figures will be
exceeded, and by about how much."""


def _load_line() -> str | None:
    """A plan line for a loaded machine: its load average against its cores, and the factor by which the plan's
    figures (measured on a quiet machine) will likely be exceeded; None on a machine that is not loaded. Under load
    the stages take longer roughly in proportion to the processes competing for each core (the README's grid
    measurement: 2–3× with both cores busy; 18× at a load average of 15–37 on 2 cores)."""
    try:
        average = os.getloadavg()[0]
    except OSError:
        return None
    cores = os.cpu_count() or 1
    factor = average / cores
    if factor < LOADED_FACTOR:
        return None
    return (f"pemj:   load        this machine's load average is {average:.1f} on {cores} cores: the times below are "
            f"a quiet machine's, expect about {factor:.0f}× longer (the progress lines follow the pace measured)")


def _fingerprint_of(path: Path) -> str:
    """The dataset fingerprint in a CAE file's name (:func:`pemj.learning.cae.cae_cache_path`)."""
    return path.stem.rsplit("-", 1)[-1]


def _plan(resolved, folder: Path, start: int, plots: bool, previous_cae: dict | None = None) -> list[str]:
    """What ``pemj run`` is about to do, stage by stage, from its resolved inputs
    (:class:`pemj.experiment.preparation.ResolvedRun`, all checked) and what can be known before loading anything:
    the dataset (given, cached or scanned), the CAE (given, the run's own, cached or shipped when the
    dataset's fingerprint matches, else trained), the reference levels and the iterations."""
    from pemj.common.cache import cache_dir
    from pemj.world import dataset as ds

    config, world = resolved.config, resolved.world
    c, d = config.cae, config.dataset
    cache = cache_dir()
    if world.dataset == "file":
        dataset_line = f"given: {world.dataset_path} (dataset.path)"
    elif world.dataset == "photographs":
        dataset_line = f"read from the JPEG folder {world.dataset_path} (dataset.authors_folder)"
    elif world.scan_cached:
        dataset_line = f"cached: {world.dataset_path}"
    else:
        frames = len(ds.grid_axis(d)) ** 2
        dataset_line = (f"scan {frames:,} frames of {world.scene_file.name} into {world.dataset_path} "
                        f"({_about(frames / SCAN_FRAMES_PER_S)} on a quiet 2-core machine)")
    frames = len(ds.grid_axis(d)) ** 2 - d.test_size
    training = (f"trained now ({c.epochs} epochs, {_about(frames * c.epochs * CAE_S_PER_FRAME_EPOCH)} on a "
                f"quiet 2-core machine) and cached in {cache / 'cae'}")
    candidates = [f"{_fingerprint_of(path)} (cached)" for path in _caes_in(cache / "cae", resolved)]
    candidates += [f"{_fingerprint_of(path)} (shipped with pemj)" for path in _shipped_caes(resolved)]
    given = resolved.cae_weights is not None or not world.scanned
    known_cae, known_references = (None, None) if given else _known_inputs(resolved)
    if resolved.cae_weights is not None:
        cae_line = f"given: {resolved.cae_weights} (cae.weights)"
    elif previous_cae and previous_cae.get("cae_file") and Path(previous_cae["cae_file"]).is_file():
        cae_line = f"the run's own, {previous_cae['cae_file']} ({previous_cae.get('cae_source')} when it started)"
    elif known_cae is not None:
        cae_line = f"{known_cae[1]}: {known_cae[0]} (made from this dataset: its fingerprint matches)"
    elif candidates:
        cae_line = (f"the one made from this dataset, found by the dataset's fingerprint among "
                    f"{', '.join(candidates)}; if none matches, {training}")
    else:
        cae_line = f"{training} (none is cached or shipped for this scene and these cae settings)"
    updates = config.run.reference_updates
    reference_line = ("predict-the-mean and the code-pair distance only (run.reference_updates is 0)" if updates == 0
                      else f"predict-the-mean, and F and I after {updates} offline updates on a uniform memory: "
                           + (f"cached: {known_references}" if known_references is not None else
                              "from the cache if this dataset and CAE were seen before, else computed now "
                              f"({_about(updates * OFFLINE_UPDATE_S)})"))
    total = config.run.iterations
    iterations_line = (f"{start} -> {total} into {folder} (checkpoint every {config.run.checkpoint_every}; "
                       f"{_about((total - start) * ITERATION_S)} at experiment 4's pace on a quiet machine)")
    figures_line = (f"{folder / 'figures'}" if plots else "not drawn (--no-plots); 'pemj plot' draws them")
    load = _load_line()
    return [f"pemj: plan (cache folder {cache}):",
            *([load] if load else []),
            f"pemj:   numerics    {_numerics_line()}",
            f"pemj:   dataset     {dataset_line}",
            f"pemj:   CAE         {cae_line}",
            f"pemj:   references  {reference_line}",
            f"pemj:   iterations  {iterations_line}",
            f"pemj:   figures     {figures_line}"]


def _known_inputs(resolved) -> tuple[tuple[Path, str] | None, Path | None]:
    """((the CAE file, "cached" or "shipped with pemj"), the reference levels' cache file) that a resolved run
    will take, where its scan is cached and they are there (else None each): what lets the plan
    say "cached" instead of "if none matches". Reads the cached scan's frames for their fingerprint."""
    from pemj.experiment.diagnose import references_path
    from pemj.experiment.preparation import world_key
    from pemj.learning.cae import SHIPPED_DIR, FrozenEncoder, cae_cache_path, dataset_fingerprint, load_cae
    from pemj.world import dataset as ds

    config, world = resolved.config, resolved.world
    if not (world.scanned and world.scan_cached):
        return None, None
    try:
        dataset = ds.load_dataset(world.dataset_path, world.scene_hash)
    except PemjError:
        return None, None  # the run's own check names the problem
    fingerprint = dataset_fingerprint(dataset)
    cached = cae_cache_path(config, dataset, fingerprint)
    shipped = SHIPPED_DIR / cached.name
    found = (cached, "cached") if cached.is_file() else (shipped, "shipped with pemj") if shipped.is_file() else None
    if found is None:
        return None, None
    try:
        encoder = FrozenEncoder(load_cae(found[0])[0])
    except PemjError:
        return found, None
    settings = (config.models, config.memory.capacity, config.run.reference_updates)
    references = references_path(*settings, world_key(dataset, encoder))
    return found, references if references.is_file() else None


def _numerics_line() -> str:
    """The plan's line on the arithmetic: pinned to the portable kernels, or why not (pemj.common.numerics)."""
    from pemj.common import numerics
    pinned = numerics.state()
    if pinned.applied:
        late = f"; {', '.join(pinned.loaded_before)} loaded before pemj (run.json says which kernels ran)" \
            if pinned.loaded_before else ""
        return ("portable: the same bits on any x86-64 CPU with AVX2 and FMA, for the same library versions "
                f"({numerics.MODE_VARIABLE}=native for this CPU's own kernels){late}")
    return f"this CPU's own kernels ({pinned.reason}): the same bits only on this CPU kind"


def _training_note(resolved) -> str:
    """Said just before a resolved run's CAE is trained: why no shipped or cached CAE could be used."""
    from pemj.common.cache import cache_dir

    config = resolved.config
    shipped = _shipped_caes(resolved)
    if shipped:
        fingerprints = ", ".join(_fingerprint_of(path) for path in shipped)
        why = (f"the shipped CAE for this scene ({', '.join(path.name for path in shipped)}) was made from a dataset "
               f"with fingerprint {fingerprints}, and this dataset's differs (another MuJoCo or Mesa can render "
               "other bytes), so it is not used")
    else:
        why = "no CAE is cached or shipped for this dataset and these cae settings"
    return (f"pemj: CAE: {why}; training one now ({config.cae.epochs} epochs), cached in {cache_dir() / 'cae'} "
            "for later runs")


SMOKE_TEST_MAX_EPOCHS = 10
"""A CAE of fewer epochs than this (the paper's is 40) makes a smoke-test world, as configs/tiny.yaml's 2."""


def _smoke_test_note(config) -> str | None:
    """A note for a run in a smoke-test world (a coarser scan grid than the default 5 mm, or a CAE of a few
    epochs, as configs/tiny.yaml): its MSEs and reference levels carry no meaning; None for a real world."""
    from pemj.common.config import DatasetConfig

    d, c = config.dataset, config.cae
    coarse = d.grid_step_mm > DatasetConfig().grid_step_mm and not (d.path or d.authors_folder)
    if not coarse and c.epochs >= SMOKE_TEST_MAX_EPOCHS:
        return None
    return (f"pemj: note: this is a smoke-test world (a {d.grid_step_mm:g} mm scan grid, a {c.epochs}-epoch CAE): "
            "its MSEs and reference levels carry no meaning; it shows that the pipeline runs, nothing more")
