"""Design studies of the seed's 4.3: PFC-type rim lock against the AMK dovetail, and the rim lock's
interference fit 0 against 0.254 mm (the seed reports -9.88 % cumulative backside micromotion).

J2 insert, polished CoCr tray (mu 0.04), ISO 14243-3 with preconditioning (5 % rule), the
deformable knee gait of docs/knee_gait.md. Assumptions in every row: the AMK/PFC dimensions
(docs/geometry.md; only the lock differs between the two designs) and the ISO waveform beyond
14 % (docs/loading.md). Writes benchmarks/out/knee_design_studies.{csv,md}, or with
``--law exact_stick`` (the return map with its Uzawa loop, ``knee_micromotion.LAWS``)
knee_design_studies_exact_stick.{csv,md}.
Usage: ``python knee_design_studies.py [SIZE_CONTACT_MM] [--law regularised|exact_stick]`` (default 2.5 mm).
"""

from __future__ import annotations

import sys

from _common import machine_note, option, write_tables
from knee_micromotion import LAWS, run_case, settings_note

KEYS = ("cumulative_peak_um", "cumulative_mean_um", "ap_max_medial_um", "ap_max_lateral_um", "ml_range_um",
        "ie_range_deg")


def _from_micromotion(size_mm: float, law: str):
    """The dovetail row (J2, CoCr, free ML, no clearance) of knee_micromotion_<law>.csv at ``size_mm`` if there
    is one (the same ``run_case`` call; exact-stick law only), else None."""
    import csv

    from _common import OUT

    path = OUT / f"knee_micromotion_{law}.csv"
    if law == "regularised" or not path.is_file() or f"size_contact_mm = {size_mm} " not in \
            path.with_suffix(".md").read_text():
        return None
    with open(path) as f:
        for r in csv.DictReader(line for line in f if not line.startswith("#")):
            if (r["source"], r["design"], r["material"], r["tray"], r["femur_ml"]) == \
                    ("tkrwear", "amk_dovetail", "j2", "cocr_polished", "free") and \
                    float(r["pin_clearance_mm"]) == 0 and float(r["rail_clearance_mm"]) == 0:
                return {k: (float(v) if k in KEYS or k in ("cycles", "newton_iterations", "wall_s", "dofs") else v)
                        for k, v in r.items()}
    return None


def main(size_mm: float, law: str = "regularised"):
    cases = {"dovetail (AMK), size-on-size": ("amk_dovetail", {}),
             "PFC rim, interference 0": ("pfc_lock", {"interference_mm": 0.0}),
             "PFC rim, interference 0.254 mm": ("pfc_lock", {"interference_mm": 0.254})}
    res = {}
    for name, (d, lk) in cases.items():
        res[name] = (_from_micromotion(size_mm, law) if d == "amk_dovetail" else None) or \
            run_case("j2", "cocr_polished", 0.0, 0.0, size_mm=size_mm, design=d, lock=lk, law=law)
    rows = []
    for study, a, b, seed in (("lock: PFC rim (0.254) vs dovetail", "dovetail (AMK), size-on-size",
                               "PFC rim, interference 0.254 mm", "PFC-type reduces backside micromotion (4.3)"),
                              ("interference: 0.254 vs 0 mm (PFC rim)", "PFC rim, interference 0",
                               "PFC rim, interference 0.254 mm", "-9.88 % cumulative micromotion")):
        for k in KEYS:
            ra, rb = res[a][k], res[b][k]
            rows.append({"study": study, "quantity": k, "baseline": a, "baseline_value": ra, "variant": b,
                         "variant_value": rb, "change_percent": 100.0 * (rb - ra) / ra if ra else float("nan"),
                         "seed": seed if k == "cumulative_mean_um" else ""})
    for name, r in res.items():
        rows.append({"study": "run", "quantity": "cycles / Newton iterations / wall s", "baseline": name,
                     "baseline_value": float(r["cycles"]), "variant": "", "variant_value": float(r["newton_iterations"]),
                     "change_percent": r["wall_s"], "seed": f"{r['dofs']} DOFs"})
    comments = [machine_note(), f"mesh size_contact_mm = {size_mm}, P1, J2 (seed Table 3), CoCr mu 0.04",
                "assumptions: AMK/PFC dimensions (docs/geometry.md), ISO 14243-3 beyond 14 % (docs/loading.md)",
                "the seed's figure is for side-by-side comparison, not an output",
                f"friction law {law!r}: contact settings {settings_note(law)}"]
    name = "knee_design_studies" if law == "regularised" else f"knee_design_studies_{law}"
    write_tables(name, f"Lock design studies (seed 4.3), friction law {law}", rows, comments)


if __name__ == "__main__":
    argv = sys.argv[1:]
    law = option(argv, "--law", "regularised")
    if law not in LAWS:
        raise SystemExit(f"--law {law!r}: expected one of {', '.join(LAWS)}")
    main(float(argv[0]) if argv else 2.5, law)
