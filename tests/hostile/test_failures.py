"""Failures leave evidence, never debris (issue 15): a stage that fails (solver, disk full, permission,
Ctrl-C) leaves its previous complete folder or ``DIR/<stage>/summary.json`` with ``status = "failed"``
and no manifest, and no ``*.tmp``; the one error line names only paths that exist. Serial stages
refuse an MPI launcher. Failures are injected in-process (the tests run as root, where a real
read-only folder would not refuse a write)."""

import errno
import json
import os
from pathlib import Path

import pytest

from conftest import small_block_toml
from hostile.conftest import copy_run
from hostile.harness import assert_refused, debris, run_inprocess
from tkrwear_cli.errors import ConvergenceError


def _failed_summary(run: Path, stage: str) -> dict:
    s = json.loads((run / stage / "summary.json").read_text())
    assert s["status"] == "failed" and s["error"], s
    assert not (run / stage / "manifest.json").exists()
    return s


def _rigid_fails(monkeypatch, exc):
    import tkrwear_cli.contact.knee_rigid as kr

    def fail(*_a, **_k):
        raise exc
    monkeypatch.setattr(kr, "simulate_knee_rigid", fail)


def test_a_rigid_fast_path_convergence_failure_is_one_line_with_a_failed_summary(runs, tmp_path, monkeypatch):
    """Was: AttributeError 'NoneType' object has no attribute 'dir' (the message named simulate.partial)."""
    run = copy_run(runs["knee_mesh"], tmp_path / "r")
    _rigid_fails(monkeypatch, ConvergenceError("knee rigid: equilibrium not reached at frame 3"))
    line = assert_refused(run_inprocess("simulate", "--run", run), ["equilibrium not reached"], roots=[run])
    assert "simulate.partial" not in line and not (run / "simulate.partial").exists()
    assert "equilibrium" in _failed_summary(run, "simulate")["error"]


def test_a_failed_rerun_keeps_the_previous_complete_result(runs, tmp_path, monkeypatch):
    run = copy_run(runs["knee"], tmp_path / "r")
    before = (run / "simulate/manifest.json").read_bytes()
    _rigid_fails(monkeypatch, ConvergenceError("knee rigid: cannot bracket the femur's vertical offset"))
    assert_refused(run_inprocess("simulate", "--run", run), ["cannot bracket"], roots=[run])
    assert (run / "simulate/manifest.json").read_bytes() == before
    assert json.loads((run / "simulate/summary.json").read_text())["status"] == "complete"


def test_ctrl_c_leaves_a_failed_summary_and_one_line(runs, tmp_path, monkeypatch):
    run = copy_run(runs["knee_mesh"], tmp_path / "r")
    _rigid_fails(monkeypatch, KeyboardInterrupt())
    res = run_inprocess("simulate", "--run", run)
    assert res.code == 130 and not res.traceback and len(res.lines) == 1, res.stderr + res.traceback
    assert res.lines[0].startswith("error: interrupted (Ctrl-C)")
    assert "interrupted" in _failed_summary(run, "simulate")["error"]
    assert not debris(run)


def test_disk_full_at_the_manifest_leaves_a_failed_summary(tmp_path, monkeypatch):
    import tkrwear_cli.stages.mesh as mesh_stage

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "run/.mesh.tmp/manifest.json"))
    monkeypatch.setattr(mesh_stage, "write_manifest", full)
    run = tmp_path / "run"
    line = assert_refused(run_inprocess("mesh", small_block_toml(tmp_path), "--run", run), ["No space left"],
                          roots=[tmp_path])
    assert ".mesh.tmp" not in line or not (run / ".mesh.tmp").exists()
    assert "No space left" in _failed_summary(run, "mesh")["error"]


def test_disk_full_everywhere_leaves_nothing_half_written(tmp_path, monkeypatch):
    import tkrwear_cli.io.atomic as atomic

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(atomic.tempfile, "mkstemp", full)
    run = tmp_path / "run"
    assert_refused(run_inprocess("mesh", small_block_toml(tmp_path), "--run", run), ["No space left"], roots=[tmp_path])
    assert not (run / "mesh").exists()  # not even the failed summary fits: nothing rather than half


def test_a_read_only_run_directory_is_one_line(runs, tmp_path, monkeypatch):
    run = copy_run(runs["bench_mesh"], tmp_path / "r")
    real_open, real_access = os.open, os.access

    def ro_open(path, flags, *a, **k):
        if str(path).startswith(str(run)) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))
        return real_open(path, flags, *a, **k)
    monkeypatch.setattr(os, "open", ro_open)
    monkeypatch.setattr(os, "access", lambda p, m, *a, **k: False if str(p) == str(run) and m & os.W_OK
                        else real_access(p, m, *a, **k))
    assert_refused(run_inprocess("simulate", "--run", run), ["--run", "cannot write there", "Permission denied"],
                   roots=[run])
    assert not (run / "simulate").exists()


@pytest.mark.parametrize("stage", ["mesh", "diagnose", "calibrate", "synth"])
def test_serial_stages_refuse_an_mpi_launcher(stage, runs, tmp_path, monkeypatch):
    monkeypatch.setenv("PMI_SIZE", "2")
    extra = {"diagnose": ["--measured", "m.csv"], "synth": ["--out", "s.csv"],
             "calibrate": ["--measured", "m.csv"]}.get(stage, [])
    args = ["mesh", small_block_toml(tmp_path), "--run", tmp_path / "r"] if stage == "mesh" else \
        [stage, "--run", runs["knee"], *extra]
    assert_refused(run_inprocess(*args), [f"tkrwear {stage} is serial", "without mpirun"], roots=[tmp_path])
