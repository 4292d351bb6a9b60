"""Portable numerics: the same bits on every x86-64 CPU with AVX2 and FMA, not only on the one that made a run.

Each numeric library pemj uses picks its kernels by CPU when it loads, and kernels of different CPU
families sum the same products in different orders, so a run made on an AVX-512 Xeon left the
committed bits after one update on an AMD EPYC. :func:`pin` fixes each choice to one family that
every CPU with AVX2 and FMA runs (Intel since Haswell, AMD since Zen), before the libraries load:
``import pemj`` calls it first thing, so the console script, ``python -m pemj``, spawned grid
workers (which inherit the environment) and the Python API imported first are all pinned, and
Ray workers get the same variables through their runtime environment (:data:`PORTABLE_ENVIRONMENT`).

======================  =======================================  ==========================================
library                 picks by CPU (measured here)             pinned to
======================  =======================================  ==========================================
NumPy's and SciPy's     OpenBLAS kernel family at load time:     ``OPENBLAS_CORETYPE=Haswell`` and one
OpenBLAS (numba's       Haswell, SkylakeX, SandyBridge… each     thread (the thread count changes how a
``np.dot`` is SciPy's)  rounds a 16×320×320 sgemm differently    product is split: measured)
NumPy's own SIMD loops  dispatch up to X86_V4 (AVX-512): exp,    ``NPY_DISABLE_CPU_FEATURES``: nothing
                        log, tanh, sin of float32 differ by ISA  above X86_V3 (AVX2 + FMA)
torch's MKL             its code path by CPU vendor and ISA; on  ``MKL_CBWR=COMPATIBLE,STRICT``: the one
                        AMD every CNR branch but COMPATIBLE is   conditional-reproducibility branch MKL
                        ignored (reads back as ``AUTO``)         honours on Intel and AMD alike
torch's ATen kernels    ``default``/``avx2``/``avx512``          ``ATEN_CPU_CAPABILITY=avx2``
torch's oneDNN convs    the JIT kernel's ISA (and blocking)      ``ONEDNN_MAX_CPU_ISA=AVX2``; the frozen
                                                                 encoder also bypasses oneDNN (ATen's
                                                                 im2col + MKL COMPATIBLE) when pinned
numba (the compiled     LLVM's target CPU; no fast-math and no   ``NUMBA_CPU_NAME=haswell`` (generic,
epoch)                  FMA contraction, so measured identical   haswell and znver3 gave the same bits:
                        across targets                           the pin keeps its cache portable too)
======================  =======================================  ==========================================

The math library calls inside the compiled epoch (``expf``, ``tanhf``, ``sqrtf``) are glibc's, which
picks its FMA variants on every CPU with FMA: the same across the supported CPUs for one glibc.

``PEMJ_NUMERICS=native`` (before Python starts) leaves every library to its own choice: faster on some
CPUs, and bit-reproducible only on the same CPU kind. A CPU without AVX2 and FMA, or not x86-64, is
never pinned (the pinned kernels would not run there); its runs say so. :func:`record` reads back from
each library which kernels actually run, for run.json's ``numerics``; :func:`held` says whether the pin
took. This module imports nothing but the standard library at import time (it runs before NumPy loads).
"""

from __future__ import annotations

import os
import platform
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

MODE_VARIABLE = "PEMJ_NUMERICS"
"""The environment variable that chooses the numerics: ``portable`` (default) or ``native``."""
MODES = ("portable", "native")

OPENBLAS_FAMILY = "Haswell"
"""OpenBLAS's AVX2 + FMA kernel family (``openblas_get_corename`` reads it back); Zen CPUs map to it."""
NUMBA_CPU = "haswell"
"""LLVM's name for the AVX2 + FMA target that numba compiles the epoch for."""
TORCH_CAPABILITY = "AVX2"
"""What ``torch.backends.cpu.get_cpu_capability()`` reads back under ``ATEN_CPU_CAPABILITY=avx2``."""
MKL_BRANCH = "COMPATIBLE"
"""The MKL CNR branch that MKL's verbose output reads back (``CNR:COMPATIBLE,STRICT``)."""
NUMPY_ABOVE_AVX2 = ("X86_V4", "AVX512_ICL", "AVX512_SPR", "AVX512F", "AVX512CD", "AVX512_SKX", "AVX512_CLX",
                    "AVX512_CNL", "AVX512_KNL", "AVX512_KNM", "AVX512VL", "AVX512BW", "AVX512DQ")
