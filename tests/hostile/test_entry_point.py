"""The console script behaves as the in-process cases say (a few hostile cases as real subprocesses),
under mpirun, and on SIGTERM."""

import json
import signal
import subprocess
import sys
import time

from conftest import MPIRUN, ROOT, TKRWEAR, env_for_subprocess
from hostile.conftest import copy_run
from hostile.harness import Result, assert_refused


def _tk(*args, launcher=()):
    res = subprocess.run([*launcher, TKRWEAR, *map(str, args)], capture_output=True, text=True,
                         env=env_for_subprocess(), timeout=120)
    return Result(res.returncode, res.stdout, res.stderr)


def test_console_script_empty_config(tmp_path):
    (tmp_path / "e.toml").write_text("")
    assert_refused(_tk("mesh", tmp_path / "e.toml", "--run", tmp_path / "r"), ["e.toml", "empty config file"],
                   roots=[tmp_path])
    assert not (tmp_path / "r").exists()


def test_console_script_run_is_a_file_and_bad_option_value(tmp_path):
    (tmp_path / "f").write_text("x")
    assert_refused(_tk("simulate", "--run", tmp_path / "f"), ["--run", "is a file"])
    assert_refused(_tk("diagnose", "--run", tmp_path, "--measured", tmp_path / "f", "--n-boot", "-1"),
                   ["tkrwear diagnose", "--n-boot"])


def test_console_script_size_guard_is_quick(tmp_path):
    t0 = time.perf_counter()
    res = _tk("mesh", ROOT / "configs/benchmarks/hertz_block.toml", "--run", tmp_path / "r", "--set",
              "mesh.size_contact_mm=1e-3")
    wall = time.perf_counter() - t0
    assert_refused(res, ["hertz_block.toml", "mesh.max_tetrahedra", "--allow-large"], roots=[tmp_path])
    assert wall < 20.0, wall  # interpreter start and imports included; the estimate itself is < 0.1 s


def test_mpirun_predict_on_the_rigid_fast_path_is_refused_with_one_line(runs):
    """predict runs its FE gaits on the ranks; the rigid-body fast path is serial: one line, from rank 0."""
    assert_refused(_tk("predict", "--run", runs["knee"], launcher=(MPIRUN, "-n", "2")),
                   ["rigid-body fast path", "run `tkrwear predict` without mpirun"])


def test_sigterm_during_simulate_leaves_a_failed_summary(runs, tmp_path):
    run = copy_run(runs["knee_mesh"], tmp_path / "r")
    script = ("import sys, time\nimport tkrwear_cli.contact.knee_rigid as kr\n"
              "def slow(*a, **k):\n    print('solving', flush=True)\n    time.sleep(60)\n"
              "kr.simulate_knee_rigid = slow\n"
              f"sys.argv = ['tkrwear', 'simulate', '--run', {str(run)!r}]\n"
              "from tkrwear_cli.cli.app import main\nmain()\n")
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env_for_subprocess())
    try:
        for line in p.stdout:
            if line.strip() == "solving":
                break
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    res = Result(p.returncode, "", err)
    assert res.code == 130 and len(res.lines) == 1 and res.lines[0].startswith("error: interrupted (SIGTERM)"), err
    s = json.loads((run / "simulate/summary.json").read_text())
    assert s["status"] == "failed" and "interrupted" in s["error"] and not (run / "simulate/manifest.json").exists()
    assert not list(run.glob(".*.tmp"))
