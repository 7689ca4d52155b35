"""Run the hostile-input table (tests/hostile/cases.py) against a code tree and count its defects.

    PYTHONPATH=<tree> python scripts/hostile_baseline.py out.json

A case is a defect when it exits other than 2, prints a traceback or more than one stderr line, or
leaves ``*.tmp`` debris; the error line's wording is not judged (other trees word it differently). The
three size-guard cases are not run on a tree without the guard (gmsh would take many GB). On main
without issue 15's fixes (0e4c07b): 50 of 194 cases were defects.
"""
from pathlib import Path
import json
import shutil
import sys
import tempfile

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from conftest import small_block_toml
from hostile.harness import run_inprocess, debris
from hostile.conftest import DESIGN, KNEE_SETS
from hostile.cases import CASES, Ctx
import tkrwear_cli; print("code:", tkrwear_cli.__file__, flush=True)
base = Path(tempfile.mkdtemp(prefix="hb_"))
def ok(*a):
    r = run_inprocess(*a); assert r.code == 0, r.stderr + r.traceback
cfg = small_block_toml(base, material="rigid_halloran")
ok("mesh", cfg, "--run", base / "bench_mesh"); shutil.copytree(base / "bench_mesh", base / "bench"); ok("simulate", "--run", base / "bench")
ok("mesh", DESIGN, "--run", base / "knee_mesh", *KNEE_SETS); shutil.copytree(base / "knee_mesh", base / "knee")
ok("simulate", "--run", base / "knee"); ok("predict", "--run", base / "knee")
runs = {k: base / k for k in ("bench", "bench_mesh", "knee_mesh", "knee")}
SKIP = {"cfg_size_guard_block", "cfg_size_guard_knee", "set_size_guard"}  # would run gmsh to many GB
out = {}
for name, build, frags in CASES:
    if name in SKIP:
        out[name] = "defect: no size guard (not run: gmsh would take many GB)"; continue
    t = base / name; t.mkdir()
    try:
        args = build(Ctx(t, runs))
    except Exception as e:
        out[name] = f"setup failed {e!r}"; continue
    r = run_inprocess(*args)
    why = []
    if r.traceback or "Traceback" in r.stderr: why.append("traceback " + (r.traceback or r.stderr).strip().splitlines()[-1][:150])
    elif r.code != 2: why.append(f"exit {r.code}")
    elif len(r.lines) != 1 or not r.lines[0].startswith("error: "): why.append(f"{len(r.lines)} stderr lines: {r.stderr.strip()[:150]!r}")
    left = debris(t, *runs.values())
    if left: why.append(f"debris {left[:2]}")
    out[name] = ("defect: " + "; ".join(why)) if why else "ok: " + (r.lines[0][:120] if r.lines else "")
json.dump(out, open(sys.argv[1], "w"), indent=1)
bad = {k: v for k, v in out.items() if v.startswith("defect")}
print(len(CASES), "cases,", len(bad), "defects")
for k, v in bad.items(): print(k, "|", v)
shutil.rmtree(base, ignore_errors=True)
