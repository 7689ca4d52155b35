"""Friction law on the coarse knee: stuck-node creep, micromotion and Newton cost, regularised vs return map.

AMK design, J2 insert, h 2.5 mm, grit-blasted Ti tray (backside mu 0.5), ISO 14243-3 with 24
frames per cycle, one cycle from the seated insert (the regularised law did not converge at frame 2 of
cycle 2 here: measured). A backside node "sticks" when it is
in contact in every frame of the cycle and its return-map traction stays below mu p in every
frame; its creep is its summed slip length over the cycle (the cumulative micromotion of
docs/fields.md), under each law on the same nodes.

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
from tkrwear_cli.fem.knee import run_knee_gait
from tkrwear_cli.geometry.knee import build_insert

CYCLES, N_FRAMES = 1, 24  #: one cycle: the regularised law did not converge in cycle 2 (frame 2) on this tray


def _cfg(law, ktf=None, uzawa=0):
    data = tomllib.loads((ROOT / "configs/designs/amk_dovetail.toml").read_text())
    contact = {"friction_law": law, "tray_finish": "ti_grit_blasted"}
    if law == "return_map":
        contact["tangential_stiffness_factor"] = ktf
        if uzawa:
            contact["uzawa_iterations"] = uzawa
    for sec, tab in {"mesh": {"size_contact_mm": 2.5}, "material": {"name": "j2"}, "contact": contact,
                     "gait": {"n_frames": N_FRAMES}}.items():
        data[sec] = {**data.get(sec, {}), **tab}
    return KneeRunConfig.model_validate(data)


def run(law, ktf=None, uzawa=0):
    cfg = _cfg(law, ktf, uzawa)
    mesh = RUNS / "knee_friction_law" / "insert.msh"
    if not mesh.exists():
        mesh.parent.mkdir(parents=True, exist_ok=True)
        build_insert(cfg, mesh)
    t0 = time.perf_counter()
    res = run_knee_gait(cfg, mesh, cycles=CYCLES)
    wall = time.perf_counter() - t0
    if res.error is not None:
        return {"law": law, "kt_factor": ktf, "uzawa": uzawa, "error": str(res.error)}, None
    c = res.cycles[-1]
    b = res.fields["backside"]
    recs = [r for r in res.records if r.cycle == CYCLES]
    row = {"law": law, "kt_factor": ktf, "uzawa": uzawa, "error": "",
           "newton_per_frame": float(np.mean([r.newton_iterations for r in recs])),
           "cycle_wall_s": c.wall_s, "run_wall_s": wall, "ap_range_medial_um": c.ap_range_medial_um,
           "ap_range_lateral_um": c.ap_range_lateral_um, "ml_range_um": c.ml_range_um, "ie_range_deg": c.ie_range_deg,
           "peak_cumulative_um": c.peak_cumulative_um, "mean_cumulative_um": c.mean_cumulative_um,
           "k_n": res.k_n}
    return row, b


def main(kt_factors=(0.1, 1.0)):
    base, b_reg = run("regularised")
    rows = [base]
    mu = 0.5
    for ktf in kt_factors:
        row, b = run("return_map", ktf)
        rows.append(row)
        if b is None:
            continue
        p, t = b["pressure_mpa"], np.linalg.norm(b["shear_traction_mpa"], axis=2)
        on = (p > 0).all(axis=0)
        stuck = on & (t < mu * p * (1 - 1e-6)).all(axis=0)
        s_rm = np.linalg.norm(b["slip_mm"], axis=2).sum(axis=0)
        s_reg = np.linalg.norm(b_reg["slip_mm"], axis=2).sum(axis=0)
        row["stuck_nodes"] = int(stuck.sum())
        row["contact_nodes"] = int(on.sum())
        row["stuck_creep_mean_um"] = 1e3 * float(s_rm[stuck].mean()) if stuck.any() else float("nan")
        row["stuck_creep_max_um"] = 1e3 * float(s_rm[stuck].max()) if stuck.any() else float("nan")
        row["same_nodes_regularised_mean_um"] = 1e3 * float(s_reg[stuck].mean()) if stuck.any() else float("nan")
        row["same_nodes_regularised_max_um"] = 1e3 * float(s_reg[stuck].max()) if stuck.any() else float("nan")
        row["elastic_stick_motion_max_um"] = 1e3 * float(t[:, stuck].max() / (ktf * row["k_n"])) \
            if stuck.any() else float("nan")
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[-1]).index(k) if k in rows[-1] else 99)
    rows = [{k: r.get(k, float("nan")) for k in keys} for r in rows]
    for r in rows:
        r["newton_ratio_vs_regularised"] = r["newton_per_frame"] / base["newton_per_frame"] \
            if isinstance(r["newton_per_frame"], float) else float("nan")
    write_tables("knee_friction_law", "Friction law on the coarse knee (Ti tray, first cycle)", rows, [
        f"AMK, J2, h 2.5 mm, grit-blasted Ti (backside mu 0.5), ISO 14243-3, {N_FRAMES} frames, {CYCLES} cycles; "
        "figures of the last cycle",
        "stuck nodes: backside nodes in contact and below mu p (return map) in every frame of the cycle; "
        "creep: their summed slip length over the cycle under each law",
        "k_t = kt_factor x k_n (k_n = 30 E / h = 12612 N/mm^3); the plain return map moves a stuck node by |t|/k_t",
        machine_note()])


if __name__ == "__main__":
    main(tuple(float(a) for a in sys.argv[1:]) or (0.1, 1.0))
