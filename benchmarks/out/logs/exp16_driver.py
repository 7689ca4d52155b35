import sys, json
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/
import numpy as np
import knee_friction_law as K
cache = Path(__file__).resolve().parents[3] / "runs/bench/knee_friction_law/b_reg.npz"
cache.parent.mkdir(parents=True, exist_ok=True)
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
