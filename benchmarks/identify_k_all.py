"""identify-k on all six AMK implants with the J2 insert at mesh level low (issue goal: < 30 min on 2 cores).

Runs ``tkrwear mesh`` (AMK dovetail, level low, J2, 24 frames per ISO 14243-3 cycle),
``tkrwear simulate`` and ``tkrwear identify-k --implant all`` (the implants' chains in one
worker process per core) against data/knee_simulator_amk_interval_wear.csv (seed Tables 6-7),
and tabulates k_A and k_B per implant and interval with their mean and SD beside the thesis's
Tables 10-11, and the wall time of each stage.

Assumptions: AMK dimensions (docs/geometry.md), ISO 14243-3 beyond 14 % of the cycle
(docs/loading.md). Writes benchmarks/out/identify_k_all.{csv,md} and the two k plots. Usage:
``python identify_k_all.py [RUN_DIR]``: with RUN_DIR (a finished run of the same three
commands) it only tabulates that run.
"""

from __future__ import annotations

import csv
import shutil
import sys
import time
from pathlib import Path

from _common import OUT, ROOT, RUNS, machine_note, summary, tkrwear, write_tables

DATA = ROOT / "data" / "knee_simulator_amk_interval_wear.csv"
FRAMES = 24


def run(run_dir: Path) -> float:
    if run_dir.exists():
        shutil.rmtree(run_dir)
    t0 = time.perf_counter()
    tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run_dir, "--set", 'mesh.level="low"',
            "--set", 'material.name="j2"', "--set", f"gait.n_frames={FRAMES}", "--set", "wear.update_mc=0.5")
    tkrwear("simulate", "--run", run_dir)
    tkrwear("identify-k", "--run", run_dir, "--measured", DATA, "--implant", "all")
    return time.perf_counter() - t0


def main(run_dir: Path | None):
    total = None
    if run_dir is None:
        run_dir = RUNS / "identify_k_all"
        total = run(run_dir)
    sim, ik = summary(run_dir), summary(run_dir, "identify-k")
    with open(run_dir / "identify-k" / "k_table.csv") as f:
        k = list(csv.DictReader(f))
    rows = []
    for imp in ik["implants"]:
        for surface in ("articular", "backside"):
            sel = [r for r in k if r["implant"] == imp and r["surface"] == surface]
            row = {"implant": imp, "surface": surface}
            for r in sel:
                row[f"k_{float(r['interval_start_mc']):.1f}-{float(r['interval_end_mc']):.1f}_Mc"] = float(r["k_mm3_per_nm"])
            row["max_volume_error_pct"] = max(abs(float(r["predicted_mm3"]) / float(r["measured_mm3"]) - 1) * 100 for r in sel)
            if all(r.get("gait_cycles") for r in sel[1:]):
                row["gait_cycles"] = "+".join(str(r["gait_cycles"]) for r in sel[1:])
            rows.append(row)
    comments = [
        machine_note(),
        f"J2 insert, AMK dovetail, mesh level low, {FRAMES} frames per ISO 14243-3 cycle, polished CoCr tray",
        f"measured: {DATA.name} (seed Tables 6-7); k in mm^3/(N m)",
        f"k_A mean {ik['k_articular_mean']:.4g} +- {ik['k_articular_sd']:.3g} (thesis Table 10: "
        f"{ik['thesis_k_articular_mean']:.3g} +- {ik['thesis_k_articular_sd']:.2g})",
        f"k_B mean {ik['k_backside_mean']:.4g} +- {ik['k_backside_sd']:.3g} (thesis Table 11: "
        f"{ik['thesis_k_backside_mean']:.3g} +- {ik['thesis_k_backside_sd']:.2g}); k_B / k_A = "
        f"{ik['k_ratio_backside_to_articular']:.3g} (errata item 9, docs/wear.md)",
        f"wall time: simulate {sim['wall_s']:.0f} s, identify-k {ik['wall_s']:.0f} s with {ik['jobs']} worker processes"
        + (f", all three commands {total:.0f} s" if total else ""),
        "gait_cycles (when the run recorded them): cycles each worn interval's gait ran; the first, unworn "
        "interval is simulate's own cycle",
        "assumptions: AMK dimensions (docs/geometry.md), ISO 14243-3 beyond 14 % (docs/loading.md)",
    ]
    for surface in ("articular", "backside"):
        shutil.copyfile(run_dir / "identify-k" / f"k_{surface}.png", OUT / f"identify_k_all_k_{surface}.png")
    comments.append("plots: identify_k_all_k_articular.png, identify_k_all_k_backside.png (k per interval and implant)")
    write_tables("identify_k_all", "identify-k, all six AMK implants, J2 at mesh level low", rows, comments)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else None)
