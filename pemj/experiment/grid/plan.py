"""A grid's plan: its runs (experiment config × seed), each with its folder and its resolved configuration,
validated before anything runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from pemj.common.config import Config, build_config, config_from_dict, config_to_dict
from pemj.common.errors import PemjError
from pemj.experiment.runlog import RUN_FILE, command_line


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid: which configs, which seed, where (relative to the grid folder).

    ``resolved`` is the full configuration, resolved on the driver, so that a worker on another
    machine needs none of the driver's files.
    """

    experiment: str
    config_files: tuple[str, ...]
    sets: tuple[str, ...]
    seed: int
    folder: str
    resolved: dict = field(default_factory=dict, compare=False)
    compress: bool = False
    """Gzip the finished run's metrics (metrics.csv → metrics.csv.gz), e.g. for a grid that is committed."""
    command: str = ""
    """The command that started the grid, on the driver (``pemj grid …``): what run.json records as ``command``,
    also where a worker was started otherwise (a Ray worker's own command line is Ray's)."""
    driver_cache: str = ""
    """pemj's cache folder on the driver: a run made on another node records its CAE file there, as the driver's
    copy of the cache names it (the node's own path goes to ``cae.cae_file_on_node``)."""

    def config(self) -> Config:
        return config_from_dict(self.resolved, f"the grid's config for {self.folder}")

    @property
    def name(self) -> str:
        return self.folder


def run_folder_name(experiment: str, seed: int) -> str:
    """Where a grid keeps a run, relative to the grid folder: ``<experiment>/seed<N>``."""
    return f"{experiment}/seed{seed}"


def run_folders(grid_dir: str | Path) -> list[Path]:
    """Every run folder of a grid (each holding run.json), sorted by path; finished or not."""
    return sorted(path.parent for path in Path(grid_dir).glob(f"*/seed*/{RUN_FILE}"))


MAX_GRID_SEED = 2 ** 32 - 1
"""The largest seed a grid accepts (run seeds are unsigned 32-bit, as NumPy's SeedSequence entropy)."""


MAX_GRID_SEEDS = 10_000
"""The most seeds a grid takes per experiment (a count beyond it is a typo, not a grid that could finish)."""


def parse_seeds(seeds: int | str | Iterable[int]) -> list[int]:
    """The seeds a grid runs, in order and without repeats.

    An int N, or a string of one number, means seeds 0..N−1 (the first N); a string with ranges and lists,
    ``"1000-1002,2000"``, names the seeds themselves (``"7-7"`` is seed 7 alone); an iterable of ints names
    them too. Refuses an empty choice, negative or too large seeds, and malformed strings, in one line.
    """
    if isinstance(seeds, bool):
        raise PemjError(f"--seeds must be a count or a list of seeds, not {seeds!r}")
    if isinstance(seeds, int) or (isinstance(seeds, str) and seeds.strip().isdigit()):
        count = int(seeds)
        if not 1 <= count <= MAX_GRID_SEEDS:
            raise PemjError(f"--seeds must be a count from 1 to {MAX_GRID_SEEDS:,} (or seeds like 1000-1002), "
                            f"not {count}")
        return list(range(count))
    if isinstance(seeds, str):
        chosen: list[int] = []
        for part in seeds.replace(" ", "").split(","):
            low, dash, high = part.partition("-")
            if not low.isdigit() or (dash and not high.isdigit()):
                raise PemjError(f"--seeds {seeds!r}: {part!r} is neither a seed nor a range like 1000-1002 "
                                "(give a count, e.g. 5, or seeds and ranges, e.g. 1000-1002,2000)")
            first, last = int(low), int(high) if dash else int(low)
            if last < first:
                raise PemjError(f"--seeds {seeds!r}: the range {part} runs backwards; write {last}-{first}")
            if last - first >= MAX_GRID_SEEDS:
                raise PemjError(f"--seeds {seeds!r}: the range {part} holds more than {MAX_GRID_SEEDS:,} seeds")
            chosen.extend(range(first, last + 1))
    else:
        try:
            chosen = [int(seed) for seed in seeds]
        except (TypeError, ValueError):
            raise PemjError(f"seeds must be a count, a string like '1000-1002,2000' or a list of ints, not "
                            f"{seeds!r}") from None
    if not chosen:
        raise PemjError("--seeds chose no seed; give a count, e.g. 5, or seeds, e.g. 1000-1002,2000")
    outside = [seed for seed in chosen if not 0 <= seed <= MAX_GRID_SEED]
    if outside:
        raise PemjError(f"--seeds must lie in 0..{MAX_GRID_SEED}, not {outside[0]}")
    return list(dict.fromkeys(chosen))


def plan_grid(config_files: Iterable[str], seeds: int | str | Iterable[int], iterations: int | None = None,
              sets: Iterable[str] = (), compress: bool = False, with_configs: Iterable[str] = ()) -> list[RunSpec]:
    """The runs of a grid, validated up front so that a bad config fails before anything runs: each config is
    built, and each distinct set of inputs (world, dataset, CAE, update path) resolved and checked once
    (:func:`pemj.experiment.preparation.resolve`).

    ``with_configs``: config files layered on every experiment's own, in order (``pemj grid --with``, as
    ``pemj run --config EXP --config WITH``), e.g. ``configs/authors.yaml``; the experiment is still named
    after its own file.

    ``seeds``: :func:`parse_seeds`' count or choice. Seed-major order (every experiment's first seed, then
    every second one, ...), so that a grid cut short still covers every experiment. A ``run.seed`` among
    ``sets`` is refused: the grid sets each run's seed.
    """
    config_files = [str(Path(path)) for path in config_files]
    if not config_files:
        raise PemjError("--configs matched no file; pass e.g. --configs configs/exp*.yaml")
    chosen = parse_seeds(seeds)
    sets = list(sets)
    if any(assignment.replace(" ", "").startswith("run.seed=") for assignment in sets):
        raise PemjError("a grid sets each run's seed itself; choose the seeds with --seeds (a count, or seeds "
                        "like 1000-1002,2000), not --set run.seed")
    extra = sets + ([f"run.iterations={iterations}"] if iterations is not None else [])
    shared = tuple(str(Path(path)) for path in with_configs)
    stems = [Path(path).stem for path in config_files]
    if len(set(stems)) != len(stems):
        raise PemjError("two --configs files share a name; experiment folders are named after the files")
    from pemj.common.cache import cache_path
    from pemj.experiment.preparation import resolve

    driver_cache = cache_path()  # named, not made: a plan that is refused leaves nothing behind
    specs = []
    checked: set[tuple] = set()
    for seed in chosen:
        for path, stem in zip(config_files, stems):
            sets_of_run = tuple(extra + [f"run.seed={seed}"])
            config = build_config([path, *shared], list(sets_of_run))
            inputs_key = (config.sim, config.dataset, config.cae, config.models, config.run.tensorboard)
            if inputs_key not in checked:  # the seeds of one experiment share their inputs: resolved once
                resolve(config)
                checked.add(inputs_key)
            resolved = config_to_dict(config)
            specs.append(RunSpec(stem, (path, *shared), sets_of_run, seed, run_folder_name(stem, seed), resolved,
                                 compress, command_line(), str(driver_cache)))
    return specs
