"""Friction law on the coarse knee: stuck-node creep, micromotion and Newton cost, regularised vs return map.

AMK design, J2 insert, h 2.5 mm, grit-blasted Ti tray (backside mu 0.5), ISO 14243-3 with 24
frames per cycle, one cycle from the seated insert (the regularised law did not converge at frame 2 of
cycle 2 here: measured). A backside node "sticks" in a frame when it is in contact under both laws
and its return-map traction is below mu p; its creep is its slip length (docs/fields.md) summed
over the frames it sticks in, under each law on the same node-frames. ``kt_factor`` arguments:
the return map's k_t / k_n, ``0.1:10`` with 10 Uzawa updates per (sub)step,
``0.1:10:1.6:secant:2e-5:in_newton`` also with the update's over-relaxation, the multiplier's warm
start (removed: it did not win), the Uzawa tolerance (mm), where the multiplier is updated and
on which surfaces (``0.1:10:::1e-4:in_newton:tray``: the exact_stick law of knee_micromotion.py) (default 0.1 and 1.0; 1.0 did not converge at frame 22 here).

Writes benchmarks/out/knee_friction_law.{csv,md}. Run:
    cd benchmarks && PYTHONPATH=.. ../.venv/bin/python knee_friction_law.py [kt_factor ...]
"""

from __future__ import annotations

import sys
import time
import tomllib

import dolfinx_solver  # noqa: F401
import numpy as np

from _common import ROOT, RUNS, machine_note, write_tables
from tkrwear_cli.config.knee import KneeRunConfig
from tkrwear_cli.fem.knee import KneeGaitModel, run_knee_gait
from tkrwear_cli.geometry.knee import build_insert

CYCLES, N_FRAMES = 1, 24  #: one cycle: the regularised law did not converge in cycle 2 (frame 2) on this tray


def _cfg(law, ktf=None, uzawa=0, uzawa_opts=None):
    data = tomllib.loads((ROOT / "configs/designs/amk_dovetail.toml").read_text())
    contact = {"friction_law": law, "tray_finish": "ti_grit_blasted"}
    if law == "return_map":
        contact["tangential_stiffness_factor"] = ktf
        if uzawa:
            contact["uzawa_iterations"] = uzawa
            contact.update(uzawa_opts or {})
    for sec, tab in {"mesh": {"size_contact_mm": 2.5}, "material": {"name": "j2"}, "contact": contact,
                     "gait": {"n_frames": N_FRAMES}}.items():
        data[sec] = {**data.get(sec, {}), **tab}
    return KneeRunConfig.model_validate(data)


def run(law, ktf=None, uzawa=0, uzawa_opts=None):
    cfg = _cfg(law, ktf, uzawa, uzawa_opts)
    mesh = RUNS / "knee_friction_law" / "insert.msh"
    if not mesh.exists():
        mesh.parent.mkdir(parents=True, exist_ok=True)
        build_insert(cfg, mesh)
    t0, c0 = time.perf_counter(), time.process_time()
    model = KneeGaitModel(cfg, mesh)
    res = run_knee_gait(cfg, mesh, cycles=CYCLES, model=model)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if res.error is not None:
        return {"law": law, "kt_factor": ktf, "uzawa": uzawa, **_opts_cols(uzawa_opts), "error": str(res.error)}, None
    c = res.cycles[-1]
    b = res.fields["backside"]
    recs = [r for r in res.records if r.cycle == CYCLES]
    row = {"law": law, "kt_factor": ktf, "uzawa": uzawa, **_opts_cols(uzawa_opts), "error": "",
           "newton_per_frame": float(np.mean([r.newton_iterations for r in recs])),
           "cycle_wall_s": c.wall_s, "run_wall_s": wall, "run_cpu_s": cpu, "ap_range_medial_um": c.ap_range_medial_um,
           "ap_range_lateral_um": c.ap_range_lateral_um, "ml_range_um": c.ml_range_um, "ie_range_deg": c.ie_range_deg,
           "peak_cumulative_um": c.peak_cumulative_um, "mean_cumulative_um": c.mean_cumulative_um,
           "k_n": res.k_n, "uzawa_steps": model.uzawa_counts["steps"],
           "uzawa_updates_per_frame": model.uzawa_counts["updates"] / len(res.records)}
    return row, b


