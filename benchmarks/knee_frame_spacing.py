"""Frames per cycle and their spacing against 200 uniform frames (issue 13: less work per cycle).

J2 insert on the AMK dovetail, polished CoCr, pin 0, ML free, the ISO 14243-3 cycle (approximate
beyond 14 %, docs/loading.md), two cycles from the seated insert, serial, h = SIZE_CONTACT_MM. Per
case: Newton iterations (both cycles and the last), wall / CPU s, and the last cycle's AP micromotion,
ML and IE ranges, cumulative backside micromotion, and the wear integrals of
``knee_mesh_convergence.wear_integrals`` on the articular and the backside surface (the Archard sum
sum_f sum_i p S NA per cycle, N mm, and the energy_mo law's periodic volume per cycle, mm^3), each
with its change (%) against the 200-uniform row (the reference: the frames are the load steps of a
path-dependent friction problem, and 50 or 100 uniform frames are not converged on the energy_mo volume).

Spacings: ``uniform`` (the shipped frames, percent 100 k / n); ``arc`` places the n frames at equal
arc length of the cycle's normalised channels (flexion, axial force, AP, IE, each divided by its
range) plus a floor of 0.25 of the mean rate; ``load`` the same with the motion channels weighted by
F / F_max (frames where load and motion change together) and a floor of 0.1. Both adaptive rules are
experiments of this benchmark, not package features (the .md says how far each lands from the
reference). The AMK dimensions are assumptions (docs/geometry.md). Writes
benchmarks/out/knee_frame_spacing.{csv,md}; nothing is asserted.

Resume: rows already in ``benchmarks/out/knee_frame_spacing.csv`` with the same case name and mesh size are
read back, and the tables are rewritten (atomically) after every case.

Usage: ``python knee_frame_spacing.py [SIZE_CONTACT_MM]`` (default 2.5 mm).
"""

from __future__ import annotations

import sys

import numpy as np

from _common import OUT, add_changes, machine_note, read_typed_csv, without_changes, write_tables
from knee_micromotion import CYCLE_FIGURES

#: (name, frames, spacing); the first is the reference
CASES = (("u200", 200, "uniform"), ("u100", 100, "uniform"), ("u50", 50, "uniform"), ("u36", 36, "uniform"), ("u24", 24, "uniform"),
         ("arc24", 24, "arc"), ("load24", 24, "load"), ("load36", 36, "load"))
COMPARED = (*CYCLE_FIGURES, "archard_articular_nmm", "archard_backside_nmm", "energy_mo_articular_mm3",
            "energy_mo_backside_mm3")


def adaptive_percents(w, n: int, rule: str, fine: int = 2000) -> np.ndarray:
    """Percents of n frames (the last 100) at equal increments of the cumulative rate of ``rule``.

    rate(p) = sqrt((F'/R_F)^2 + sum_c (w_c c'/R_c)^2) over flexion, AP, IE (c' per % of the cycle, R the
    channel's range), w_c = 1 (``arc``) or F / F_max (``load``), plus a floor of 0.25 (arc) / 0.1 (load)
    of its mean."""
    p = np.linspace(0.0, 100.0, fine + 1)
    vals, der = w.at(p[:-1]), w.derivative_at(p)
    F = w.at(p)["axial_force_n"]
    weight = F / F.max() if rule == "load" else np.ones_like(p)
    r2 = (der["axial_force_n"] / np.ptp(vals["axial_force_n"])) ** 2
    for c in ("flexion_deg", "ap_displacement_mm", "ie_rotation_deg"):
        r2 = r2 + (weight * der[c] / np.ptp(vals[c])) ** 2
    rate = np.sqrt(r2)
    rate = rate + {"arc": 0.25, "load": 0.1}[rule] * rate.mean()
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(p))])
    return np.interp(np.arange(1, n + 1) / n, cum / cum[-1], p)


def run_case(n: int, spacing: str, size_mm: float) -> dict:
    """One row: ``knee_micromotion.solve_case`` (J2, CoCr, pin 0) at ``n`` frames of ``spacing``, with the
    wear sums of ``knee_mesh_convergence.wear_integrals``."""
    import dolfinx_solver  # noqa: F401

    import tkrwear_cli.fem.knee.driver as driver
    from tkrwear_cli.fem.knee.kinematics import kinematics_at
    from tkrwear_cli.loading.cycle import gait_cycle

    from knee_mesh_convergence import wear_integrals
    from knee_micromotion import cycle_figures, solve_case

    shipped = driver.gait_frames

    def placed(cfg, n_frames):
        """The cycle's frames at the adaptive percents (uniform: the shipped ``gait_frames``); the run keeps
        the ISO seating at 0 %, which an explicit ``frames`` list would replace by a neutral one."""
        if spacing == "uniform":
            return shipped(cfg, n_frames)
        w = gait_cycle(cfg.gait, 1000)
        return [(float(q), kinematics_at(w, float(q))) for q in adaptive_percents(w, n_frames, spacing)]

    driver.gait_frames = placed
    try:
        cfg, res, wall_s, cpu_s = solve_case("j2", "cocr_polished", 0.0, 0.0, "free", size_mm=size_mm,
                                             gait={"n_frames": n})
    finally:
        driver.gait_frames = shipped
    c = res.cycles[-1]
    last = [r for r in res.records if r.cycle == c.cycle]
    row = {"frames": n, "spacing": spacing, "dofs": res.dofs,
           "newton_iterations": sum(r.newton_iterations for r in res.records),
           "newton_last_cycle": sum(r.newton_iterations for r in last), "wall_s": wall_s, "cpu_s": cpu_s}
    return {**row, **cycle_figures(c), **wear_integrals(cfg, res.fields)}


NAME = "knee_frame_spacing"
TEXT, INTEGER = ("case", "spacing"), ("frames", "dofs", "newton_iterations", "newton_last_cycle")


def read_rows(size_mm: float) -> list[dict]:
    """The rows of the CSV at mesh size ``size_mm``, typed; ``[]`` if there is none."""
    return [r for r in read_typed_csv(OUT / f"{NAME}.csv", TEXT, INTEGER) if r["size_contact_mm"] == size_mm]


def main(size_mm: float) -> None:
    done = {r["case"]: r for r in read_rows(size_mm)}
    rows = []
    for name, n, spacing in CASES:
        if name in done:
            row = without_changes(done[name])
            print(name, "read back", flush=True)
        else:
            row = {"case": name, "size_contact_mm": size_mm, **run_case(n, spacing, size_mm)}
            print(name, {k: round(row[k], 4) for k in ("newton_iterations", "wall_s", *COMPARED)}, flush=True)
        rows.append(row)
        add_changes(rows, CASES[0][0], COMPARED)
        write_tables(NAME, f"Frames per cycle and their spacing against {CASES[0][1]} uniform frames "
                     f"(h {size_mm} mm)", rows, [
                         machine_note(), f"mesh size_contact_mm = {size_mm} (P1, {row['dofs']} DOFs)",
                         "J2, polished CoCr, pin 0, ML free, ISO 14243-3 (approximate beyond 14 %), 2 cycles from "
                         "the seated insert, the regularised friction law; figures of the last cycle; "
                         f"*_change_pct against the {CASES[0][0]} row",
                         "archard_* = sum over frames and nodes of p S NA per cycle (N mm); energy_mo_* = the "
                         "default wear law's periodic volume per cycle (mm^3); both from knee_mesh_convergence",
                         "assumptions: AMK dimensions (docs/geometry.md)"])


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.5)
