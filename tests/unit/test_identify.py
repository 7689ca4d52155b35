"""Archard-factor identification (tkrwear_cli.wear.identify), seed 3.4.1 / Figure 20."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.wear import SurfaceFrames, archard_k, square_pin_mesh
from tkrwear_cli.wear.frames import nodal_areas
from tkrwear_cli.wear.identify import (K_START_MM3_PER_NM, STEP_FRACTION, VOLUME_TOL, archard_depth_mm,
                                       identify_k)


def test_seed_constants():
    assert (K_START_MM3_PER_NM, STEP_FRACTION, VOLUME_TOL) == (2e-7, 0.10, 0.015)


# ---------------------------------------------------------------- eq. (8)

def test_archard_depth_units():
    # k = 1e-7 mm^3/(N m) = 1e-10 mm^3/(N mm); sum p S = 1000 MPa mm per cycle; 5e5 cycles -> 0.05 mm
    d = archard_depth_mm(1e-7, np.array([1000.0, 0.0, 250.0]), 5e5)
    np.testing.assert_allclose(d, [0.05, 0.0, 0.0125], rtol=1e-12)


def test_archard_depth_inverts_eq10():
    """sum(depth NA) with k from archard_k (eq. 10) gives back the volume."""
    pts, tri = square_pin_mesh(6.0, 7)
    na = nodal_areas(pts, tri)
    rng = np.random.default_rng(3)
    F, n = 20, len(na)
    frames = SurfaceFrames(rng.uniform(0, 20, (F, n)), rng.normal(0, 0.3, (F, n, 2)), na)
    k = archard_k(4.2, frames, 5e5)
    d = archard_depth_mm(k, frames.ps_mpa_mm().sum(axis=0), 5e5)
    assert float(d @ na) == pytest.approx(4.2, rel=1e-12)


@pytest.mark.parametrize("args", [(-1e-7, [1.0], 1.0), (1e-7, [-1.0], 1.0), (1e-7, [1.0], -1.0),
                                  (1e-7, [[1.0]], 1.0), (1e-7, [np.nan], 1.0)])
def test_archard_depth_refuses_bad_input(args):
    with pytest.raises(TkrwearError):
        archard_depth_mm(*args)


# ---------------------------------------------------------------- Figure 20

def _counting(f):
    calls = []

    def g(k):
        calls.append(k)
        return f(k)

    return g, calls


def test_linear_from_below_steps_up_by_10_percent_then_interpolates():
    c = 2.5e7  # mm^3 per mm^3/(N m)
    target = c * 3.0e-7  # true k = 1.5 x the start
    f, calls = _counting(lambda k: c * k)
    k, v, hist = identify_k(f, target)
    assert abs(v - target) <= 0.015 * target
    assert k == pytest.approx(3.0e-7, rel=1e-12)  # a linear predictor is interpolated exactly
    ks = [h[0] for h in hist]
    assert ks[0] == 2e-7
    steps = ks[1:-1]
    # bracketing phase: +10 % each step until a prediction lies above the target
    assert all(b / a == pytest.approx(1.1, rel=1e-12) for a, b in zip(ks[:-2], steps))
    assert c * ks[-2] > target > c * ks[-3]
    assert len(hist) == len(calls) == 7  # 2e-7 x 1.1^5 = 3.22e-7 brackets, then one interpolation


def test_linear_from_above_steps_down_by_10_percent():
    c = 2.5e7
    target = c * 1.2e-7
    k, v, hist = identify_k(lambda k: c * k, target)
    ks = [h[0] for h in hist]
    assert all(b / a == pytest.approx(0.9, rel=1e-12) for a, b in zip(ks[:-2], ks[1:-1]))
    assert c * ks[-2] < target < c * ks[-3]
    assert abs(v - target) <= 0.015 * target and k == pytest.approx(1.2e-7, rel=1e-12)
    assert len(hist) <= 8


def test_start_within_tolerance_stops_at_once():
    k, v, hist = identify_k(lambda k: 1e7 * k, 1e7 * 2.02e-7)
    assert hist == [(2e-7, 2.0)] and k == 2e-7


@pytest.mark.parametrize("target, k_start", [(8.0, 2e-7), (2.0, 2e-7), (6.0, 1e-6)])
def test_saturating_predictor_converges(target, k_start):
    vmax, k0 = 10.0, 2e-7

    def vol(k):
        return vmax * (1 - math.exp(-k / k0))

    k, v, hist = identify_k(vol, target, k_start=k_start)
    assert abs(v - target) <= 0.015 * target
    assert vol(k) == v
    assert len(hist) < 20
    k_true = -k0 * math.log(1 - target / vmax)
    assert k == pytest.approx(k_true, rel=0.1)


def test_cubic_predictor_converges_and_keeps_the_closest_bracket():
    k, v, hist = identify_k(lambda k: 1e21 * k**3, 25.0, tol=1e-4)
    assert abs(v - 25.0) <= 1e-4 * 25.0
    # after bracketing, every interpolated k lies strictly inside the current bracket
    vs = np.array([h[1] for h in hist])
    first_above = int(np.flatnonzero(vs > 25.0)[0]) if vs[0] < 25 else int(np.flatnonzero(vs < 25.0)[0])
    lo, hi = -np.inf, np.inf
    for kk, vv in hist[:first_above + 1]:
        if vv < 25.0:
            lo = max(lo, kk)
        else:
            hi = min(hi, kk)
    for kk, vv in hist[first_above + 1:]:
        assert lo < kk < hi
        if vv < 25.0:
            lo = kk
        else:
            hi = kk


@pytest.mark.parametrize("target", [0.0, -1.0, float("nan")])
def test_non_positive_target_refused(target):
    with pytest.raises(TkrwearError, match="target_mm3"):
        identify_k(lambda k: k, target)


@pytest.mark.parametrize("kw, msg", [({"k_start": 0.0}, "k_start"), ({"tol": 0.0}, "tol"),
                                     ({"tol": 1.5}, "tol"), ({"max_iter": 0}, "max_iter")])
def test_bad_settings_refused(kw, msg):
    with pytest.raises(TkrwearError, match=msg):
        identify_k(lambda k: k, 1.0, **kw)


def test_no_convergence_reports_history():
    with pytest.raises(TkrwearError, match=r"after 5 predictions; history: k=2e-07 V=0"):
        identify_k(lambda k: 0.0, 1.0, max_iter=5)


@pytest.mark.parametrize("bad", [float("nan"), -1.0, "x"])
def test_bad_prediction_refused(bad):
    with pytest.raises(TkrwearError, match="predicted_volume"):
        identify_k(lambda k: bad, 1.0)


def test_flat_predictor_in_bracket_refused():
    # steps up from below into a jump: above and below the target share no slope
    with pytest.raises(TkrwearError):
        identify_k(lambda k: 0.0 if k < 2.5e-7 else 10.0, 5.0, max_iter=50)


# ---------------------------------------------------------------- with the worn mesh

def test_identify_on_worn_box_matches_eq10(tmp_path):
    """Figure 20 with the mesh volume loss of the worn geometry as the predictor.

    On a flat face the worn-mesh volume is sum(depth NA), exactly linear in k, so the
    identified k equals eq. (10)'s closed form.
    """
    from test_geometry_update import BOTTOM, TOP, _box, _gauss

    from tkrwear_cli.wear.geometry_update import read_tagged_msh, surface_normals, volume_lost_mm3, worn_mesh

    m = read_tagged_msh(_box(tmp_path / "box.msh"))
    tri, s = m.triangles(TOP), m.nodes(TOP)
    n = surface_normals(m.points, tri, m.tets)[s]
    na = nodal_areas(m.points, tri)[s]
    ps = 4000.0 * _gauss(m.points[s, :2], (5.0, 4.0), 1.0, 2.0)  # sum p S per cycle, MPa mm
    cycles, target = 5e5, 6.0  # 9.42 mm^3 at the start k

    def predicted(k):
        new = worn_mesh(m.points, m.tets, s, archard_depth_mm(k, ps, cycles), n, m.nodes(BOTTOM))
        return volume_lost_mm3(m.points, new, m.tets)

    k, v, hist = identify_k(predicted, target)
    k_eq10 = target / (cycles * float(ps @ na)) * 1000.0
    assert abs(v - target) <= 0.015 * target
    assert k == pytest.approx(k_eq10, rel=1e-9)
    assert len(hist) == 7  # start, 5 steps (5.56 < 6 brackets), one interpolation
