"""benchmarks/out/knee_friction_law_variants.md from the session logs of this folder (issue 16, session 3)."""
import json
from pathlib import Path

HERE = Path(__file__).parent
CODE = {"exp16_a.log": "df4bdf7 (secant warm start present; all-point stop test)",
        "exp16_b.log": "df4bdf7 (secant warm start present; all-point stop test)",
        "exp16_c.log": "864b249 (in_newton; all-point stop test, all surfaces)",
        "exp16_d.log": "2b564de (stuck-point stop test)"}
rows = []
for name, code in CODE.items():
    p = HERE / name
    if not p.exists():
        continue
    for line in p.read_text().splitlines():
        if not line.strip():
            continue
        spec, _, js = line.partition(" {") if not line.startswith("{") else ("regularised", "", line[1:])
        r = json.loads("{" + js)
        rows.append({"case": spec, "code": code, "newton_per_frame": r.get("newton_per_frame"),
                     "uzawa_updates_per_frame": r.get("uzawa_updates_per_frame", ""),
                     "stuck_creep_mean_um": r.get("stuck_creep_mean_um", ""), "stuck_creep_max_um": r.get("stuck_creep_max_um", ""),
                     "sliding_slip_mean_um": r.get("sliding_slip_mean_um", ""), "ap_medial_um": r["ap_range_medial_um"],
                     "ap_lateral_um": r["ap_range_lateral_um"], "ml_um": r["ml_range_um"], "ie_deg": r["ie_range_deg"],
                     "cycle_wall_s": r["cycle_wall_s"]})
mm = []
for name in ("mm1.log", "mm2.log", "mm3.log", "mm4.log"):
    p = HERE / name
    if not p.exists():
        continue
    for line in p.read_text().splitlines():
        spec, _, js = line.partition(" {\"source\"")
        r = json.loads("{\"source\"" + js)
        mm.append({"case": spec, "newton_iterations": r["newton_iterations"], "cycles": r["cycles"],
                   "ap_medial_um": r["ap_max_medial_um"], "ap_lateral_um": r["ap_max_lateral_um"],
                   "ml_um": r["ml_range_um"], "ie_deg": r["ie_range_deg"], "wall_s": r["wall_s"]})


def fmt(v):
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def table(rs):
    keys = list(rs[0])
    return "\n".join(["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
                     + ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rs])


out = ["# Friction-law variants on the coarse knee (issue 16, session 3)", "",
       "- Ti tray, first ISO cycle (24 frames), as benchmarks/knee_friction_law.py; case = "
       "kt_factor:uzawa:relaxation:(secant):tol_mm:update:surfaces; driver exp16_driver.py (knee_friction_law.run "
       "and stuck_metrics, the regularised fields cached); code = the commit whose code ran",
       "- 2 cores shared with another engineer's runs: wall times are noisy (load 3-4), compare Newton iterations", "",
       table(rows), "",
       "- CoCr tray, J2, pin 0, 2 cycles (knee_micromotion.run_case, driver mm_driver.py): the exact-stick variants "
       "on top of contact settings {return_map, k_t 0.1 k_n, 10 updates, tol 1e-4 mm, in_newton}; "
       "{\"only\": ...}: exactly those settings; mm1 = code 2b564de minus uzawa_surfaces (stuck-point stop test)", "",
       table(mm), ""]
(HERE.parent / "knee_friction_law_variants.md").write_text("\n".join(out))
print("\n".join(out))
