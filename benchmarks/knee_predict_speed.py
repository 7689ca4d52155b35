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

Usage: ``python knee_predict_speed.py [--configs lu,frozen_lu_gmres] [--ranks N] [--total-mc X] [low h2.5 ...]``
(``hX``: ``mesh.size_contact_mm = X``). ``--ranks N`` runs simulate and predict under ``mpirun -n N`` (predict's
unworn interval and warm starts then come from the N-rank simulate); ``--total-mc X`` predicts to X Mc instead of
1 Mc. Either writes ``knee_predict_speed_<levels>_<N>ranks_<X>mc.{csv,md}`` instead of the default table.

Before / after a code change (``--compare RUN --before CODE``): from the meshed run directory RUN (copied, its
config kept: issue 13 used h 2.5 mm, J2, 24 frames, 0.5 Mc updates to 1.5 Mc), ``simulate`` and ``predict`` are run
once with the source tree CODE (the whole tree, data included: ``git archive <commit> | tar -x -C CODE``) and once with this one, each on
``PYTHONPATH``. Per stage, update and cycle: the Newton iterations of every frame (from the stages' progress
lines), factorisations and residual evaluations (simulate's ``cycle_summaries``, predict's ``gait_runs`` where that
code records them), and the interval volumes per surface with their change. Writes
benchmarks/out/knee_predict_iterations.{csv,md}.
"""

from __future__ import annotations

import os
import re
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

from _common import BIN, ROOT, RUNS, machine_note, option, summary, tkrwear, write_tables

#: solver configurations (``--set`` items for simulate and predict); the first is the shipped default
CONFIGS = {"lu": [], "frozen_lu_gmres": ['solver.linear="frozen_lu_gmres"']}
TOTAL_MC, UPDATE_MC = 1.0, 0.5


def _sets(items):
    return [a for s in items for a in ("--set", s)]


def main(levels, configs, ranks: int = 1, total_mc: float = TOTAL_MC):
    rows = []
    for level in levels:
        for config in configs:
            run = RUNS / f"knee_predict_{level}_{config}_{ranks}r"
            shutil.rmtree(run, ignore_errors=True)
            size = f"mesh.size_contact_mm={level[1:]}" if level.startswith("h") else f'mesh.level="{level}"'
            tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run, "--set", size,
                    "--set", "gait.n_frames=50")
            print(f"knee_predict_speed: {level} {config} (load {os.getloadavg()[0]:.2f})", flush=True)
            t0 = time.perf_counter()
            tkrwear("simulate", "--run", run, *_sets(CONFIGS[config]), mpi=ranks)
            t1 = time.perf_counter()
            rss_sim = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
            tkrwear("predict", "--run", run, "--set", f"wear.total_mc={total_mc}", "--set", f"wear.update_mc={UPDATE_MC}",
                    *_sets(CONFIGS[config]), mpi=ranks)
            t2 = time.perf_counter()
            s, p = summary(run), summary(run, "predict")
            vols = {(x["surface"], x["interval_start_mc"]): x["predicted_mm3"] for x in p["intervals"]}
            row = {"config": config, "level": level, "dofs": s.get("dofs"), "ranks": ranks, "total_mc": total_mc,
                   "simulate_s": t1 - t0, "predict_s": t2 - t1, "simulate_cycles": s.get("cycles_run"),
                   "simulate_newton_it": sum(c["newton_iterations"] for c in s.get("cycle_summaries", [])),
                   "predict_gait_runs": len(p.get("gait_runs", [])),
                   "predict_newton_it": sum(c["newton_iterations"] for g in p.get("gait_runs", []) for c in g["cycles"]),
                   "peak_rss_simulate_mib": rss_sim,
                   "peak_rss_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
                   "ap_micromotion_medial_um": s["ap_micromotion_medial_um"],
                   "cumulative_backside_max_um": s["cumulative_backside_max_um"]}
            for (surface, a), v in sorted(vols.items()):
                row[f"{surface}_{a:g}mc_mm3"] = v
            row["load_1min"] = os.getloadavg()[0]
            rows.append(row)
    comments = [machine_note(),
                f"AMK dovetail, J2, 50 frames per cycle; simulate, then predict to {total_mc} Mc in {UPDATE_MC} Mc "
                "updates (energy_mo default law, creep per wear.creep), both surfaces; "
                + ("serial" if ranks == 1 else f"both stages under mpirun -n {ranks}"),
                "peak_rss_simulate_mib / peak_rss_mib: largest resident set of one stage process (one rank under mpirun) "
                "until the end of simulate / of predict (ru_maxrss of the children: a running maximum over the rows)",
                "configs: lu = the shipped default; frozen_lu_gmres = solver.linear 'frozen_lu_gmres'"]
    name = "knee_predict_speed" if (ranks, total_mc) == (1, TOTAL_MC) else \
        f"knee_predict_speed_{'_'.join(levels)}_{ranks}ranks_{total_mc:g}mc"
    write_tables(name, "Knee predict speed", rows, comments)


#: a stage's per-frame progress line (``io/progress.GaitProgress``): stage, update, cycle, frame, Newton iterations
LINE = re.compile(r"(simulate|predict)(?: update +(\d+)/\d+)? cycle +(\d+) frame +(\d+)/\d+ .* Newton +(\d+)")


def _stage(code: Path, *args) -> tuple[list, float]:
    """Run ``tkrwear *args`` with ``code`` first on PYTHONPATH; (its per-frame progress lines parsed, wall s)."""
    env = dict(os.environ, PYTHONPATH=str(code), OMP_NUM_THREADS="1", PATH=f"{BIN}:{os.environ.get('PATH', '')}")
    t0 = time.perf_counter()
    out = subprocess.run([str(BIN / "tkrwear"), *map(str, args)], env=env, check=True, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT).stdout
    hits = [m.groups() for m in map(LINE.search, out.splitlines()) if m]
    return [(st, int(u or 0), int(c), int(f), int(n)) for st, u, c, f, n in hits], time.perf_counter() - t0


def _cycle_rows(label: str, lines: list, counts: dict) -> list[dict]:
    """One row per (stage, update, cycle): iterations per frame, their sum and mean, the solver's counts."""
    rows = []
    for key in sorted({(st, u, c) for st, u, c, _, _ in lines}, key=lambda k: (k[0] != "simulate", k[1], k[2])):
        its = [n for st, u, c, _, n in lines if (st, u, c) == key]
        cnt = counts.get(key, {})
        rows.append({"code": label, "stage": key[0], "update": key[1], "cycle": key[2], "frames": len(its),
                     "newton_it": sum(its), "it_per_frame": sum(its) / len(its),
                     "factorisations": cnt.get("factorisations", ""), "residuals": cnt.get("residuals", ""),
                     "iterations_per_frame": " ".join(map(str, its))})
    pred = [r for r in rows if r["stage"] == "predict"]
    if pred:
        n_it, n_fr = sum(r["newton_it"] for r in pred), sum(r["frames"] for r in pred)
        rows.append({"code": label, "stage": "predict (all)", "update": "", "cycle": "", "frames": n_fr,
                     "newton_it": n_it, "it_per_frame": n_it / n_fr,
                     "factorisations": sum(r["factorisations"] or 0 for r in pred) or "",
                     "residuals": sum(r["residuals"] or 0 for r in pred) or "", "iterations_per_frame": ""})
    return rows


