import sys, json
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # benchmarks/
import knee_micromotion as M
finish = sys.argv[1]
for spec in sys.argv[2:]:
    d = json.loads(spec)
    M.LAWS["x"] = d.get("only") if "only" in d else {**M.LAWS["exact_stick"], **d}
    r = M.run_case("j2", finish, 0.0, 0.0, size_mm=2.5, law="x")
    print(spec, json.dumps({k: v for k, v in r.items() if not k.startswith("series") and k != "percent"}), flush=True)
