"""Run directories the hostile cases read, built once per session in-process on the cheapest paths:
a benchmark block (mesh, rigid-body simulate), a knee mesh-only run and a knee run through predict on
the rigid-body fast path (12 frames, one 0.5 Mc update)."""

import shutil
from pathlib import Path

import pytest

from conftest import ROOT, small_block_toml
from hostile.harness import run_inprocess

DESIGN = ROOT / "configs/designs/amk_dovetail.toml"
MEASURED = ROOT / "data/knee_simulator_amk_interval_wear.csv"
KNEE_SETS = ("--set", "mesh.size_contact_mm=2.5", "--set", 'material.name="rigid_j2rb"', "--set", "gait.n_frames=8",
             "--set", "wear.update_mc=0.5", "--set", "wear.total_mc=0.5")


@pytest.fixture(autouse=True)
def _cleanup():
    """Replaces tests/conftest.py's per-test gc + PETSc cleanup (0.3 s a test): these cases build no PETSc
    objects."""
    yield


def _ok(*args):
    res = run_inprocess(*args)
    assert res.code == 0 and not res.traceback, res.stderr + res.traceback
    return res


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    """{'bench': benchmark run through simulate, 'bench_mesh': mesh only, 'knee_mesh': knee mesh only,
    'knee': knee run through predict}."""
    base = tmp_path_factory.mktemp("hostile_runs")
    cfg = small_block_toml(base, material="rigid_halloran")
    bench_mesh = base / "bench_mesh"
    _ok("mesh", cfg, "--run", bench_mesh)
    bench = base / "bench"
    shutil.copytree(bench_mesh, bench)
    _ok("simulate", "--run", bench)
    knee_mesh = base / "knee_mesh"
    _ok("mesh", DESIGN, "--run", knee_mesh, *KNEE_SETS)
    knee = base / "knee"
    shutil.copytree(knee_mesh, knee)
    _ok("simulate", "--run", knee)
    _ok("predict", "--run", knee)
    return {"bench": bench, "bench_mesh": bench_mesh, "knee_mesh": knee_mesh, "knee": knee}


def copy_run(src: Path, dst: Path) -> Path:
    """A private copy of a shared run directory (for the cases that change it)."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".lock.*"))
    return dst