"""NumPy's dispatch targets beyond AVX2 + FMA (NumPy 2.4 names them X86_V4, AVX512_ICL, AVX512_SPR;
older NumPy AVX512F, AVX512_SKX, …); disabling a target the CPU lacks is a no-op."""



def _numpy_targets_above_avx2() -> str:
    """The names of NumPy's dispatch targets beyond AVX2 + FMA in the installed NumPy, found without importing it
    (NumPy 2.4 groups them as X86_V4, AVX512_ICL, AVX512_SPR; older NumPy names each AVX-512 set). A name NumPy
    does not dispatch only draws an ImportWarning, hidden by default, so the older list may hold extra names."""
    import importlib.metadata as metadata

    try:
        major, minor = (int(part) for part in metadata.version("numpy").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return " ".join(NUMPY_ABOVE_AVX2)
    if (major, minor) >= (2, 4):
        return "X86_V4 AVX512_ICL AVX512_SPR"
    return "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR"


PORTABLE_ENVIRONMENT: dict[str, str] = {
    "OPENBLAS_CORETYPE": OPENBLAS_FAMILY,
    "OPENBLAS_NUM_THREADS": "1",
    "NPY_DISABLE_CPU_FEATURES": _numpy_targets_above_avx2(),
    "MKL_CBWR": f"{MKL_BRANCH},STRICT",
    "ATEN_CPU_CAPABILITY": TORCH_CAPABILITY.lower(),
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "NUMBA_CPU_NAME": NUMBA_CPU,
}
"""The variables :func:`pin` sets, each read by its library when it loads (module docstring)."""
PINNED_LIBRARIES = ("numpy", "scipy", "torch", "numba", "llvmlite")
"""The modules whose kernels the variables choose: loaded before :func:`pin`, they keep their own choice."""
REQUIRED_FLAGS = ("avx2", "fma")
"""CPU flags (``/proc/cpuinfo``) that the pinned kernels need."""
RECORDED_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw", "avx512vl",
                  "avx512_vnni", "amx_tile")
"""The ISA flags that run.json's ``numerics.cpu.isa`` lists (those that change which kernels run)."""


@dataclass
class PinState:
    """What :func:`pin` did: ``mode`` asked for, whether the variables were ``applied``, what they
    ``replaced`` (variable → the user's value), the libraries ``loaded_before`` the pin, and ``reason``
    why nothing was applied (native mode, or a CPU the pinned kernels cannot run on)."""

    mode: str
    applied: bool
    replaced: dict[str, str] = field(default_factory=dict)
    loaded_before: list[str] = field(default_factory=list)
    reason: str | None = None


_STATE: PinState | None = None


CPUINFO_FIELDS = {"vendor_id": "vendor", "model name": "model", "cpu family": "family", "model": "model_number",
                  "stepping": "stepping", "microcode": "microcode", "flags": "flags"}
"""The fields of ``/proc/cpuinfo`` recorded (its name → the record's): the marketing name alone cannot tell a
Zen 1 EPYC from a Zen 3, the family, model number and stepping can, and the microcode says which revision ran."""


