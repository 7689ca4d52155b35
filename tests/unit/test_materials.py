"""Material kernels: elastic patch, J2 uniaxial curve and consistent tangent, Prony fit."""

from pathlib import Path

import numpy as np
import pytest

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.materials.elastic import LinearElastic
from tkrwear_cli.materials.j2 import HardeningTable, J2Plasticity
from tkrwear_cli.materials.registry import MATERIALS, make_material, materials_from_csv
from tkrwear_cli.materials.tensors import mandel, unmandel, von_mises
from tkrwear_cli.materials.viscoelastic import (Viscoelastic, fit_prony, prony_fit_error,
                                                waldman_bryant_modulus_mpa)

DATA = Path(__file__).resolve().parents[2] / "data" / "pe_materials.csv"
RNG = np.random.default_rng(20240601)
TABLE3_P = np.array([0.0, 0.03, 0.11, 0.55, 0.98, 1.09, 1.34])
TABLE3_S = np.array([12.1, 21.4, 23.8, 44.0, 92.4, 135.0, 515.0])


def table3(p):
    """Independent evaluation of Table 3: np.interp inside, last segment extrapolated."""
    p = np.asarray(p, float)
    slope = (TABLE3_S[-1] - TABLE3_S[-2]) / (TABLE3_P[-1] - TABLE3_P[-2])
    return np.where(p <= TABLE3_P[-1], np.interp(p, TABLE3_P, TABLE3_S),
                    TABLE3_S[-1] + slope * (p - TABLE3_P[-1]))


