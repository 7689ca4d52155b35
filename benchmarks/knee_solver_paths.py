"""Which converged state the knee gait reaches, by Newton settings: the path sensitivity of its results (issue 13).

Speed-ups that change the Newton iterates (tolerances, step globalisation) are judged by issue 13 against a 1 %
bound on the results. This benchmark runs the same gait with such settings and shows how far results move when
only the Newton path changes, all else equal. J2 insert on the AMK dovetail, polished CoCr, pin 0, ML free, the
ISO 14243-3 cycle (approximate beyond 14 %, docs/loading.md), 50 frames (unless the case says), the
preconditioning cycles from the seated insert, serial, h = SIZE_CONTACT_MM. The cases change module constants
of ``fem/knee/model.py`` (or the ``free_growth`` of ``BorderedNewton``) for the run:

- ``default``: as shipped (``FIELD_RTOL`` 1e-4 since 2026-12-24, ``EQUATION_RTOLS``, ``FREE_STEPS`` 4, free_growth 1e6);
- ``field_rtol_1e-6``: the field bound shipped until 2026-12-24, the **reference** of the change columns: every
  other case changes one thing from it;
- ``free_steps_N``: N full Newton steps before the backtracking applies;
- ``free_growth_X``: a full (free) step is kept unless the merit grows more than X times;
- ``field_rtol_X``: |R| <= X max(F, 100 N); ``..._eq_xK``: the scalar equations' bounds K times looser too;
- ``tight`` / ``tight_free_steps_0``: every bound 1000 times tighter than the reference's, with the default free steps
  and with 0. If both reach the same state, the differences between the other rows are convergence error; if they
  stay apart, the frame has more than one equilibrium and the globalisation picks one;
- ``frames_100`` / ``frames_100_free_steps_0``: the same pair at 100 frames per cycle (half the load step): if the
  two branches came from the step size, they would close up here (the other figures then also carry the frames'
  own change, docs/knee_gait.md "Frames per cycle").

Per case: Newton iterations per frame (first / last cycle), the converged state at 2 % of cycle 1 (frame 1 of 50,
frame 2 of 100: femur ML, medial depth, AP micromotion medial / lateral, |R|), the last cycle's AP micromotion,
cumulative backside micromotion and the wear integrals of ``knee_mesh_convergence.wear_integrals`` (Archard
sum and energy_mo periodic volume per cycle, articular / backside), each with its change (%) against
``field_rtol_1e-6``. The AMK dimensions are assumptions (docs/geometry.md). Writes
benchmarks/out/knee_solver_paths.{csv,md}; nothing is asserted.

Resume: rows already in the CSV with the same case and mesh size are read back.

Usage: ``python knee_solver_paths.py [--cases A,B,...] [SIZE_CONTACT_MM]`` (default: every case, 2.5 mm;
``default`` and ``field_rtol_1e-6`` are always run, the latter as the reference; rows of other cases already in the
table stay). Other sizes than 2.5 mm write ``knee_solver_paths_h<SIZE>.{csv,md}`` (the medium mesh: 0.889).
"""

from __future__ import annotations

import sys

from _common import OUT, add_changes, machine_note, option, read_typed_csv, refuse, without_changes, write_tables

#: name -> (field bound FIELD_RTOL, EQUATION_RTOLS factor, FREE_STEPS, free_growth, frames per cycle); ``None``: the
#: shipped module constant
CASES = {
    "default": (None, 1.0, 4, 1e6, 50),
    "field_rtol_1e-6": (1e-6, 1.0, 4, 1e6, 50),
    "free_steps_0": (1e-6, 1.0, 0, 1e6, 50),
    "free_steps_1": (1e-6, 1.0, 1, 1e6, 50),
    "free_steps_2": (1e-6, 1.0, 2, 1e6, 50),
    "free_growth_1e2": (1e-6, 1.0, 4, 1e2, 50),
    "free_growth_1e4": (1e-6, 1.0, 4, 1e4, 50),
    "field_rtol_1e-3": (1e-3, 1.0, 4, 1e6, 50),
    "field_rtol_1e-3_eq_x10": (1e-3, 10.0, 4, 1e6, 50),
    "tight": (1e-9, 1e-3, 4, 1e6, 50),
    "tight_free_steps_0": (1e-9, 1e-3, 0, 1e6, 50),
    "frames_100": (1e-6, 1.0, 4, 1e6, 100),
    "frames_100_free_steps_0": (1e-6, 1.0, 0, 1e6, 100),
}
#: the row the change columns compare with
REFERENCE = "field_rtol_1e-6"
COMPARED = ("ml_at_2pct_um", "ap_medial_at_2pct_um", "ap_max_medial_um", "ap_max_lateral_um",
            "cumulative_peak_um", "cumulative_mean_um", "archard_articular_nmm", "archard_backside_nmm",
            "energy_mo_articular_mm3", "energy_mo_backside_mm3")


