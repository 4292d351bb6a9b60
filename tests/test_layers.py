"""The architecture, checked: every module belongs to one layer, and a layer imports only what it may.

The layers are pemj's folders (docs/architecture.md). Imports are read from the
source (inside functions too), so a lazy import cannot slip past.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pemj"

LAYERS: dict[str, str] = {
    "common": "what every layer shares: config, errors, seeds, cache, files, numerics",
    "world": "the bodies, the look-up world, camera, GL, dataset, outcome goals, Gymnasium",
    "learning": "the CAE, the forward and inverse models and their training, the memory, the goal SOM",
    "motivation": "the prediction-error monitor and the goal and command rules",
    "experiment": "a run's preparation, the loop, the run folder, competence, grids, verify, diagnose",
    "presentation": "figures, reports and their statistics",
    "interface": "the command line and the Python API (pemj/cli/, pemj/api.py, pemj/__main__.py)",
    "bench": "the benchmarks",
}
"""The layers, bottom up. Each is a folder of pemj/ (``interface`` is the command line's package and the modules
left at the top). ``pemj/__init__.py`` is in none: it is the package's front door, holding ``__version__`` and
loading the Python API (:mod:`pemj.api`) on first attribute access, so a module's bare ``import pemj`` (for the
version) loads nothing else and is not counted."""

INTERFACE = {"api", "__main__", "cli"}
"""The top-level modules and packages of the interface layer."""

MAY_IMPORT: dict[str, set[str]] = {
    "common": {"common"},
    "world": {"common", "world"},
    "learning": {"common", "learning"},
    "motivation": {"common", "motivation"},
    "experiment": {"common", "world", "learning", "motivation", "experiment"},
    "presentation": {"common", "world", "learning", "motivation", "experiment", "presentation"},
    "interface": set(LAYERS) - {"bench"},
    "bench": set(LAYERS),
}
"""The layers whose modules a layer's modules may import: only down the stack (the command line starts a
benchmark by its name, ``importlib``, which this check does not count)."""

FORBIDDEN_LIBRARIES: dict[str, set[str]] = {
    "common": {"torch", "mujoco", "minisom", "matplotlib"},
    "world": {"torch", "minisom", "matplotlib"},
    "learning": {"mujoco", "matplotlib"},
    "motivation": {"torch", "mujoco", "minisom", "matplotlib"},
    "experiment": {"matplotlib"},
}
"""Third-party packages a layer never imports: the simulator knows nothing of torch, the models nothing of
mujoco, the monitor neither; drawing belongs to the presentation layer."""


def _module_name(path: Path) -> str:
    """``pemj/world/sim.py`` → ``world.sim``; a package's ``__init__.py`` → the package's name."""
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = sorted(_module_name(path) for path in PACKAGE.rglob("*.py")
                 if path != PACKAGE / "__init__.py" and "data" not in path.relative_to(PACKAGE).parts)
"""Every module and package of pemj by its dotted name under ``pemj``."""


def _source(module: str) -> Path:
    as_file = PACKAGE / (module.replace(".", "/") + ".py")
    return as_file if as_file.is_file() else PACKAGE / module.replace(".", "/") / "__init__.py"


def _resolve(dotted: str) -> str | None:
    """The pemj module a dotted name under ``pemj`` names: the longest prefix that is a module or package."""
    parts = dotted.split(".")
    for end in range(len(parts), 0, -1):
        name = ".".join(parts[:end])
        if name in MODULES:
            return name
    return None


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """(pemj modules, top-level third-party packages) imported anywhere in ``path``."""
    modules, libraries = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "pemj" or node.module.startswith("pemj."):
                names = [f"{node.module}.{alias.name}" for alias in node.names]
            else:
                names = [node.module]
        else:
            continue
        for name in names:
            if name == "pemj" or name.startswith("pemj.__version__"):
                continue
            if name.startswith("pemj."):
                module = _resolve(name[len("pemj."):])
                if module is not None:
                    modules.add(module)
            else:
                libraries.add(name.split(".")[0])
    return modules, libraries


def _layer_of(module: str) -> str:
    top = module.split(".")[0]
    return "interface" if top in INTERFACE else top


def test_every_folder_is_a_layer_and_the_top_holds_only_the_interface():
    folders = {path.name for path in PACKAGE.iterdir() if (path / "__init__.py").is_file()}
    assert folders - {"cli"} == set(LAYERS) - {"interface"}, "a folder of pemj/ that is not a layer, or the reverse"
    top = {path.stem for path in PACKAGE.glob("*.py")} - {"__init__"}
    assert top | {"cli"} <= INTERFACE | {"cli"}, f"modules at the top that belong in a layer: {sorted(top - INTERFACE)}"


@pytest.mark.parametrize("module", MODULES)
def test_module_imports_only_what_its_layer_may(module):
    layer = _layer_of(module)
    modules, libraries = _imports(_source(module))
    wrong = sorted(m for m in modules if _layer_of(m) not in MAY_IMPORT[layer])
    assert not wrong, f"{module} ({layer}) imports {[(m, _layer_of(m)) for m in wrong]}"
    banned = sorted(libraries & FORBIDDEN_LIBRARIES.get(layer, set()))
    assert not banned, f"{module} ({layer}) imports {banned}"


def test_the_checker_sees_lazy_and_from_imports(tmp_path):
    source = tmp_path / "probe.py"
    source.write_text("def f():\n    import torch.nn\n    from pemj.world import sim\n"
                      "    from pemj.motivation.monitor import valence\n    import pemj.learning.cae\n")
    assert _imports(source) == ({"world.sim", "motivation.monitor", "learning.cae"}, {"torch"})


def test_no_two_modules_import_each_other_even_through_others():
    """The import graph between pemj's modules (lazy imports included) has no cycle: each module can be read, and
    tested, with what it depends on below it (camera and sim once imported each other; their shared geometry is
    pemj.world.view now)."""
    graph = {module: _imports(_source(module))[0] - {module} for module in MODULES}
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