def stuck_metrics(b, b_reg, k_t, mu=0.5):
    """Stuck-node creep of backside fields ``b`` against the regularised run's ``b_reg`` (module docstring)."""
    p, t = b["pressure_mpa"], np.linalg.norm(b["shear_traction_mpa"], axis=2)
    stuck = (p > 0) & (b_reg["pressure_mpa"] > 0) & (t < mu * p * (1 - 1e-6))  # (frame, node)
    s_rm = np.linalg.norm(b["slip_mm"], axis=2) * stuck
    s_reg = np.linalg.norm(b_reg["slip_mm"], axis=2) * stuck
    ever = stuck.any(axis=0)
    sliding = (p > 0) & ~stuck & (t >= mu * p * (1 - 1e-6))
    slide_sum = (np.linalg.norm(b["slip_mm"], axis=2) * sliding).sum(0)
    nan = float("nan")
    return {"stuck_node_frames": int(stuck.sum()), "nodes_stuck_in_some_frame": int(ever.sum()),
            "stuck_creep_mean_um": 1e3 * float(s_rm.sum(0)[ever].mean()) if ever.any() else nan,
            "stuck_creep_max_um": 1e3 * float(s_rm.sum(0).max()),
            "same_regularised_mean_um": 1e3 * float(s_reg.sum(0)[ever].mean()) if ever.any() else nan,
            "same_regularised_max_um": 1e3 * float(s_reg.sum(0).max()),
            "elastic_stick_motion_max_um": 1e3 * float((t * stuck).max() / k_t),
            "sliding_slip_mean_um": 1e3 * float(slide_sum[sliding.any(0)].mean()) if sliding.any() else nan}


def _opts_cols(opts):
    o = opts or {}
    return {"relaxation": o.get("uzawa_relaxation", 1.0),
            "uzawa_tol_um": 1e3 * o.get("uzawa_tol_mm", 1e-5), "update": o.get("uzawa_update", "resolve"),
            "surfaces": o.get("uzawa_surfaces", "all")}


def parse_case(arg: str):
    """``kt_factor[:uzawa[:relaxation[:(removed)[:tol_mm[:update[:surfaces]]]]]]`` -> (kt_factor, uzawa, options)."""
    parts = str(arg).split(":")
    ktf, uz = float(parts[0]), int(parts[1]) if len(parts) > 1 and parts[1] else 0
    opts = {}
    if len(parts) > 2 and parts[2]:
        opts["uzawa_relaxation"] = float(parts[2])
    if len(parts) > 3 and parts[3]:
        raise SystemExit(f"{arg}: the fourth field (the secant warm start of the multiplier) was removed: "
                         "it did not win (benchmarks/out/knee_friction_law.md); leave it empty")
    if len(parts) > 4 and parts[4]:
        opts["uzawa_tol_mm"] = float(parts[4])
    if len(parts) > 5 and parts[5]:
        opts["uzawa_update"] = parts[5]
    if len(parts) > 6 and parts[6]:
        opts["uzawa_surfaces"] = parts[6]
    return ktf, uz, opts


def _write(rows, base):
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    out = [{k: r.get(k, float("nan")) for k in keys} for r in rows]
    for r in out:
        n = r["newton_per_frame"]
        r["newton_ratio_vs_regularised"] = n / base["newton_per_frame"] if isinstance(n, float) else float("nan")
        c = r.get("run_cpu_s")
        r["cpu_ratio_vs_regularised"] = c / base["run_cpu_s"] if isinstance(c, float) else float("nan")
    write_tables("knee_friction_law", "Friction law on the coarse knee (Ti tray, first cycle)", out, [
        f"AMK, J2, h 2.5 mm, grit-blasted Ti (backside mu 0.5), ISO 14243-3, {N_FRAMES} frames, {CYCLES} cycle(s) "
        "from the seated insert; figures of the last cycle",
        "stuck: a backside node in a frame where it is in contact under both laws and below mu p under the "
        "return map; stuck creep: its slip length summed over the frames it is stuck in, per cycle, mean over "
        "the nodes stuck in some frame (and max), under the return map and the regularised law (same node-frames)",
        "k_t = kt_factor x k_n; the plain return map moves a stuck node by |t|/k_t (elastic_stick_motion_max_um, "
        "the plain law's bound; the Uzawa loop removes that motion, see stuck_creep)",
        "a row with an error did not converge (its message)",
        "run_cpu_s: CPU time of the process (all its threads; less sensitive to the other runs on the machine than "
        "the wall time)", machine_note()])


def main(kt_factors=("0.1", "1.0")):
    base, b_reg = run("regularised")
    rows = [base]
    mu = 0.5
    for arg in kt_factors:
        ktf, uz, opts = parse_case(arg)
        row, b = run("return_map", ktf, uz, opts)
        rows.append(row)
        if b is not None:
            row.update(stuck_metrics(b, b_reg, ktf * row["k_n"], mu))
        _write(rows, base)  # after every case: a later case that stalls keeps the earlier rows


if __name__ == "__main__":
    main(tuple(sys.argv[1:]) or ("0.1", "1.0"))
