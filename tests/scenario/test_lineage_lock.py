"""Run lineage (a re-run stage makes its dependants refuse), one writer per run directory, and
hashed external inputs (issue 15)."""

import json
import subprocess
import sys

import pytest

from conftest import ROOT, env_for_subprocess, fast_knee_run, tkrwear_cli_run

tk = tkrwear_cli_run
DATA = ROOT / "data" / "knee_simulator_amk_interval_wear.csv"
DESIGN = ROOT / "configs/designs/amk_dovetail.toml"


def _refused(res, needle):
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], res.stderr


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return fast_knee_run(tmp_path_factory.mktemp("lineage") / "run", n_frames=12)


def test_one_writer_per_run_directory(run):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from tkrwear_cli.stages.common import run_lock\n"
         f"with run_lock({str(run)!r}, 'predict'):\n    print('held', flush=True); time.sleep(120)"],
        stdout=subprocess.PIPE, text=True, env=env_for_subprocess())
    try:
        assert holder.stdout.readline().strip() == "held"
        _refused(tk("predict", "--run", run, ok=False), f"in use by pid {holder.pid} (tkrwear predict)")
        # a stage that predict reads cannot be re-run under it; a stage that reads the same upstream can run
        _refused(tk("simulate", "--run", run, ok=False), f"in use by pid {holder.pid} (tkrwear predict)")
        tk("calibrate", "--run", run, "--measured", DATA)
    finally:
        holder.kill()
        holder.wait()


def test_a_rerun_upstream_stage_makes_its_dependants_refuse(run, tmp_path):
    """(also: the dead holder's lock of the test before is gone with it)"""
    tk("predict", "--run", run, "--set", "wear.total_mc=0.5")
    man = json.loads((run / "predict/manifest.json").read_text())
    assert set(man["upstream"]) == {"mesh", "simulate"}
    # simulate re-run with other settings: predict's result is stale for diagnose and synth
    tk("simulate", "--run", run, "--set", 'material.name="rigid_hybrid"')
    _refused(tk("diagnose", "--run", run, "--measured", DATA, ok=False), "rerun `tkrwear predict`")
    _refused(tk("synth", "--run", run, "--out", tmp_path / "s.csv", ok=False), "rerun `tkrwear predict`")
    tk("predict", "--run", run, "--set", "wear.total_mc=0.5")
    # mesh re-run at another size: simulate's fields belong to the old mesh
    tk("mesh", DESIGN, "--run", run, "--set", "mesh.size_contact_mm=2.0", "--set", 'material.name="rigid_j2rb"',
       "--set", "gait.n_frames=12")
    _refused(tk("predict", "--run", run, "--set", "wear.total_mc=0.5", ok=False), "rerun `tkrwear simulate`")


def test_a_waveform_csv_edited_after_mesh_is_refused(tmp_path):
    """The mesh stage hashed the CSV; simulate refuses before it solves anything."""
    from tkrwear_cli.loading.gait import iso14243_3, write_waveform_csv

    csv = tmp_path / "gait.csv"
    write_waveform_csv(iso14243_3(50), csv)
    run = tmp_path / "run"
    tk("mesh", DESIGN, "--run", run, "--set", 'mesh.level="low"', "--set", 'material.name="rigid_j2rb"',
       "--set", "gait.n_frames=12", "--set", f'gait.csv_path="{csv}"')
    man = json.loads((run / "mesh/manifest.json").read_text())
    assert [r["key"] for r in man["external_files"]] == ["gait.csv_path"]
    csv.write_text(csv.read_text() + "\n")
    _refused(tk("simulate", "--run", run, ok=False), "gait.csv_path changed")