def fd_tangent(mat, eps, state, dt, h=1e-7):
    """Central finite differences of sigma with respect to each Mandel strain component."""
    n = eps.shape[0]
    T = np.zeros((n, 6, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        sp, _, _ = mat.constitutive_update(eps + e, state, dt)
        sm, _, _ = mat.constitutive_update(eps - e, state, dt)
        T[:, :, j] = (sp - sm) / (2 * h)
    return T


def uniaxial_stress_path(mat, eps11_path, dt=0.0):
    """Drive eps11 with sigma22 = sigma33 = 0 (Newton on the lateral strains, tangent block)."""
    state = mat.initial_state(1)
    lat = np.zeros(2)
    rows = []
    for e11 in eps11_path:
        for _ in range(50):
            eps = np.array([[e11, lat[0], lat[1], 0.0, 0.0, 0.0]])
            sig, C, st_new = mat.constitutive_update(eps, state, dt)
            r = sig[0, 1:3]
            if np.max(np.abs(r)) <= 1e-11 * max(1.0, abs(sig[0, 0])):
                break
            lat = lat - np.linalg.solve(C[0, 1:3, 1:3], r)
        else:
            raise AssertionError("lateral Newton did not converge")
        state = st_new
        rows.append((sig[0].copy(), state[0].copy(), eps[0].copy()))
    return rows


# ---------------------------------------------------------------- tensors
def test_mandel_roundtrip_and_contraction():
    a = RNG.normal(size=(5, 3, 3)); a = a + np.swapaxes(a, 1, 2)
    b = RNG.normal(size=(5, 3, 3)); b = b + np.swapaxes(b, 1, 2)
    assert np.allclose(unmandel(mandel(a)), a, rtol=0, atol=1e-14)
    assert np.allclose((mandel(a) * mandel(b)).sum(1), np.einsum("nij,nij->n", a, b), atol=1e-12)


def test_von_mises_uniaxial_and_shear():
    assert von_mises(np.array([7.0, 0, 0, 0, 0, 0])) == pytest.approx(7.0, rel=1e-15)
    tau = 3.0  # pure shear sigma12 = tau: q = sqrt(3) tau
    assert von_mises(np.array([0, 0, 0, 0, 0, np.sqrt(2) * tau])) == pytest.approx(np.sqrt(3) * tau)
    assert von_mises(np.array([5.0, 5.0, 5.0, 0, 0, 0])) == pytest.approx(0.0, abs=1e-14)


# ---------------------------------------------------------------- elastic
def test_elastic_patch_matches_hooke():
    m = LinearElastic()
    eps_t = RNG.normal(scale=1e-3, size=(20, 3, 3)); eps_t = 0.5 * (eps_t + np.swapaxes(eps_t, 1, 2))
    sig, C, st = m.constitutive_update(mandel(eps_t), m.initial_state(20), 0.0)
    lam = 680 * 0.46 / ((1 + 0.46) * (1 - 2 * 0.46))
    mu = 680 / (2 * 1.46)
    tr = np.trace(eps_t, axis1=1, axis2=2)
    hooke = lam * tr[:, None, None] * np.eye(3) + 2 * mu * eps_t
    assert np.allclose(unmandel(sig), hooke, rtol=1e-13, atol=1e-13)
    assert np.allclose(C, m.elastic_tangent()) and np.allclose(C[0], C[0].T)
    assert st.shape == (20, 0)


def test_elastic_uniaxial_modulus():
    rows = uniaxial_stress_path(LinearElastic(), [1e-3])
    sig, _, eps = rows[-1]
    assert sig[0] / eps[0] == pytest.approx(680.0, rel=1e-12)
    assert -eps[1] / eps[0] == pytest.approx(0.46, rel=1e-12)


@pytest.mark.parametrize("kw,param", [({"E_mpa": -1.0}, "E_mpa"), ({"nu": 0.5}, "nu")])
def test_parameter_ranges_checked(kw, param):
    with pytest.raises(TkrwearError, match=param):
        LinearElastic(**kw)
    with pytest.raises(TkrwearError, match=param):
        J2Plasticity(**kw)


# ---------------------------------------------------------------- J2
def test_hardening_table_matches_csv_and_refuses_softening():
    mats = materials_from_csv(DATA)
    assert mats["j2"] == J2Plasticity()
    assert mats["linear_elastic"] == LinearElastic()
    with pytest.raises(TkrwearError, match="yield_stress_mpa"):
        HardeningTable((0.0, 0.1), (20.0, 10.0))


def test_j2_uniaxial_curve_follows_table3():
    m = J2Plasticity()
    E = 1051.0
    p_target = np.linspace(0.0, 1.3, 66)[1:]
    # analytic uniaxial strain for a given plastic strain: eps11 = sigma_y(p) / E + p
    eps11 = table3(p_target) / E + p_target
    path = np.concatenate([np.linspace(0, 0.9 * 12.1 / E, 4)[1:], eps11])
    rows = uniaxial_stress_path(m, path)[3:]
    sig11 = np.array([r[0][0] for r in rows])
    p = np.array([r[1][6] for r in rows])
    eps_p11 = np.array([r[1][0] for r in rows])
    rel = np.max(np.abs(sig11 / table3(p_target) - 1.0))
    print(f"J2 uniaxial: max rel error of sigma11 vs Table 3 = {rel:.2e}")
    assert rel < 1e-10
    assert np.allclose(p, p_target, rtol=1e-10, atol=1e-14)
    assert np.allclose(eps_p11, p_target, rtol=1e-10, atol=1e-14)     # uniaxial: eps_p11 = p


def test_j2_large_step_equals_small_steps():
    """Radial return is exact under proportional loading: one step = many steps."""
    m = J2Plasticity()
    e_end = table3(1.2) / 1051.0 + 1.2
    one = uniaxial_stress_path(m, [e_end])[-1]
    many = uniaxial_stress_path(m, np.linspace(0, e_end, 200)[1:])[-1]
    assert one[0][0] == pytest.approx(many[0][0], rel=1e-10)
    assert one[0][0] == pytest.approx(table3(1.2), rel=1e-10)


def test_j2_unloading_is_elastic_with_slope_E():
    m = J2Plasticity()
    e_peak = table3(0.3) / 1051.0 + 0.3
    rows = uniaxial_stress_path(m, list(np.linspace(0, e_peak, 40)[1:]) + [e_peak - 0.01, e_peak - 0.02])
    (s0, st0, e0), (s1, st1, e1), (s2, st2, e2) = rows[-3:]
    assert (s0[0] - s2[0]) / (e0[0] - e2[0]) == pytest.approx(1051.0, rel=1e-10)
    assert (s0[0] - s1[0]) / (e0[0] - e1[0]) == pytest.approx(1051.0, rel=1e-10)
    assert st2[6] == st0[6]


def _j2_states():
    """Elastic, plastic within a segment, and plastic across breakpoints, general 3-D strains."""
    m = J2Plasticity()
    G = 1051.0 / (2 * 1.46)
    d = RNG.normal(size=6); d[:3] -= d[:3].mean(); d /= np.linalg.norm(d)
    vol = np.array([1, 1, 1, 0, 0, 0]) * 2e-3
    # prior plastic state p_old = 0.07 (inside segment 1)
    st_old = np.zeros((1, 7))
    n_old = RNG.normal(size=6); n_old[:3] -= n_old[:3].mean(); n_old /= np.linalg.norm(n_old)
    st_old[0, :6] = np.sqrt(1.5) * 0.07 * n_old
    st_old[0, 6] = 0.07
    cases = {}
    # trial deviatoric strain along d with magnitude chosen to give the target q_tr (MPa)
    for label, q_tr in [("elastic", 15.0), ("plastic_same_segment", 23.3 + 3 * G * 0.01),
                        ("plastic_across_breakpoints", 60.0 + 3 * G * 0.6)]:
        mag = q_tr / (2 * G * np.sqrt(1.5))
        cases[label] = (st_old[0, :6] + mag * d + vol)[None, :]
    return m, st_old, cases


@pytest.mark.parametrize("label", ["elastic", "plastic_same_segment", "plastic_across_breakpoints"])
def test_j2_consistent_tangent_vs_finite_differences(label):
    m, st_old, cases = _j2_states()
    eps = cases[label]
    sig, C, st_new = m.constitutive_update(eps, st_old, 0.0)
    dp = st_new[0, 6] - st_old[0, 6]
    if label == "elastic":
        assert dp == 0.0
    elif label == "plastic_same_segment":
        assert 0.0 < dp and st_new[0, 6] < 0.11
    else:
        assert st_new[0, 6] > 0.55       # crossed the 0.11 and 0.55 breakpoints in one step
        assert von_mises(sig)[0] == pytest.approx(table3(st_new[0, 6])[()], rel=1e-12)
    T = fd_tangent(m, eps, st_old, 0.0, h=1e-8)
    assert np.allclose(C, np.swapaxes(C, 1, 2), atol=1e-9)
    assert np.max(np.abs(C - T)) / np.max(np.abs(C)) < 1e-6


def test_j2_tangent_first_yield_within_step():
    """Step from a virgin state straight into segment 2 (p_new in [0.11, 0.55])."""
    m = J2Plasticity()
    st = m.initial_state(3)
    G = 1051.0 / 2.92
    eps = np.zeros((3, 6))
    for k, q in enumerate([30.0 + 3 * G * 0.2, 12.1 + 3 * G * 0.001, 100.0 + 3 * G * 1.0]):
        eps[k, 5] = q / (2 * G * np.sqrt(1.5))        # simple shear, Mandel component 12
    sig, C, st_new = m.constitutive_update(eps, st, 0.0)
    assert np.allclose(von_mises(sig), table3(st_new[:, 6]), rtol=1e-12)
    T = fd_tangent(m, eps, st, 0.0, h=1e-8)
    assert np.max(np.abs(C - T)) / np.max(np.abs(C)) < 1e-6


def test_j2_state_not_mutated_and_vectorised():
    m, st_old, cases = _j2_states()
    eps = np.vstack(list(cases.values()))
    st = np.repeat(st_old, 3, axis=0)
    st_copy = st.copy()
    sig, C, st_new = m.constitutive_update(eps, st, 0.0)
    assert np.array_equal(st, st_copy)
    for k in range(3):
        s1, C1, n1 = m.constitutive_update(eps[k:k + 1], st[k:k + 1], 0.0)
        assert np.array_equal(s1[0], sig[k]) and np.array_equal(n1[0], st_new[k])


# ---------------------------------------------------------------- viscoelastic
def test_waldman_bryant_values_from_errata():
    E = waldman_bryant_modulus_mpa(np.array([0.0, 5.0, 95.0]))
    assert E == pytest.approx([584.7, 347.4, 225.4], abs=0.1)


def test_prony_fit_vs_equation7():
    v = Viscoelastic.waldman_bryant()
    err_wide = prony_fit_error(v.E_inf_mpa, v.E_i_mpa, v.taus_s, 1e-2, 1e3)
    err_mid = prony_fit_error(v.E_inf_mpa, v.E_i_mpa, v.taus_s, 0.1, 100.0)
    print(f"Prony ({v.n_terms} terms) max rel error: 0.01-1000 s {err_wide:.2e}, "
          f"0.1-100 s {err_mid:.2e}; E_inst {v.E_inst_mpa:.1f} MPa, E_inf {v.E_inf_mpa:.1f} MPa")
    t = np.logspace(-1, 2, 301)
    rel = np.abs(v.relaxation_modulus_mpa(t) / waldman_bryant_modulus_mpa(t) - 1)
    assert rel.max() < 0.02 and err_wide < 0.02
    assert all(e >= 0 for e in v.E_i_mpa) and v.E_inf_mpa >= 0
    assert v.E_inst_mpa == pytest.approx(waldman_bryant_modulus_mpa(0.0), rel=0.01)


def test_fit_prony_recovers_exact_series():
    taus = np.array([0.1, 10.0, 1000.0])
    t = np.logspace(-2, 4, 200)
    E_true = 50.0 + 100 * np.exp(-t / 0.1) + 30 * np.exp(-t / 1000.0)
    E_inf, E_i = fit_prony(t, E_true, taus)
    assert E_inf == pytest.approx(50.0, rel=1e-9)
    assert E_i == pytest.approx([100.0, 0.0, 30.0], rel=1e-9, abs=1e-8)


@pytest.mark.parametrize("relax_bulk", [True, False])
@pytest.mark.parametrize("dt", [0.013, 7.0, 300.0])
def test_relaxation_step_strain_held(dt, relax_bulk):
    v = Viscoelastic.waldman_bryant(relax_bulk=relax_bulk)
    eps0 = 1e-3
    G1, K1 = 1 / 2.92, 1 / (3 * 0.08)
    # deviatoric (shear) and volumetric parts checked separately
    eps_dev = np.array([[0, 0, 0, 0, 0, np.sqrt(2) * eps0]])     # simple shear gamma/2 = eps0
    eps_vol = np.array([[eps0, eps0, eps0, 0, 0, 0]])
    eps = np.vstack([eps_dev, eps_vol])
    st = v.initial_state(2)
    sig, _, st = v.constitutive_update(eps, st, 0.0)                # instantaneous step
    times = [0.0]
    out = [sig.copy()]
    for k in range(12):
        sig, _, st = v.constitutive_update(eps, st, dt)
        times.append((k + 1) * dt)
        out.append(sig.copy())
    t = np.array(times)
    out = np.array(out)
    Et = v.relaxation_modulus_mpa(t)
    tau12 = out[:, 0, 5] / np.sqrt(2)
    assert np.allclose(tau12 / (2 * G1 * eps0), Et, rtol=1e-10, atol=0)
    p = out[:, 1, 0]
    expected_p = 3 * K1 * eps0 * (Et if relax_bulk else v.E_inst_mpa)
    assert np.allclose(p, expected_p, rtol=1e-10, atol=0)


def test_ramp_exact_for_any_dt_and_tangent():
    """Constant strain rate r: sigma(t)/r = E_inf t + sum E_i tau_i (1 - exp(-t/tau_i))."""
    v = Viscoelastic.waldman_bryant()
    r = 1e-3
    T_end = 20.0
    tau = np.array(v.taus_s)
    exact = r * (v.E_inf_mpa * T_end + np.sum(np.array(v.E_i_mpa) * tau * (1 - np.exp(-T_end / tau))))
    G1, K1 = 1 / 2.92, 1 / 0.24
    C1_11 = K1 + 4 * G1 / 3          # uniaxial-strain stiffness per unit E
    for n_steps in (1, 3, 40):
        st = v.initial_state(1)
        dt = T_end / n_steps
        for k in range(n_steps):
            eps = np.array([[r * (k + 1) * dt, 0, 0, 0, 0, 0]])
            st_prev = st.copy()
            sig, C, st = v.constitutive_update(eps, st, dt)
        assert sig[0, 0] / C1_11 == pytest.approx(exact, rel=1e-10)
    T = fd_tangent(v, eps, st_prev, dt, h=1e-6)
    assert np.max(np.abs(C - T)) / np.max(np.abs(C)) < 1e-8


def test_viscoelastic_state_not_mutated_and_E_inst_option():
    v = Viscoelastic.waldman_bryant(E_inst_mpa=680.0)
    v0 = Viscoelastic.waldman_bryant()
    assert v.E_inst_mpa == pytest.approx(680.0, rel=1e-12)
    t = np.array([1.0, 50.0])
    assert v.relaxation_modulus_mpa(t) / 680.0 == pytest.approx(
        v0.relaxation_modulus_mpa(t) / v0.E_inst_mpa, rel=1e-12)
    st = RNG.normal(size=(4, v.n_state))
    st_copy = st.copy()
    v.constitutive_update(RNG.normal(scale=1e-3, size=(4, 6)), st, 0.5)
    assert np.array_equal(st, st_copy)
    with pytest.raises(TkrwearError, match="taus_s"):
        Viscoelastic(E_inf_mpa=10.0, E_i_mpa=(5.0,), taus_s=(-1.0,))


# ---------------------------------------------------------------- registry
def test_registry():
    assert set(MATERIALS) == {"linear_elastic", "viscoelastic", "j2"}
    assert make_material("linear_elastic", E_mpa=500.0).E_mpa == 500.0
    assert make_material("j2") == J2Plasticity()
    assert make_material("viscoelastic").name == "viscoelastic"
    with pytest.raises(TkrwearError, match="unknown material"):
        make_material("hyperelastic")
    with pytest.raises(TkrwearError, match="bad parameters"):
        make_material("j2", E=3.0)
