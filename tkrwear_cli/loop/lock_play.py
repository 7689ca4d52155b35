"""Identify an unpublished lock play from measured AP micromotion (the micromotion loop).

The objective is the spread-normalised squared error of the two condyles,

    J(c) = sum_side ((AP_side(c) - mean_side) / spread_side)^2     (dimensionless)

with AP_side(c) (um) interpolated linearly between simulated clearances c (mm). Used by
``benchmarks/knee_lock_play.py``; pure functions of their arguments.
"""

from __future__ import annotations

import numpy as np

from tkrwear_cli.errors import TkrwearError

SIDES = ("medial", "lateral")


def spread_error(ap_um: dict, measured: dict) -> float:
    """J for one model: ``ap_um[side]`` (um) against ``measured[side] = (mean_um, spread_um)``."""
    return float(sum(((ap_um[s] - measured[s][0]) / measured[s][1]) ** 2 for s in SIDES))


def identify_clearance(clearance_mm, ap_medial_um, ap_lateral_um, measured: dict, step_mm: float = 0.005) -> float:
    """The clearance (mm) that minimises J on the piecewise-linear sweep, on a ``step_mm`` grid.

    Parameters
    ----------
    clearance_mm : simulated clearances (mm), at least two, distinct.
    ap_medial_um, ap_lateral_um : the model's max AP micromotion at them (um).
    measured : ``{"medial": (mean_um, spread_um), "lateral": (...)}``, spreads > 0.
    """
    c = np.asarray(clearance_mm, float)
    m, lat = np.asarray(ap_medial_um, float), np.asarray(ap_lateral_um, float)
    if c.ndim != 1 or c.size < 2 or len(np.unique(c)) != c.size or m.shape != c.shape or lat.shape != c.shape:
        raise TkrwearError("identify_clearance: expected >= 2 distinct clearances with one AP value per side each")
    if any(measured[s][1] <= 0 for s in SIDES):
        raise TkrwearError("identify_clearance: measured spreads must be > 0 um")
    order = np.argsort(c)
    c, m, lat = c[order], m[order], lat[order]
    grid = np.arange(c[0], c[-1] + 0.5 * step_mm, step_mm)
    j = [spread_error({"medial": np.interp(g, c, m), "lateral": np.interp(g, c, lat)}, measured) for g in grid]
    return float(np.round(grid[int(np.argmin(j))], 9))