def run_case(name: str, size_mm: float) -> dict:
    """One row: ``knee_micromotion.solve_case`` (J2, CoCr, pin 0, ML free) with the case's Newton settings."""
    import dolfinx_solver  # noqa: F401

    import tkrwear_cli.fem.knee.model as model
    from tkrwear_cli.fem.bordered import BorderedNewton

    from knee_mesh_convergence import wear_integrals
    from knee_micromotion import cycle_figures, solve_case

    field_rtol, g_x, free_steps, free_growth, frames = CASES[name]
    kept = (model.FIELD_RTOL, model.EQUATION_RTOLS, model.FREE_STEPS, BorderedNewton.__init__)
    init = kept[3]

    def patched(self, *a, **kw):
        init(self, *a, **{**kw, "free_growth": free_growth})

    model.FIELD_RTOL, model.FREE_STEPS = kept[0] if field_rtol is None else field_rtol, free_steps
    model.EQUATION_RTOLS = tuple(t * g_x for t in kept[1])
    BorderedNewton.__init__ = patched
    try:
        cfg, res, wall_s, cpu_s = solve_case("j2", "cocr_polished", 0.0, 0.0, "free", size_mm=size_mm,
                                             gait={"n_frames": frames})
    finally:
        model.FIELD_RTOL, model.EQUATION_RTOLS, model.FREE_STEPS, BorderedNewton.__init__ = kept
    c = res.cycles[-1]
    first = next(r for r in res.records if r.cycle == 1 and abs(r.percent - 2.0) < 1e-9)
    cyc1 = [r for r in res.records if r.cycle == 1]
    last = [r for r in res.records if r.cycle == c.cycle]
    row = {"frames": frames, "dofs": res.dofs, "cycles": c.cycle,
           "newton_per_frame_first": sum(r.newton_iterations for r in cyc1) / len(cyc1),
           "newton_per_frame_last": sum(r.newton_iterations for r in last) / len(last),
           "cpu_s": cpu_s, "ml_at_2pct_um": 1e3 * first.ml_translation_mm,
           "depth_medial_at_2pct_um": 1e3 * first.depth_medial_mm,
           "ap_medial_at_2pct_um": first.ap_micromotion_medial_um,
           "ap_lateral_at_2pct_um": first.ap_micromotion_lateral_um,
           "residual_at_2pct_n": first.residual_norm_n}
    figures = cycle_figures(c, ("ap_max_medial_um", "ap_max_lateral_um", "cumulative_peak_um", "cumulative_mean_um"))
    return {**row, **figures, **wear_integrals(cfg, res.fields)}


NAME = "knee_solver_paths"
TEXT, INTEGER = ("case",), ("frames", "dofs", "cycles")


def main(size_mm: float, cases=tuple(CASES)) -> None:
    name_out = NAME if size_mm == 2.5 else f"{NAME}_h{size_mm:g}"
    done = {r["case"]: r for r in read_typed_csv(OUT / f"{name_out}.csv", TEXT, INTEGER)
            if r["size_contact_mm"] == size_mm}
    rows = []
    for name in CASES:
        if name not in done and name not in (REFERENCE, "default") and name not in cases:
            continue
        if name in done:
            row = without_changes(done[name])
            print(name, "read back", flush=True)
        else:
            row = {"case": name, "size_contact_mm": size_mm, **run_case(name, size_mm)}
            print(name, {k: round(row[k], 4) for k in ("newton_per_frame_first", "newton_per_frame_last", *COMPARED)},
                  flush=True)
        rows.append(row)
        add_changes(rows, REFERENCE, COMPARED)
        write_tables(name_out, f"Knee gait: the converged state by Newton settings (h {size_mm} mm)", rows, [
            machine_note(), f"mesh size_contact_mm = {size_mm} (P1, {row['dofs']} DOFs)",
            "J2, polished CoCr, pin 0, ML free, ISO 14243-3 (approximate beyond 14 %), 50 frames unless the case says, "
            "the preconditioning cycles from the seated insert, the regularised friction law; *_at_2pct_* = the state "
            "at 2 % of cycle 1 (the first frame of 50 from the seated insert); the other figures are the last "
            "cycle's; *_change_pct against the field_rtol_1e-6 row (the shipped settings until 2026-12-24)",
            "cases (module docstring): field bound FIELD_RTOL (None: as shipped), factor on EQUATION_RTOLS, "
            "FREE_STEPS, free_growth, frames: "
            + "; ".join(f"{k} {v}" for k, v in CASES.items()),
            "archard_* = sum over frames and nodes of p S NA per cycle (N mm); energy_mo_* = the default wear law's "
            "periodic volume per cycle (mm^3); both from knee_mesh_convergence",
            "assumptions: AMK dimensions (docs/geometry.md)"])


if __name__ == "__main__":
    argv = sys.argv[1:]
    chosen = option(argv, "--cases", ",".join(CASES)).split(",")
    unknown = sorted(set(chosen) - set(CASES))
    if unknown:
        refuse("knee_solver_paths", f"--cases: unknown {', '.join(unknown)} (expected some of {', '.join(CASES)})")
    main(float(argv[0]) if argv else 2.5, chosen)
