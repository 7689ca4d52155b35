"""The femur's ML position: free (found by ML force equilibrium, ISO 14243-3, the default) against held at 0.

J2 insert on the AMK dovetail, polished CoCr, the ISO 14243-3 cycle (approximate beyond 14 %,
docs/loading.md) at ``N_FRAMES`` frames, two cycles from the seated insert, serial. Per
``gait.femur_ml`` and cycle: Newton iterations, wall time, the largest ML force residual (free)
or ML reaction (held), the femur's ML travel, and the AP micromotion. The AMK dimensions are
assumptions (docs/geometry.md). Writes benchmarks/out/knee_femur_ml.{csv,md}; nothing is asserted.

Usage: ``python knee_femur_ml.py [SIZE_CONTACT_MM [N_FRAMES]]`` (default 2.5 mm, 12 frames).
"""

from __future__ import annotations

import sys

from _common import ROOT, RUNS, machine_note, write_tables
from knee_micromotion import cycle_figures


def main(size_mm: float, n_frames: int) -> None:
    import dolfinx_solver  # noqa: F401

    from tkrwear_cli.config.design import load_design
    from tkrwear_cli.config.knee import KneeRunConfig
    from tkrwear_cli.fem.knee import run_knee_gait
    from tkrwear_cli.geometry.knee import build_insert

    d = load_design(ROOT / "configs/designs/amk_dovetail.toml").model_dump()
    d["mesh"]["size_contact_mm"] = size_mm
    msh = RUNS / f"femur_ml_h{size_mm}.msh"
    rows = []
    for ml in ("free", "fixed"):
        cfg = KneeRunConfig.model_validate({**d, "material": {"name": "j2"},
                                            "gait": {"femur_ml": ml, "n_frames": n_frames}})
        if not msh.is_file():
            msh.parent.mkdir(parents=True, exist_ok=True)
            build_insert(cfg, msh)
        res = run_knee_gait(cfg, msh, cycles=2)
        if res.error is not None:
            raise res.error
        for c in res.cycles:
            recs = [r for r in res.records if r.cycle == c.cycle]
            tx = [r.ml_translation_mm for r in recs]
            rows.append({"femur_ml": ml, "cycle": c.cycle, "frames": n_frames, "dofs": res.dofs,
                         "newton_iterations": c.newton_iterations, "wall_s": c.wall_s,
                         "max_abs_ml_force_n": max(abs(r.ml_force_residual_n) for r in recs),
                         "femur_ml_travel_mm": max(tx) - min(tx),
                         **cycle_figures(c, ("ap_max_medial_um", "ap_max_lateral_um", "cumulative_peak_um")),
                         "seating_iterations": sum(s["iterations"] for s in res.seating)})
    write_tables("knee_femur_ml", "Femur ML free (equilibrium) against held at 0", rows, [
        machine_note(), f"mesh size_contact_mm = {size_mm}, P1, J2, CoCr mu 0.04, {n_frames} ISO 14243-3 frames",
        "max_abs_ml_force_n: the ML force equilibrium residual (free) or the ML reaction that holds the femur (fixed)",
        "assumptions: AMK dimensions (docs/geometry.md), ISO 14243-3 beyond 14 % (docs/loading.md)"])


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.5, int(sys.argv[2]) if len(sys.argv) > 2 else 12)
