"""Rigid-body pressure-overclosure laws and the sphere-on-surface solver."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad

from tkrwear_cli.contact.rigid_body import (PRESSURE_MODELS, make_pressure_model,
                                            solve_rigid_body, table4_from_csv)
from tkrwear_cli.errors import TkrwearError

DATA = Path(__file__).resolve().parents[2] / "data" / "pressure_overclosure_rigid_body.csv"
K_EF = (1 - 0.46) * 680.0 / ((1 + 0.46) * (1 - 2 * 0.46))   # eq. (1) modulus, MPa


def test_ef_formula_exact():
    law = make_pressure_model("rigid_linear_ef")
    hand = (1 - 0.46) * 680 / ((1 + 0.46) * (1 - 2 * 0.46)) * 0.1 / 10.0
    assert law.pressure(0.1, 10.0) == pytest.approx(hand, rel=1e-14)
    assert law.pressure(-0.1, 10.0) == 0.0
    assert make_pressure_model("rigid_linear_ef", E_mpa=1000.0).pressure(0.1, 10.0) == \
        pytest.approx(hand * 1000 / 680, rel=1e-14)


def test_tables_reproduce_csv_points():
    laws = table4_from_csv(DATA)
    lines = [ln for ln in DATA.read_text().splitlines() if ln and not ln.startswith("#")]
    header = lines[0].split(",")
    vals = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    raw = {name: vals[:, k] for k, name in enumerate(header)}
    for key, col in [("halloran", "halloran_mpa"), ("j2rb", "j2rb_mpa"), ("hybrid", "hybrid_mpa")]:
        reg = make_pressure_model(f"rigid_{key}")
        assert reg == laws[f"rigid_{key}"]
        d = raw["overclosure_mm"][2:]
        assert np.array_equal(reg.pressure(d), raw[col][2:])
        assert reg.pressure(0.0) == 0.0                              # p(0) = 0 ...
        assert reg.pressure(1e-12) == pytest.approx(raw[col][1], abs=1e-9)   # ... p(0+) row 2
        mid = 0.5 * (d[3] + d[4])
        assert reg.pressure(mid) == pytest.approx(0.5 * (raw[col][5] + raw[col][6]), rel=1e-14)


def test_j2rb_first_contact_step_and_extrapolation():
    law = make_pressure_model("rigid_j2rb")
    assert law.pressure(0.0) == 0.0 and law.pressure(1e-9) == pytest.approx(12.1, rel=1e-6)
    slope = (303.52 - 96.29) / 2.0
    assert law.pressure(11.0) == pytest.approx(303.52 + slope, rel=1e-14)


def test_hybrid_equals_halloran_below_3mm_and_j2rb_at_high_points():
    hy, ha, j2 = (make_pressure_model(n) for n in ("rigid_hybrid", "rigid_halloran", "rigid_j2rb"))
    d = np.linspace(0.0, 3.0, 3001)
    assert np.array_equal(hy.pressure(d), ha.pressure(d))
    d_hi = np.array([5.0, 6.5, 8.0, 9.0, 10.0, 12.0])
    assert np.allclose(hy.pressure(d_hi), j2.pressure(d_hi), rtol=1e-14)
    assert np.all(np.diff(hy.pressure(np.linspace(0, 12, 2401))) >= 0)   # monotone


def _sphere_ef_force(delta, R, h):
    """Exact EF force on a flat for a true sphere: (2 pi K / h) int_0^a (delta - R + sqrt(R^2-r^2)) r dr."""
    a2 = 2 * R * delta - delta ** 2
    return 2 * np.pi * K_EF / h * ((delta - R) * a2 / 2 + (R ** 3 - (R * R - a2) ** 1.5) / 3)


@pytest.mark.parametrize("load", [225.0, 665.0])
def test_linear_ef_flat_analytic(load):
    R, h = 35.0, 10.0
    res = solve_rigid_body("rigid_linear_ef", R, "flat", thickness_mm=h, load_n=load,
                           grid_step_mm=0.01)
    delta_par = np.sqrt(load * h / (np.pi * K_EF * R))           # paraboloid: F = pi K R d^2 / h
    a_par = np.sqrt(2 * R * delta_par)
    assert res.indentation_mm == pytest.approx(delta_par, rel=5e-3)
    assert res.contact_radius_mm == pytest.approx(a_par, rel=5e-3)
    assert res.max_pressure_mpa == pytest.approx(K_EF * delta_par / h, rel=5e-3)
    assert res.mean_pressure_mpa == pytest.approx(load / (np.pi * a_par ** 2), rel=5e-3)
    # against the exact sphere (no paraboloid approximation): only the grid error remains
    assert _sphere_ef_force(res.indentation_mm, R, h) == pytest.approx(load, rel=1e-4)
    assert res.reaction_force_n == pytest.approx(load, rel=1e-9)


def test_linear_ef_cup_against_quadrature():
    R, Rc, h0, load = 35.0, 40.0, 10.0, 665.0
    res = solve_rigid_body("rigid_linear_ef", R, "cup", cup_radius_mm=Rc, thickness_mm=h0,
                           load_n=load, grid_step_mm=0.02)
    d = res.indentation_mm

    def integrand(r):       # vertical force density 2 pi r p(r) for the independent geometry
        zs = Rc - np.sqrt(Rc ** 2 - r ** 2)
        zb = R - d - np.sqrt(R ** 2 - r ** 2)
        return 2 * np.pi * r * K_EF * max(zs - zb, 0.0) / (h0 + zs)

    from scipy.optimize import brentq
    a = brentq(lambda r: (Rc - np.sqrt(Rc ** 2 - r ** 2)) - (R - d - np.sqrt(R ** 2 - r ** 2)),
               0.0, 0.999 * R)
    F_quad, _ = quad(integrand, 0.0, a, epsabs=0, epsrel=1e-12)
    assert F_quad == pytest.approx(load, rel=1e-3)
    assert res.contact_radius_mm == pytest.approx(a, rel=5e-3)
    # paraboloid with the effective radius 1/(1/R - 1/Rc) as a rough independent check
    Rstar = 1 / (1 / R - 1 / Rc)
    assert d == pytest.approx(np.sqrt(load * h0 / (np.pi * K_EF * Rstar)), rel=0.03)


@pytest.mark.parametrize("model", sorted(PRESSURE_MODELS))
@pytest.mark.parametrize("surface", ["flat", "cup"])
@pytest.mark.parametrize("load", [225.0, 665.0])
def test_equilibrium_all_models(model, surface, load):
    res = solve_rigid_body(model, 35.0, surface, cup_radius_mm=40.0, thickness_mm=10.0,
                           load_n=load, grid_step_mm=0.05)
    assert abs(res.reaction_force_n - load) <= 1e-9 * load
    s2 = 0.05 ** 2
    assert np.sum(res.pressure_mpa) * s2 == pytest.approx(load, rel=1e-9)   # sum p n_z dA = sum p s^2
    assert res.max_pressure_mpa == res.pressure_mpa.max()
    assert res.mean_pressure_mpa <= res.max_pressure_mpa
    law = make_pressure_model(model)
    inside = res.overclosure_mm > 0
    if model != "rigid_j2rb":      # nodal pressures follow the law (J2-RB: see the riser test)
        h = 10.0 + (40.0 - np.sqrt(40.0 ** 2 - (res.x_mm[None, :] ** 2 + res.y_mm[:, None] ** 2))
                    if surface == "cup" else 0.0)
        h = np.broadcast_to(h, res.pressure_mpa.shape)
        assert np.allclose(res.pressure_mpa[inside], law.pressure(res.overclosure_mm[inside],
                                                                  h[inside]), rtol=1e-12)


def test_hybrid_solution_equals_halloran_when_overclosure_below_3mm():
    a = solve_rigid_body("rigid_hybrid", 35.0, "flat", thickness_mm=10.0, load_n=665.0)
    b = solve_rigid_body("rigid_halloran", 35.0, "flat", thickness_mm=10.0, load_n=665.0)
    assert a.indentation_mm < 3.0
    assert a.indentation_mm == b.indentation_mm
    assert np.array_equal(a.pressure_mpa, b.pressure_mpa)


def test_j2rb_riser_balanced_by_first_contact_nodes():
    """A load below 12.1 MPa x one cell: only the first-contact nodes carry it, p in [0, 12.1]."""
    s = 0.5
    load = 0.5 * 12.1 * 4 * s * s        # half of the first riser (4 symmetric centre cells)
    res = solve_rigid_body("rigid_j2rb", 35.0, "flat", thickness_mm=10.0, load_n=load,
                           grid_step_mm=s)
    assert res.reaction_force_n == pytest.approx(load, rel=1e-12)
    assert np.count_nonzero(res.pressure_mpa) == 4
    assert res.max_pressure_mpa == pytest.approx(0.5 * 12.1, rel=1e-9)
    assert res.contact_area_mm2 == pytest.approx(4 * s * s, rel=1e-9)


def test_bad_inputs():
    with pytest.raises(TkrwearError, match="unknown rigid-body model"):
        solve_rigid_body("rigid_hertz", 35.0)
    with pytest.raises(TkrwearError, match="cup_radius_mm"):
        solve_rigid_body("rigid_halloran", 35.0, "cup", cup_radius_mm=30.0)
    with pytest.raises(TkrwearError, match="load_n"):
        solve_rigid_body("rigid_halloran", 35.0, load_n=-1.0)
    with pytest.raises(TkrwearError, match="nu"):
        make_pressure_model("rigid_linear_ef", nu=0.5)
