"""Suggest the simulator test that would separate ambiguous candidates.

Each candidate of an ambiguous group is a fitted model (:class:`tkrwear_cli.loop.models.FittedStack`)
that explains the measured data equally well. Under a test condition :math:`c` (a kinematic or
load change, a different measurement, more cycles) each predicts volumes :math:`V_{a,j}` for the
condition's intervals :math:`j`, given the wear model's own prediction there. Their separation in
units of the measured scatter is

.. math:: S_{ab}(c) = \\sqrt{\\sum_j \\left(\\frac{V_{a,j} - V_{b,j}}{\\sigma_j}\\right)^2},
          \\qquad \\sigma_j = s_{rel}\\, \\bar V^{meas}_s,

with :math:`s_{rel}` the pooled relative SE of a measured interval mean
(:func:`tkrwear_cli.loop.band.relative_se_of_interval_mean`) and :math:`\\bar V^{meas}_s` the mean
measured interval volume of the surface. A condition separates the group when the smallest
pairwise :math:`S` is large (:math:`S > 2`: the candidates land more than two SEs apart); the
conditions are ranked by it.

Built-in conditions (:data:`BUILTIN_KINEMATIC`, which the ``diagnose`` stage simulates on the
run's model, plus the measurement and duration conditions built here): IE rotation x2, axial
load x0.6, AP displacement x1.5, dimensional measurement (CMM) of the inserts, a loaded soak
control (weighed, no wear), and the cycles beyond the measured range.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from tkrwear_cli.loop.band import relative_se_of_interval_mean
from tkrwear_cli.loop.predictions import LoopData

#: condition name -> (config overrides, what the lab would run)
BUILTIN_KINEMATIC = {
    "ie_x2": (["gait.ie_rotation_scale=2.0"], "the ISO gait with the IE rotation doubled"),
    "load_x0.6": (["gait.axial_force_scale=0.6"], "the ISO gait with the axial force x 0.6"),
    "ap_x1.5": (["gait.ap_displacement_scale=1.5"], "the ISO gait with the AP displacement x 1.5"),
}
SEPARATES = 2.0


def measurement_conditions(rows: LoopData, base: np.ndarray) -> dict:
    """The measured intervals under another measurement: ``{name: (targets, base, description)}``."""
    out = {}
    for kind, desc in (("dimensional", "measure the inserts dimensionally (CMM or micro-CT) beside weighing"),
                       ("gravimetric", "weigh the inserts (with load-soak compensation)")):
        if np.all(rows.measurement == kind):
            continue
        t = dataclasses.replace(rows, measurement=np.full(rows.n_rows, kind))
        out[f"{kind}_measurement"] = (t, base.copy(), desc)
    soak = dataclasses.replace(rows, measurement=np.full(rows.n_rows, "gravimetric"))
    out["loaded_soak_control"] = (soak, np.full(rows.n_rows, 1e-12),
                                  "a loaded soak control insert (loaded, not articulating), weighed like the others")
    return out


def rank_conditions(rows: LoopData, candidates: dict, conditions: dict) -> list[dict]:
    """Rank test conditions by how far apart the candidates' predictions land.

    Parameters
    ----------
    rows : LoopData
        The measured rows (for the scatter and the surfaces' mean volumes).
    candidates : dict
        name -> fitted model ``f(rows, base) -> volumes``.
    conditions : dict
        name -> (target rows, the wear model's volumes for them, description).

    Returns
    -------
    list of dict, best first: condition, description, ``min_separation`` (smallest pairwise S),
    ``separations`` per pair, ``separates`` (min S > 2), and each candidate's total predicted volume.
    """
    s_rel = relative_se_of_interval_mean(rows)
    level = {s: float(np.mean(rows.measured_mm3[rows.surface == s])) for s in np.unique(rows.surface)}
    out = []
    for cname, (targets, tbase, desc) in conditions.items():
        sigma = np.array([s_rel * level.get(s, np.nan) for s in targets.surface])
        pv = {n: f(targets, tbase) for n, f in candidates.items()}
        seps = {}
        for a, b in itertools.combinations(sorted(pv), 2):
            seps[f"{a} vs {b}"] = float(np.sqrt(np.nansum(((pv[a] - pv[b]) / sigma) ** 2)))
        mn = min(seps.values()) if seps else 0.0
        out.append({"condition": cname, "description": desc, "min_separation": mn, "separations": seps,
                    "separates": bool(mn > SEPARATES),
                    "predicted_total_mm3": {n: float(np.sum(v)) for n, v in pv.items()},
                    "n_intervals": int(targets.n_rows)})
    out.sort(key=lambda r: -r["min_separation"])
    return out
