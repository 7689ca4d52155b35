import sys, json, time
sys.path.insert(0, "/work/wt16/benchmarks")
import numpy as np
import knee_friction_law as K
from pathlib import Path
cache = Path("/work/wt16/runs/bench/knee_friction_law/b_reg.npz")
if not cache.exists():
    row, b = K.run("regularised")
    np.savez(cache, **{k: v for k, v in b.items() if k in ("pressure_mpa", "slip_mm", "shear_traction_mpa")})
    print(json.dumps(row), flush=True)
b_reg = dict(np.load(cache))
for arg in sys.argv[1:]:
    ktf, uz, opts = K.parse_case(arg)
    row, b = K.run("return_map", ktf, uz, opts)
    if b is not None:
        row.update(K.stuck_metrics(b, b_reg, ktf * row["k_n"]))
    print(arg, json.dumps(row), flush=True)