def cpu_info() -> dict[str, Any]:
    """``{"machine", "vendor", "model", "family", "model_number", "stepping", "microcode", "isa"}`` of this CPU
    (``/proc/cpuinfo``'s first processor where it exists; "unknown" for a field it lacks); ``isa`` lists the
    :data:`RECORDED_FLAGS` present."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if not line.strip() and fields:
                break  # the end of the first processor's block
            key, _, value = line.partition(":")
            key = key.strip()
            if key in CPUINFO_FIELDS and key not in fields:
                fields[key] = value.strip()
    except OSError:
        pass
    flags = set(fields.get("flags", "").split())
    found = {name: fields.get(key, "unknown") for key, name in CPUINFO_FIELDS.items() if key != "flags"}
    if found["model"] == "unknown":
        found["model"] = platform.processor() or "unknown"
    return {"machine": platform.machine(), **found, "isa": [flag for flag in RECORDED_FLAGS if flag in flags],
            "_flags": flags}


def _unsupported_reason() -> str | None:
    """Why the pinned kernels cannot run on this CPU, or None when they can."""
    info = cpu_info()
    if info["machine"].lower() not in ("x86_64", "amd64"):
        return f"{info['machine']} is not x86-64; portable numerics cover x86-64 CPUs with AVX2 and FMA"
    missing = [flag for flag in REQUIRED_FLAGS if flag not in info["_flags"]]
    if missing:
        return f"this CPU lacks {' and '.join(missing)}; portable numerics need AVX2 and FMA"
    return None


def requested_mode() -> str:
    """The mode :data:`MODE_VARIABLE` asks for (``portable`` when unset or empty)."""
    mode = os.environ.get(MODE_VARIABLE, "").strip().lower() or "portable"
    return mode if mode in MODES else "portable"


def pin() -> PinState:
    """Set :data:`PORTABLE_ENVIRONMENT` before the numeric libraries load (once per process; later
    calls return the first state). Warns in one line when :data:`MODE_VARIABLE` is not a mode, and
    when a pinned library was imported before pemj (its kernels are then its own choice; the read-back
    in :func:`record` says which ran)."""
    global _STATE
    if _STATE is not None:
        return _STATE
    raw = os.environ.get(MODE_VARIABLE, "").strip().lower()
    if raw and raw not in MODES:
        warnings.warn(f"pemj: {MODE_VARIABLE}={raw!r} is not one of {', '.join(MODES)}; using portable",
                      stacklevel=2)
    mode = requested_mode()
    loaded = [name for name in PINNED_LIBRARIES if name in sys.modules]
    if mode == "native":
        _STATE = PinState(mode, False, loaded_before=loaded, reason=f"{MODE_VARIABLE}=native")
        return _STATE
    reason = _unsupported_reason()
    if reason is not None:
        _STATE = PinState(mode, False, loaded_before=loaded, reason=reason)
        return _STATE
    replaced = {name: os.environ[name] for name, value in PORTABLE_ENVIRONMENT.items()
                if os.environ.get(name, value) != value}
    preset = all(os.environ.get(name) == value for name, value in PORTABLE_ENVIRONMENT.items())
    os.environ.update(PORTABLE_ENVIRONMENT)
    _STATE = PinState(mode, True, replaced, loaded)
    if loaded and not preset:  # set before the process started (pemj numerics), they were pinned at load
        warnings.warn(f"pemj: {', '.join(loaded)} loaded before pemj, so their kernels could not be pinned "
                      "(import pemj first for results that reproduce on other CPUs, or start the program with the "
                      "environment 'pemj numerics' prints; run.json's numerics records what ran)", stacklevel=2)
    return _STATE


def state() -> PinState:
    """The pin's state (pinning now if nothing did yet)."""
    return pin()


def portable() -> bool:
    """True when the portable kernels were asked for and applied in this process."""
    return state().applied


def worker_environment() -> dict[str, str]:
    """The variables a worker process on another node must start with to run this process's numerics (Ray
    workers start before they import pemj): the portable ones where the pin applied, else native mode."""
    if state().applied:
        return {MODE_VARIABLE: "portable", **PORTABLE_ENVIRONMENT}
    return {MODE_VARIABLE: "native"}


def _openblas() -> list[dict[str, Any]]:
    """Every OpenBLAS loaded in this process (NumPy's, SciPy's): file, version, kernel family, threads."""
    import scipy.linalg  # noqa: F401  (loads SciPy's OpenBLAS, the one numba's np.dot calls)
    from threadpoolctl import threadpool_info

    return [{"library": Path(entry["filepath"]).name, "version": entry.get("version"),
             "family": entry.get("architecture"), "threads": entry.get("num_threads")}
            for entry in threadpool_info() if entry.get("internal_api") == "openblas"]


def _numpy_simd() -> list[str]:
    """NumPy's dispatch targets enabled in this process (its SIMD loops pick the highest that fits)."""
    import numpy

    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    except ImportError:  # NumPy < 2
        from numpy.core._multiarray_umath import __cpu_dispatch__, __cpu_features__
    del numpy
    return [target for target in __cpu_dispatch__ if __cpu_features__.get(target)]


def _numba_target() -> dict[str, Any]:
    """The CPU numba compiles for (its configuration as read from the environment, else the host's)."""
    import llvmlite.binding as llvm
    import numba

    return {"cpu": numba.config.CPU_NAME or llvm.get_host_cpu_name(),
            "from": "NUMBA_CPU_NAME" if numba.config.CPU_NAME else "host"}


def library_versions() -> dict[str, str]:
    """Versions of the libraries whose kernels or rounding can change a run's bits."""
    import importlib.metadata as metadata

    found = {"python": platform.python_version(), "glibc": "-".join(platform.libc_ver()) or "unknown"}
    for package in ("numpy", "scipy", "numba", "llvmlite", "torch", "mujoco", "minisom", "threadpoolctl"):
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found


