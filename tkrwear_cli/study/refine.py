"""``sweep --refine N``: N more cases near the response surface's optimum (pure).

A Latin hypercube of N points in the box x* +- h around the predicted minimum x*, with
h = max(2 SD of x* over the coefficient draws, 10 % of the sampled range) per key, clipped to
the study's range (grid min..max or the LHS range), values rounded as the LHS's. One round of
this is Bayesian-optimisation style exploitation only (assumption: the quadratic's minimum is
where more cases pay most); the refit uses every case.
"""

from __future__ import annotations

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.study.cases import lhs_points, round_sig


def study_range(study, key: str) -> tuple[float, float]:
    if study.lhs is not None and key in study.lhs.ranges:
        return tuple(map(float, study.lhs.ranges[key]))
    if study.grid is not None and key in study.grid.values:
        vals = [float(v) for v in study.grid.values[key]]
        return min(vals), max(vals)
    raise TkrwearError(f"--refine: {key} is not a [grid] or [lhs] key of study {study.name}")


def refine_points(study, surface: dict | None, n: int, seed: int = 1) -> list[dict]:
    """``n`` settings near the optimum of ``surface`` (``compare``'s ``response_surface``).

    Raises
    ------
    TkrwearError
        No fitted surface (too few cases, a categorical setting varies, ...).
    """
    if not surface or not surface.get("optimum"):
        why = (surface or {}).get("skipped", "no response surface")
        raise TkrwearError(f"--refine {n}: nothing to refine around ({why})")
    o = surface["optimum"]
    sd = o.get("settings_sd") or {}
    box = {}
    for k, x in o["settings"].items():
        lo, hi = study_range(study, k)
        h = max(2.0 * sd.get(k, 0.0), 0.1 * (hi - lo))
        a, b = max(lo, x - h), min(hi, x + h)
        box[k] = (a, b) if b > a else (lo, hi)
    return lhs_points(box, n, seed) if n >= 2 else [{k: round_sig(float(x)) for k, x in o["settings"].items()}]
