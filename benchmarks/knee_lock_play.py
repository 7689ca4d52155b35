"""Close the loop on the backside micromotion: residual, missing effect (lock play), identified play.

The size-on-size AMK lock (J2, polished CoCr) under-predicts the knee-simulator AP micromotion
(McNulty et al. via the seed: 510 +- 275 um medial, 345 +- 190 um lateral). The pin-clearance
sweep of ``knee_micromotion.py`` shows that play in the anterior pin is the effect that raises
the AP micromotion of both condyles while keeping medial > lateral (rail play turns the order
round). The AMK's clearances are not published, so this benchmark *identifies* the pin
clearance: the value that minimises the spread-normalised squared error of the two condyles,

    J(c) = sum_side ((AP_side(c) - mean_side) / spread_side)^2    (dimensionless)

with AP_side(c) interpolated linearly between the swept clearances (mm) of
``out/knee_micromotion.csv``; then it runs the gait at the identified clearance and reports the
error before (size-on-size) and after, in um and in spreads.

This is an identification against the same two means it is compared with, not an independent
corroboration; what is not fitted is the order medial > lateral and the ML and IE ranges.
Assumptions: AMK dimensions (docs/geometry.md), ISO 14243-3 beyond 14 % (docs/loading.md).

Writes benchmarks/out/knee_lock_play.{csv,md}. Usage: ``python knee_lock_play.py`` after
``knee_micromotion.py`` (same mesh size, read from its table); ``--law exact_stick`` (the return
map with its Uzawa loop, ``knee_micromotion.LAWS``) reads knee_micromotion_exact_stick.csv and
writes knee_lock_play_exact_stick.{csv,md}.
"""

from __future__ import annotations

import csv
import sys

import numpy as np
from _common import OUT, machine_note, option, write_tables
from knee_micromotion import LAWS, measured_rows, run_case, settings_note

from tkrwear_cli.loop.lock_play import identify_clearance, spread_error


def main(law: str = "regularised"):
    sfx = "" if law == "regularised" else f"_{law}"
    with open(OUT / f"knee_micromotion{sfx}.csv") as f:
        sweep = [r for r in csv.DictReader(line for line in f if not line.startswith("#")) if r["source"] == "tkrwear" and r["material"] == "j2"
                 and r["tray"] == "cocr_polished" and r["femur_ml"] == "free" and float(r["rail_clearance_mm"]) == 0]
    meas = next(r for r in measured_rows() if r["kind"] == "measured")
    size_mm = float(next(line for line in (OUT / f"knee_micromotion{sfx}.md").read_text().splitlines()
                         if "size_contact_mm" in line).split("=")[1].split("(")[0])
    c = [float(r["pin_clearance_mm"]) for r in sweep]
    med = [float(r["ap_max_medial_um"]) for r in sweep]
    lat = [float(r["ap_max_lateral_um"]) for r in sweep]
    target = {s: (float(meas[f"ap_{s}_um"]), float(meas[f"ap_{s}_spread_um"])) for s in ("medial", "lateral")}
    c_id = identify_clearance(c, med, lat, target)
    before = next(r for r in sweep if float(r["pin_clearance_mm"]) == 0.0)
    after = run_case("j2", "cocr_polished", c_id, 0.0, size_mm=size_mm, law=law)
    rows = []
    for label, pin, am, al, ml, ie in (
            ("before: size-on-size lock", 0.0, float(before["ap_max_medial_um"]), float(before["ap_max_lateral_um"]),
             float(before["ml_range_um"]), float(before["ie_range_deg"])),
            ("after: identified pin play", c_id, after["ap_max_medial_um"], after["ap_max_lateral_um"],
             after["ml_range_um"], after["ie_range_deg"])):
        row = {"model": label, "pin_clearance_mm": pin, "ap_max_medial_um": round(am, 1), "ap_max_lateral_um": round(al, 1)}
        for s, a in (("medial", am), ("lateral", al)):
            mu, sd = float(meas[f"ap_{s}_um"]), float(meas[f"ap_{s}_spread_um"])
            row[f"error_{s}_um"] = round(a - mu, 1)
            row[f"error_{s}_spreads"] = round((a - mu) / sd, 3)
            row[f"inside_spread_{s}"] = bool(abs(a - mu) <= sd)
        row["medial_gt_lateral"] = bool(am > al)
        row["J"] = round(spread_error({"medial": am, "lateral": al}, target), 4)
        row["rms_error_um"] = round(float(np.sqrt(((am - float(meas["ap_medial_um"])) ** 2
                                                   + (al - float(meas["ap_lateral_um"])) ** 2) / 2)), 1)
        row["ml_range_um"], row["ie_range_deg"] = round(ml, 2), round(ie, 4)
        rows.append(row)
    comments = [machine_note(), f"mesh size_contact_mm = {size_mm} (as knee_micromotion.csv), J2, polished CoCr",
                f"measured: McNulty et al. via the seed, {meas['ap_medial_um']} +- {meas['ap_medial_spread_um']} um medial, "
                f"{meas['ap_lateral_um']} +- {meas['ap_lateral_spread_um']} um lateral",
                f"identified pin clearance {c_id} mm: minimum of J over the swept clearances {sorted(c)} mm "
                "(linear interpolation), then simulated",
                "the clearance is IDENTIFIED from these two means (not published for the AMK): an assumption fitted "
                "to data, not a corroboration; medial > lateral, ML and IE are not fitted",
                "assumptions: AMK dimensions (docs/geometry.md), ISO 14243-3 beyond 14 % (docs/loading.md)",
                f"friction law {law!r}: contact settings {settings_note(law)}"]
    write_tables(f"knee_lock_play{sfx}", f"AMK backside micromotion: lock play identified from the knee simulator, "
                 f"friction law {law}", rows, comments)


if __name__ == "__main__":
    argv = sys.argv[1:]
    law = option(argv, "--law", "regularised")
    if law not in LAWS:
        raise SystemExit(f"--law {law!r}: expected one of {', '.join(LAWS)}")
    main(law)