def record(torch_kernels: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The numeric environment of this process, for run.json's ``numerics``: the mode and whether the pin
    held (:func:`held`), the CPU (model, vendor, ISA), the libraries' versions, the variables as set, and
    the kernels each library reports it runs. ``torch_kernels``: torch's read-back
    (:func:`pemj.learning.training.torch_kernels`), which this layer cannot take itself."""
    pinned = state()
    cpu = {key: value for key, value in cpu_info().items() if not key.startswith("_")}
    kernels: dict[str, Any] = {"openblas": _openblas(), "numpy_simd": _numpy_simd(), "numba": _numba_target()}
    if torch_kernels is not None:
        kernels["torch"] = dict(torch_kernels)
    result = {
        "mode": pinned.mode,
        "pinned": False,
        "cpu": cpu,
        "versions": library_versions(),
        "environment": {name: os.environ.get(name) for name in PORTABLE_ENVIRONMENT},
        "kernels": kernels,
        "loaded_before_pin": list(pinned.loaded_before),
        "replaced_by_pin": dict(pinned.replaced),
    }
    problems = mismatches(result) if pinned.applied else [pinned.reason or "not pinned"]
    result["pinned"] = not problems
    result["problems"] = problems
    return result


def mismatches(numerics: Mapping[str, Any]) -> list[str]:
    """What in a :func:`record` differs from the portable kernels (empty when the pin held)."""
    kernels = numerics.get("kernels", {})
    problems = []
    for blas in kernels.get("openblas", []):
        if blas.get("family") != OPENBLAS_FAMILY:
            problems.append(f"{blas['library']} runs {blas.get('family')} kernels, not {OPENBLAS_FAMILY}")
        if blas.get("threads") != 1:
            problems.append(f"{blas['library']} runs {blas.get('threads')} threads, not 1")
    above = [target for target in kernels.get("numpy_simd", []) if target in NUMPY_ABOVE_AVX2]
    if above:
        problems.append(f"NumPy dispatches to {', '.join(above)}")
    numba_cpu = (kernels.get("numba") or {}).get("cpu")
    if numba_cpu is not None and numba_cpu != NUMBA_CPU:
        problems.append(f"numba compiles for {numba_cpu}, not {NUMBA_CPU}")
    torch_kernels = kernels.get("torch")
    if torch_kernels is not None:
        if torch_kernels.get("capability") != TORCH_CAPABILITY:
            problems.append(f"torch's kernels run {torch_kernels.get('capability')}, not {TORCH_CAPABILITY}")
        if not str(torch_kernels.get("mkl_cnr", "")).startswith(MKL_BRANCH):
            problems.append(f"MKL's reproducibility branch is {torch_kernels.get('mkl_cnr')}, not {MKL_BRANCH}")
    return problems


def held(numerics: Mapping[str, Any] | None) -> bool:
    """True when a :func:`record` (run.json's ``numerics``) says the portable kernels ran."""
    return bool(numerics) and bool(numerics.get("pinned"))


def signature(numerics: Mapping[str, Any] | None) -> str:
    """A short name of the arithmetic a record describes: ``portable`` where the pin held, else
    ``native:<CPU model>`` (runs of equal signatures and versions give the same bits)."""
    if held(numerics):
        return "portable"
    cpu = (numerics or {}).get("cpu") or cpu_info()
    return f"native:{cpu.get('model', 'unknown')}"


def describe(numerics: Mapping[str, Any]) -> str:
    """One line for a person: whether the pin held, and if not, why."""
    if held(numerics):
        return (f"portable (OpenBLAS {OPENBLAS_FAMILY}, MKL {MKL_BRANCH}, torch {TORCH_CAPABILITY}, "
                f"numba {NUMBA_CPU}, NumPy SIMD up to X86_V3): the same bits on any x86-64 CPU with AVX2 and FMA")
    problems = "; ".join(numerics.get("problems") or ["not pinned"])
    return f"NOT portable ({problems}): the same bits only on this CPU kind ({numerics['cpu'].get('model')})"


def shell_exports() -> list[str]:
    """``export NAME=VALUE`` lines that give a program the portable numerics from its start, whatever it imports
    first (``eval "$(pemj numerics)"``); a comment line where this CPU cannot run them."""
    import shlex

    reason = _unsupported_reason()
    if reason is not None:
        return [f"# {reason}: no environment gives the portable numerics here"]
    return [f"export {name}={shlex.quote(value)}" for name, value in
            {MODE_VARIABLE: "portable", **PORTABLE_ENVIRONMENT}.items()]

