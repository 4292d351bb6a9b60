"""`pemj verify RUN_DIR`, typed through the CLI: identical on a finished run, the first differing row on a
perturbed one; and a tiny run's metrics under two simulated CPUs, unpinned and pinned (tests/test_numerics.py
says how a CPU is simulated)."""

import csv
import gzip
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pemj.common import numerics
ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
ITERATIONS = 12
AVX2_MACHINE = {"OPENBLAS_CORETYPE": "Haswell", "ATEN_CPU_CAPABILITY": "avx2"}
OTHER_MACHINE = {"OPENBLAS_CORETYPE": "SandyBridge", "ATEN_CPU_CAPABILITY": "default",
                 "NPY_DISABLE_CPU_FEATURES": "X86_V3", "ONEDNN_MAX_CPU_ISA": "AVX"}


def _pemj(*args, cwd, mode="portable", simulated=None):
    env = {name: value for name, value in os.environ.items() if name not in numerics.PORTABLE_ENVIRONMENT}
    env.update({numerics.MODE_VARIABLE: mode, **(simulated or {})})
    return subprocess.run([sys.executable, "-m", "pemj", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.fixture(scope="module")
def finished_run(tiny_cache, tmp_path_factory):
    folder = tmp_path_factory.mktemp("verify") / "run"
    done = _pemj("run", "--config", TINY, "--iterations", str(ITERATIONS), "--out", str(folder), "--no-plots",
                 cwd=folder.parent)
    assert done.returncode == 0, done.stderr[-2000:]
    return folder


@pytest.mark.gl
def test_verify_says_identical_for_a_finished_run_and_leaves_nothing_behind(finished_run, tmp_path):
    before = sorted(path.name for path in finished_run.iterdir())
    done = _pemj("verify", str(finished_run), "--iterations", "8", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "identical: 8 rows and 2 competence rows", \
        "the competence rows within the first 8 iterations: iteration 0 on both schedules"
    assert sorted(path.name for path in finished_run.iterdir()) == before
    assert not list(tmp_path.iterdir())
    done = _pemj("verify", str(finished_run), "--iterations", "500", cwd=tmp_path)
    assert done.stdout.strip().startswith(f"identical: {ITERATIONS} rows and "), "at most the rows the run holds"


@pytest.mark.gl
def test_verify_names_the_first_differing_row_of_a_perturbed_run(finished_run, tmp_path):
    perturbed = tmp_path / "perturbed"
    shutil.copytree(finished_run, perturbed)
    with open(perturbed / "metrics.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    column = rows[0].index("forward_mse")
    original = rows[1 + 5][column]
    rows[1 + 5][column] = repr(float(original) * (1 + 1e-6))
    rows[1 + 9][column] = repr(float(rows[1 + 9][column]) * (1 + 1e-3))
    with gzip.open(perturbed / "metrics.csv.gz", "wt", newline="") as handle:  # a compressed run reads the same
        csv.writer(handle, lineterminator="\n").writerows(rows)
    (perturbed / "metrics.csv").unlink()
    info = json.loads((perturbed / "run.json").read_text())
    assert info["scene_hash"] == info["dataset_scene_hash"]
    (perturbed / "run.json").write_text(json.dumps({**info, "scene_hash": "0123456789abcdef"}))  # an edited MJCF
    done = _pemj("verify", str(perturbed), "--iterations", "10", cwd=tmp_path)
    assert done.returncode == 1, done.stderr[-2000:]
    first, *table = done.stdout.strip().splitlines()
    assert first.startswith(f"differs: row 5 (iteration 5), column forward_mse: the run has "
                            f"{rows[1 + 5][column]}, the rerun {original}")
    largest = float(first.rsplit(":", 1)[1])
    assert largest == pytest.approx(1e-3, rel=1e-2)
    assert any(line.split()[:1] == ["numerics"] for line in table) and any("torch capability" in line for line in table)
    scene = [line for line in table if "scene files (hash)" in line]
    assert len(scene) == 1 and "0123456789abcdef" in scene[0] and scene[0].endswith("<- differs")


@pytest.mark.gl
def test_verify_refuses_a_folder_without_a_run_in_one_line(tmp_path):
    done = _pemj("verify", str(tmp_path), cwd=tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "is not a pemj run folder" in done.stderr


def _metrics_md5(folder: Path) -> str:
    return hashlib.md5((folder / "metrics.csv").read_bytes()).hexdigest()


@pytest.mark.gl
@pytest.mark.slow
def test_a_tiny_run_differs_across_simulated_cpus_unpinned_and_not_pinned(tiny_cache, tmp_path):
    digests = {}
    for mode in ("native", "portable"):
        for name, simulated in (("avx2", AVX2_MACHINE), ("other", OTHER_MACHINE)):
            folder = tmp_path / f"{mode}-{name}"
            done = _pemj("run", "--config", TINY, "--iterations", str(ITERATIONS), "--out", str(folder),
                         "--no-plots", cwd=tmp_path, mode=mode, simulated=simulated)
            assert done.returncode == 0, done.stderr[-2000:]
            digests[mode, name] = _metrics_md5(folder)
    assert digests["native", "avx2"] != digests["native", "other"]
    assert digests["portable", "avx2"] == digests["portable", "other"]


@pytest.mark.gl
def test_verify_reads_the_scans_test_set_file_where_the_scan_is_not_cached(tiny_cache, tmp_path, monkeypatch):
    """Issue 38, item 20: a gantry-world run is verified from its scan's test-set file (the test frames; the CAE,
    reference levels and fixed goals as the run recorded them) on a machine whose cache holds no scan, and the
    metrics are identical. Fixed goals, so that the recorded iteration-0 goals stand in for the pretraining."""
    folder = tmp_path / "fixed"
    done = _pemj("run", "--config", TINY, "--set", "goals.fixed=true", "--iterations", "8", "--out", str(folder),
                 "--no-plots", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    fresh = tmp_path / "fresh-cache"
    (fresh / "cae").mkdir(parents=True)
    for path in Path(tiny_cache).glob("testset-*.npz"):
        shutil.copy(path, fresh / path.name)
    for path in (Path(tiny_cache) / "cae").glob("*.pt"):
        shutil.copy(path, fresh / "cae" / path.name)
    assert list(fresh.glob("testset-*.npz")) and not list(fresh.glob("dataset-*.npz"))
    monkeypatch.setenv("PEMJ_CACHE", str(fresh))
    done = _pemj("verify", str(folder), cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().startswith("identical: 8 rows"), done.stdout
    assert "the rerun read its test-set file testset-" in done.stderr
    assert not list(fresh.glob("dataset-*.npz")), "no scan was made"
