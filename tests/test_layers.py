"""The architecture, checked: every module belongs to one layer, and a layer imports only what it may.

The layers and why the package stays flat are in docs/architecture.md. Imports are read from the
source (inside functions too), so a lazy import cannot slip past.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pemj"

LAYERS: dict[str, set[str]] = {
    "common": {"config", "errors", "seeding", "cache", "files", "numerics", "speed_figures"},
    "world": {"assets", "gl", "camera", "textures", "sim", "lookup", "dataset", "gym_env", "outcome_goals",
              "view"},
    "learning": {"models", "training", "epoch", "cae", "memory", "goals"},
    "motivation": {"monitor", "selection"},
    "experiment": {"preparation", "loop", "runlog", "diagnose", "grid", "replay", "tensorboard", "verify",
                   "competence"},
    "presentation": {"plots", "cae_plots", "diagnose_plots", "report", "worlds_report", "cli", "__main__", "api",
                     "competence_report", "statistics"},
    "benchmarks": {"bench_world", "bench_learning", "bench_loop", "bench_costs"},
}
"""Each module of pemj/ in exactly one layer. ``pemj/__init__.py`` is in none: it is the package's front
door, holding ``__version__`` and loading the Python API (:mod:`pemj.api`) on first attribute access, so
a module's bare ``import pemj`` (for the version) loads nothing else and is not counted."""

MAY_IMPORT: dict[str, set[str]] = {
    "common": {"common"},
    "world": {"common", "world"},
    "learning": {"common", "learning"},
    "motivation": {"common", "motivation"},
    "experiment": {"common", "world", "learning", "motivation", "experiment"},
    "presentation": set(LAYERS),
    "benchmarks": set(LAYERS),
}
"""The layers whose modules a layer's modules may import."""

FORBIDDEN_LIBRARIES: dict[str, set[str]] = {
    "common": {"torch", "mujoco", "minisom", "matplotlib"},
    "world": {"torch", "minisom", "matplotlib"},
    "learning": {"mujoco", "matplotlib"},
    "motivation": {"torch", "mujoco", "minisom", "matplotlib"},
    "experiment": {"matplotlib"},
}
"""Third-party packages a layer never imports: the simulator knows nothing of torch, the models
nothing of mujoco, the monitor neither; drawing belongs to the presentation layer."""


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """(pemj modules, top-level third-party packages) imported anywhere in ``path``."""
    modules, libraries = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "pemj":
                names = [f"pemj.{alias.name}" for alias in node.names]
            else:
                names = [node.module]
        else:
            continue
        for name in names:
            if name == "pemj":
                continue
            if name.startswith("pemj."):
                part = name.split(".")[1]
                if (PACKAGE / f"{part}.py").is_file():
                    modules.add(part)
            else:
                libraries.add(name.split(".")[0])
    return modules, libraries


def _layer_of(module: str) -> str:
    return next(layer for layer, members in LAYERS.items() if module in members)


MODULES = sorted(path.stem for path in PACKAGE.glob("*.py") if path.stem != "__init__")


def test_every_module_is_in_exactly_one_layer():
    placed = [module for members in LAYERS.values() for module in members]
    assert sorted(placed) == sorted(set(placed)), "a module is in two layers"
    assert set(placed) == set(MODULES), (f"unplaced: {sorted(set(MODULES) - set(placed))}; "
                                         f"gone: {sorted(set(placed) - set(MODULES))}")


@pytest.mark.parametrize("module", MODULES)
def test_module_imports_only_what_its_layer_may(module):
    layer = _layer_of(module)
    modules, libraries = _imports(PACKAGE / f"{module}.py")
    wrong = sorted(m for m in modules if _layer_of(m) not in MAY_IMPORT[layer])
    assert not wrong, f"{module} ({layer}) imports {[(m, _layer_of(m)) for m in wrong]}"
    banned = sorted(libraries & FORBIDDEN_LIBRARIES.get(layer, set()))
    assert not banned, f"{module} ({layer}) imports {banned}"


def test_the_checker_sees_lazy_and_from_imports(tmp_path):
    source = tmp_path / "probe.py"
    source.write_text("def f():\n    import torch.nn\n    from pemj import sim\n    from pemj.monitor import valence\n")
    assert _imports(source) == ({"sim", "monitor"}, {"torch"})


def test_no_two_modules_import_each_other_even_through_others():
    """The import graph between pemj's modules (lazy imports included) has no cycle: each module can be read, and
    tested, with what it depends on below it (camera and sim once imported each other; their shared geometry is
    pemj.view now)."""
    graph = {module: _imports(PACKAGE / f"{module}.py")[0] - {module} for module in MODULES}
    state: dict[str, str] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = "open"
        for other in sorted(graph.get(module, ())):
            if state.get(other) == "open":
                raise AssertionError(f"import cycle: {' -> '.join(path[path.index(other):] + [other])}")
            if other not in state:
                visit(other, path + [other])
        state[module] = "done"

    for module in MODULES:
        if module not in state:
            visit(module, [module])
