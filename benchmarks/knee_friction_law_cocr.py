"""Exact stick on the polished CoCr tray: which friction-law settings hold the Uzawa-exact stick's micromotion at the
regularised law's cost (issue 16; the screening behind ``config/knee.py`` ``FINISH_LAWS["cocr_polished"]``).

J2 insert on the AMK dovetail, polished CoCr (backside mu 0.04), pin 0, femur ML free, ISO 14243-3 (approximate
beyond 14 %), 50 frames, two cycles from the seated insert, h = SIZE_CONTACT_MM (``knee_micromotion.run_case``).
Every case keeps the regularised law on the condyles and varies the tray's law. Per case: Newton iterations and
their ratio to the regularised law's, process CPU s, the last cycle's AP micromotion, ML and IE ranges,
cumulative backside micromotion, and the change of AP and cumulative against the tray's Uzawa-exact stick
(``tray_exact``). The AMK dimensions are assumptions (docs/geometry.md). Writes
benchmarks/out/knee_friction_law_cocr.{csv,md}; rows already there (same case, same size) are read back.

Usage: ``python knee_friction_law_cocr.py [SIZE_CONTACT_MM]`` (default 2.5 mm).
"""

from __future__ import annotations

import sys
import time

from _common import OUT, add_changes, machine_note, read_typed_csv, without_changes, write_tables
from knee_micromotion import CYCLE_FIGURES, LAWS

#: case -> the contact settings (the tray finish is added); "regularised" and "tray_exact" are the references
CASES = {
    "regularised": LAWS["regularised"],
    "regularised_eps3e-5": {"friction_law": "regularised", "slip_regularisation_mm": 3e-5},
    "tray_exact": LAWS["tray_exact_stick"],
    "uzawa_tol1e-3": {**LAWS["tray_exact_stick"], "uzawa_tol_mm": 1e-3},
    "uzawa_tol1e-3_kt0.03": LAWS["tray_uzawa_1um"],
    "plain_kt0.1": LAWS["tray_plain_kt0.1"],
    "plain_kt0.05": LAWS["tray_plain_kt0.05"],
    "plain_kt0.03": {**LAWS["tray_plain_kt0.05"], "tangential_stiffness_factor": 0.03},
    "plain_kt0.01": {**LAWS["tray_plain_kt0.05"], "tangential_stiffness_factor": 0.01},
    "defaults": LAWS["default"],
}
FIGURES = tuple(CYCLE_FIGURES)
#: the figures compared with the tray's exact stick
COMPARED = ("ap_max_medial_um", "ap_max_lateral_um", "cumulative_peak_um", "cumulative_mean_um")
NAME = "knee_friction_law_cocr"


def run(case: str, size_mm: float) -> dict:
    """One row: ``knee_micromotion.run_case`` with the case's contact settings, and its process CPU s."""
    from knee_micromotion import run_case

    c0 = time.process_time()
    r = run_case("j2", "cocr_polished", 0.0, 0.0, size_mm=size_mm, law=case, contact=CASES[case])
    return {"case": case, "size_contact_mm": size_mm, "contact": str(CASES[case] or "the defaults"),
            "newton_iterations": r["newton_iterations"], "cpu_s": time.process_time() - c0,
            **{k: r[k] for k in FIGURES}}


def main(size_mm: float) -> None:
    done = {r["case"]: r for r in read_typed_csv(OUT / f"{NAME}.csv", ("case", "contact"), ("newton_iterations",))
            if r["size_contact_mm"] == size_mm}
    rows = []
    for case in CASES:
        row = without_changes(done[case], "_vs_tray_exact_pct") if case in done else run(case, size_mm)
        rows.append(row)
        reg = next((r for r in rows if r["case"] == "regularised"), None)
        for r in rows:
            r["newton_vs_regularised"] = r["newton_iterations"] / reg["newton_iterations"] if reg else float("nan")
        add_changes(rows, "tray_exact", COMPARED, suffix="_vs_tray_exact_pct")
        print(case, {k: row[k] for k in ("newton_iterations", "ap_max_medial_um", "ap_max_lateral_um")}, flush=True)
        write_tables(NAME, f"Exact stick on the polished CoCr tray: friction-law settings (h {size_mm} mm)", rows, [
            machine_note(), f"mesh size_contact_mm = {size_mm}; J2, polished CoCr (mu 0.04), pin 0, ML free, "
            "ISO 14243-3 (approximate beyond 14 %), 50 frames, 2 cycles from the seated insert; last cycle",
            "every case: the regularised law on the condyles (except 'defaults': the tray finish's settings, "
            "config/knee.py FINISH_LAWS, which also have it); *_vs_tray_exact_pct against the tray's Uzawa-exact "
            "stick (return map + 10 Uzawa updates in the Newton loop, tol 1e-4 mm)",
            "cpu_s: process CPU time of the run (less sensitive to a shared machine than wall time)",
            "assumptions: AMK dimensions (docs/geometry.md)"])


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.5)
