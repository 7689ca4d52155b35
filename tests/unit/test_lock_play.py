"""Lock-play identification from AP micromotion (tkrwear_cli.loop.lock_play)."""

import numpy as np
import pytest

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.loop.lock_play import identify_clearance, spread_error

MEASURED = {"medial": (510.0, 275.0), "lateral": (345.0, 190.0)}  # McNulty et al. via the seed (um)


def test_spread_error_is_the_normalised_squared_distance():
    assert spread_error({"medial": 510.0, "lateral": 345.0}, MEASURED) == 0.0
    assert spread_error({"medial": 510.0 + 275.0, "lateral": 345.0 - 2 * 190.0}, MEASURED) == pytest.approx(5.0, rel=1e-15)


def test_identified_clearance_is_the_minimiser_of_the_quadratic_on_linear_sweeps():
    # AP linear in c: J is a quadratic with minimiser c* = -sum b (a - mu) / s^2 / sum b^2 / s^2
    a = {"medial": 140.0, "lateral": 105.0}
    b = {"medial": 1000.0, "lateral": 950.0}
    c = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    num = sum(b[s] * (a[s] - MEASURED[s][0]) / MEASURED[s][1] ** 2 for s in a)
    den = sum(b[s] ** 2 / MEASURED[s][1] ** 2 for s in a)
    c_star = -num / den
    got = identify_clearance(c, a["medial"] + b["medial"] * c, a["lateral"] + b["lateral"] * c, MEASURED, step_mm=1e-4)
    assert got == pytest.approx(c_star, abs=0.6e-4)
    # order of the sweep does not matter
    rev = identify_clearance(c[::-1], (a["medial"] + b["medial"] * c)[::-1], (a["lateral"] + b["lateral"] * c)[::-1],
                             MEASURED, step_mm=1e-4)
    assert rev == got


def test_the_micromotion_sweep_gives_034_mm():
    # J2, polished CoCr, h 2.5 mm, femur ML free: benchmarks/out/knee_micromotion.md pin sweep (model output)
    c = [0.0, 0.1, 0.2, 0.3, 0.4]
    med = [126.0, 144.0, 259.8, 375.1, 510.6]
    lat = [86.31, 104.4, 218.2, 333.3, 467.0]
    assert identify_clearance(c, med, lat, MEASURED) == pytest.approx(0.34, abs=1e-9)


@pytest.mark.parametrize("args", [
    ([0.1], [1.0], [1.0], MEASURED),
    ([0.1, 0.1], [1.0, 2.0], [1.0, 2.0], MEASURED),
    ([0.0, 0.1], [1.0], [1.0, 2.0], MEASURED),
    ([0.0, 0.1], [1.0, 2.0], [1.0, 2.0], {"medial": (510.0, 0.0), "lateral": (345.0, 190.0)}),
])
def test_bad_sweeps_are_refused(args):
    with pytest.raises(TkrwearError):
        identify_clearance(*args)
