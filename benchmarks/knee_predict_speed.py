"""Knee predict speed: a short J2 wear prediction (both surfaces) with wall time, peak RSS and results.

The AMK dovetail, J2, ``mesh.level`` low by default, 50 frames per cycle: ``tkrwear simulate``
(the unworn insert, preconditioning cycles until the backside micromotion settles) then
``tkrwear predict`` to 1 Mc in 0.5 Mc geometry updates (the unworn interval comes from
simulate; the worn insert is warm-started from its gait state), for each solver configuration
of ``CONFIGS`` (the shipped default first), serial. Per configuration: the stages' wall times,
the gait runs' Newton iterations, peak RSS of the stage processes (``ru_maxrss`` of the
children), the 1-minute load average at the end and the headline results (AP micromotion,
cumulative backside micromotion, the interval volumes per surface). Writes
benchmarks/out/knee_predict_speed.{csv,md}; nothing is asserted.

Usage: ``python knee_predict_speed.py [--configs lu,frozen_lu_gmres] [low h2.5 ...]`` (``hX``:
``mesh.size_contact_mm = X``)
"""

from __future__ import annotations

import os
import resource
import shutil
import sys
import time

from _common import ROOT, RUNS, machine_note, option, summary, tkrwear, write_tables

#: solver configurations (``--set`` items for simulate and predict); the first is the shipped default
CONFIGS = {"lu": [], "frozen_lu_gmres": ['solver.linear="frozen_lu_gmres"']}
TOTAL_MC, UPDATE_MC = 1.0, 0.5


def _sets(items):
    return [a for s in items for a in ("--set", s)]


def main(levels, configs):
    rows = []
    for level in levels:
        for config in configs:
            run = RUNS / f"knee_predict_{level}_{config}"
            shutil.rmtree(run, ignore_errors=True)
            size = f"mesh.size_contact_mm={level[1:]}" if level.startswith("h") else f'mesh.level="{level}"'
            tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run, "--set", size,
                    "--set", "gait.n_frames=50")
            print(f"knee_predict_speed: {level} {config} (load {os.getloadavg()[0]:.2f})", flush=True)
            t0 = time.perf_counter()
            tkrwear("simulate", "--run", run, *_sets(CONFIGS[config]))
            t1 = time.perf_counter()
            tkrwear("predict", "--run", run, "--set", f"wear.total_mc={TOTAL_MC}", "--set", f"wear.update_mc={UPDATE_MC}",
                    *_sets(CONFIGS[config]))
            t2 = time.perf_counter()
            s, p = summary(run), summary(run, "predict")
            vols = {(x["surface"], x["interval_start_mc"]): x["predicted_mm3"] for x in p["intervals"]}
            row = {"config": config, "level": level, "dofs": s.get("dofs"), "ranks": 1,
                   "simulate_s": t1 - t0, "predict_s": t2 - t1, "simulate_cycles": s.get("cycles_run"),
                   "simulate_newton_it": sum(c["newton_iterations"] for c in s.get("cycle_summaries", [])),
                   "peak_rss_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
                   "ap_micromotion_medial_um": s["ap_micromotion_medial_um"],
                   "cumulative_backside_max_um": s["cumulative_backside_max_um"]}
            for (surface, a), v in sorted(vols.items()):
                row[f"{surface}_{a:g}mc_mm3"] = v
            row["load_1min"] = os.getloadavg()[0]
            rows.append(row)
    comments = [machine_note(),
                f"AMK dovetail, J2, 50 frames per cycle; simulate, then predict to {TOTAL_MC} Mc in {UPDATE_MC} Mc "
                "updates (energy_mo default law, creep per wear.creep), both surfaces; serial",
                "peak_rss_mib: largest resident set of the stage processes so far in this benchmark (ru_maxrss of "
                "the children: a running maximum over the rows)",
                "configs: lu = the shipped default; frozen_lu_gmres = solver.linear 'frozen_lu_gmres'"]
    write_tables("knee_predict_speed", "Knee predict speed", rows, comments)


if __name__ == "__main__":
    args = sys.argv[1:]
    configs = option(args, "--configs", ",".join(CONFIGS)).split(",")
    main(args or ["low"], configs)