def compare(src: Path, before: Path) -> None:
    """Simulate + predict on a copy of ``src`` with the ``before`` source tree and with this one (module docstring)."""
    rows, vols = [], {}
    for label, code in (("before", before), ("after", ROOT)):
        run = RUNS / f"knee_predict_compare_{label}"
        shutil.rmtree(run, ignore_errors=True)
        run.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(src / "mesh", run / "mesh")
        print(f"knee_predict_speed --compare: {label} ({code}; load {os.getloadavg()[0]:.2f})", flush=True)
        sim, t_sim = _stage(code, "simulate", "--run", run)
        pred, t_pred = _stage(code, "predict", "--run", run)
        s, p = summary(run), summary(run, "predict")
        counts = {("simulate", 0, c["cycle"]): c.get("solver_counts", {}) for c in s["cycle_summaries"]}
        for u, g in enumerate(p.get("gait_runs", []), start=1):
            counts.update({("predict", u, c["cycle"]): c.get("solver_counts", {}) for c in g["cycles"]})
        new = _cycle_rows(label, sim + pred, counts)
        for r in new:
            r["wall_s"] = ""
        new[-1]["wall_s"] = f"simulate {t_sim:.0f}, predict {t_pred:.0f}"
        rows += new
        vols[label] = {(x["surface"], x["interval_start_mc"]): x["predicted_mm3"] for x in p["intervals"]}
    for (surface, a), v0 in sorted(vols["before"].items()):
        v1 = vols["after"][(surface, a)]
        rows.append({"code": "volume", "stage": surface, "update": a, "cycle": "", "frames": "",
                     "newton_it": "", "it_per_frame": "", "factorisations": "", "residuals": "",
                     "iterations_per_frame": f"{v0:.6g} -> {v1:.6g} mm^3 ({100 * (v1 / v0 - 1):+.2f} %)", "wall_s": ""})
    comments = [machine_note(), f"from the meshed run {src} (its config); before = {before}, after = {ROOT}; serial",
                "iterations_per_frame: Newton iterations of each frame (progress lines); factorisations / residuals: "
                "the solver's counts of the cycle (blank where that code does not record them: predict before issue "
                "13b's gait_runs; with solver.linear = lu every Newton iteration factorises once)",
                "volume rows: interval volume per surface and interval start (Mc), before -> after"]
    write_tables("knee_predict_iterations", "Knee predict: Newton iterations before / after", rows, comments,
                 fmt={"it_per_frame": ".2f"})


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--compare" in args:
        src, code = Path(option(args, "--compare", "")), Path(option(args, "--before", ""))
        compare(src, code)
        sys.exit(0)
    configs = option(args, "--configs", ",".join(CONFIGS)).split(",")
    ranks = int(option(args, "--ranks", "1"))
    total = float(option(args, "--total-mc", str(TOTAL_MC)))
    main(args or ["low"], configs, ranks, total)
