"""The extrapolation of ``benchmarks/knee_mesh_convergence.py`` (``richardson``): order and h -> 0 value of three
sizes with unequal ratios, and the refusals (not monotone, growing differences). No FE run."""

import math
import sys

import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import knee_mesh_convergence as kmc  # noqa: E402


@pytest.mark.parametrize("f0, C, p", [(120.0, 8.0, 1.0), (474.0, -30.0, 2.0), (0.5, 0.02, 0.7)])
def test_richardson_recovers_order_and_limit(f0, C, p):
    h = [2.5, 1.8, 1.3]  # ratios 1.39, 1.38: not constant
    r = kmc.richardson(h, [f0 + C * x ** p for x in h])
    assert r["status"] == "monotone"
    assert r["order"] == pytest.approx(p, rel=1e-9)
    assert r["f0"] == pytest.approx(f0, rel=1e-9)


def test_richardson_refuses_sign_change_and_growth():
    assert kmc.richardson([2.5, 1.8, 1.3], [10.0, 11.0, 10.5])["status"] == "not monotone"
    growing = kmc.richardson([2.5, 1.8, 1.3], [10.0, 10.1, 10.6])  # differences grow as h falls
    assert growing["status"] == "differences do not shrink (p < 0.05)"
    assert math.isnan(growing["f0"])


def test_mesh_level_matches_the_config_sizes():
    assert kmc.mesh_level(0.889) == "medium"
    assert kmc.mesh_level(1.397) == "low"
    assert kmc.mesh_level(1.3) == ""
