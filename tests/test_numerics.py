"""Portable numerics (pemj.common.numerics): the pin, its read-back, and a simulated other CPU.

One machine cannot be two CPUs, so the tests change what the libraries believe the CPU is, through the
variables each library reads when it loads (OpenBLAS's kernel family, ATen's capability, NumPy's SIMD
targets, oneDNN's ISA, numba's target, MKL's branch). Unpinned, the bits follow those beliefs, as they
follow the real CPU between machines; pinned, they must not.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pemj.common import numerics
ROOT = Path(__file__).resolve().parents[1]
PROBE = ROOT / "tests" / "numerics_probe.py"

AVX2_MACHINE = {"OPENBLAS_CORETYPE": "Haswell", "ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "AUTO"}
"""What the libraries pick on an AVX2 CPU left to itself (an Intel Haswell or an AMD Zen)."""
OTHER_MACHINE = {"OPENBLAS_CORETYPE": "SandyBridge", "ATEN_CPU_CAPABILITY": "default",
                 "NPY_DISABLE_CPU_FEATURES": "X86_V3", "ONEDNN_MAX_CPU_ISA": "AVX", "NUMBA_CPU_NAME": "sandybridge"}
"""Another kernel family for every library that lets its choice be changed (this CPU can run them all)."""
LIBRARY_OF = {"numpy openblas sgemm": "OpenBLAS", "scipy openblas sgemm": "OpenBLAS",
              "numpy simd exp/tanh/sin": "NumPy SIMD", "torch aten sigmoid/sum": "ATen",
              "compiled epoch (numba + openblas)": "OpenBLAS", "autograd epoch (mkl + aten)": "MKL and ATen",
              "encoder (convolutions)": "oneDNN", "goal som": "NumPy"}
"""Probe computations that each simulated change must move when unpinned, and the library behind each."""


def _environment(mode: str, simulated: dict[str, str]) -> dict[str, str]:
    env = {name: value for name, value in os.environ.items() if name not in numerics.PORTABLE_ENVIRONMENT}
    return {**env, numerics.MODE_VARIABLE: mode, **simulated}


def _python(code_or_path, mode: str, simulated: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, str(code_or_path)] if isinstance(code_or_path, Path) else [sys.executable, "-c",
                                                                                           code_or_path]
    return subprocess.run(command, capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env=_environment(mode, simulated or {}))


def _probe(mode: str, simulated: dict[str, str]) -> dict:
    done = _python(PROBE, mode, simulated)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def probes():
    """The probe's hashes on both simulated machines, unpinned and pinned."""
    return {(mode, name): _probe(mode, simulated) for mode in ("native", "portable")
            for name, simulated in (("avx2", AVX2_MACHINE), ("other", OTHER_MACHINE))}


def test_unpinned_the_bits_follow_the_simulated_cpu(probes):
    ours, theirs = probes[("native", "avx2")], probes[("native", "other")]
    assert not ours["pinned"] and ours["problems"] == ["PEMJ_NUMERICS=native"]
    moved = {name for name in LIBRARY_OF if ours["hashes"][name] != theirs["hashes"][name]}
    assert moved == set(LIBRARY_OF), f"unchanged by the simulated CPU: {set(LIBRARY_OF) - moved}"


def test_pinned_the_bits_are_the_same_on_both_simulated_cpus(probes):
    ours, theirs = probes[("portable", "avx2")], probes[("portable", "other")]
    assert ours["pinned"] and theirs["pinned"], (ours["problems"], theirs["problems"])
    assert ours["hashes"] == theirs["hashes"]
    assert ours["hashes"] != probes[("native", "other")]["hashes"]


def test_the_pin_replaces_the_variables_and_the_libraries_read_it_back():
    code = ("import json, pemj; from pemj.experiment.loop import numerics_record; print(json.dumps(numerics_record()))")
    done = _python(code, "portable", OTHER_MACHINE)
    assert done.returncode == 0, done.stderr[-2000:]
    record = json.loads(done.stdout.strip().splitlines()[-1])
    assert record["pinned"] and record["problems"] == []
    assert record["replaced_by_pin"]["OPENBLAS_CORETYPE"] == "SandyBridge"
    kernels = record["kernels"]
    assert {blas["family"] for blas in kernels["openblas"]} == {"Haswell"} and len(kernels["openblas"]) == 2
    assert {blas["threads"] for blas in kernels["openblas"]} == {1}
    assert kernels["numba"] == {"cpu": "haswell", "from": "NUMBA_CPU_NAME"}
    assert kernels["torch"]["capability"] == "AVX2" and kernels["torch"]["mkl_cnr"].startswith("COMPATIBLE")
    assert not set(kernels["numpy_simd"]) & set(numerics.NUMPY_ABOVE_AVX2)
    assert record["cpu"]["model"] and "avx2" in record["cpu"]["isa"]
    assert record["versions"]["numpy"] and record["versions"]["torch"]


def test_native_mode_leaves_each_library_its_own_choice():
    code = "import json, pemj; from pemj.experiment.loop import numerics_record; print(json.dumps(numerics_record()))"
    done = _python(code, "native", OTHER_MACHINE)
    record = json.loads(done.stdout.strip().splitlines()[-1])
    assert not record["pinned"] and record["mode"] == "native"
    assert {blas["family"] for blas in record["kernels"]["openblas"]} == {"Sandybridge"}
    assert record["kernels"]["torch"]["capability"] == "DEFAULT"


def test_a_library_loaded_before_pemj_is_named_in_one_line_and_recorded():
    code = ("import numpy, json, pemj; from pemj.experiment.loop import numerics_record; r = numerics_record(); "
            "print(json.dumps([r['loaded_before_pin'], r['pinned'], r['problems']]))")
    done = _python(code, "portable", {"OPENBLAS_CORETYPE": "SandyBridge"})
    loaded, pinned, problems = json.loads(done.stdout.strip().splitlines()[-1])
    assert loaded == ["numpy"] and not pinned
    assert any("Sandybridge kernels, not Haswell" in problem for problem in problems)
    warning = [line for line in done.stderr.splitlines() if "loaded before pemj" in line]
    assert len(warning) == 1 and "import pemj first" in warning[0]


def test_a_cpu_without_avx2_and_fma_or_not_x86_is_never_pinned(monkeypatch):
    monkeypatch.setattr(numerics, "cpu_info", lambda: {"machine": "x86_64", "_flags": {"sse4_2", "avx"}})
    assert "lacks avx2 and fma" in numerics._unsupported_reason()
    monkeypatch.setattr(numerics, "cpu_info", lambda: {"machine": "aarch64", "_flags": set()})
    assert "not x86-64" in numerics._unsupported_reason()


def test_this_test_process_is_pinned_and_its_record_says_so():
    from pemj.experiment.loop import numerics_record

    record = numerics_record()
    assert numerics.held(record) == (numerics.requested_mode() == "portable" and not record["loaded_before_pin"])
    assert numerics.signature(record) in ("portable", f"native:{record['cpu']['model']}")
    assert numerics.worker_environment()[numerics.MODE_VARIABLE] == ("portable" if numerics.portable() else "native")
