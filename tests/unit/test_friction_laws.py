"""Friction laws (contact/friction.py): the return map against hand-computed answers, its UFL twin
against its NumPy twin, the FrictionState adapter's commit / Uzawa / revert, and Mindlin's formulas."""

import math

import dolfinx_solver  # noqa: F401
import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI

from tkrwear_cli.contact import mindlin
from tkrwear_cli.contact.friction import FRICTION_LAWS, ReturnMapCoulomb, make_contact_law
from tkrwear_cli.contact.penalty import PenaltyCoulomb

N = np.array([[0.0, 0.0, 1.0]])


def test_return_map_sticks_inside_the_cone_and_returns_radially_outside():
    law = ReturnMapCoulomb(k_n=1000.0, mu=0.5, k_t=200.0)
    p = np.array([10.0])  # mu p = 5 MPa
    # stick: trial = t_old - k_t ds = (1, 0, 0) - 200 * (-0.01, 0, 0) = (3, 0, 0), |3| < 5
    t = law.friction_np(p, np.array([[-0.01, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]), N)
    assert np.allclose(t, [[3.0, 0.0, 0.0]])
    # slip: trial (3, 4, 0) + (0, 4, 0) -> |(3, 8)| = 8.54 > 5: radial return to 5 along the trial
    t = law.friction_np(p, np.array([[0.0, -0.02, 0.0]]), np.array([[3.0, 4.0, 0.0]]), N)
    assert np.allclose(t, 5.0 * np.array([[3.0, 8.0, 0.0]]) / math.hypot(3, 8))
    # the committed traction is projected on the current tangent plane: its normal part drops out
    t = law.friction_np(p, np.zeros((1, 3)), np.array([[1.0, 0.0, 2.0]]), N)
    assert np.allclose(t, [[1.0, 0.0, 0.0]])
    # no pressure: no friction
    assert np.allclose(law.friction_np(np.zeros(1), np.array([[1e-3, 0, 0]]), np.array([[1.0, 0, 0]]), N), 0.0)


def test_regularised_law_never_sticks_where_the_return_map_does():
    """The regularised law needs slip for any traction: |t| = mu p s / sqrt(s^2 + eps^2)."""
    reg = PenaltyCoulomb(1000.0, 0.5, 1e-3)
    s = np.array([[1e-3, 0.0, 0.0]])
    assert np.linalg.norm(reg.friction_np(np.array([10.0]), s)) == pytest.approx(5.0 / math.sqrt(2))
    assert not reg.has_state and ReturnMapCoulomb(1.0, 0.1, 1.0).has_state


def test_registry_builds_each_named_law_and_refuses_others():
    assert set(FRICTION_LAWS) == {"regularised", "return_map"}
    assert isinstance(make_contact_law("regularised", k_n=1.0, mu=0.1, eps_slip_mm=1e-3), PenaltyCoulomb)
    assert isinstance(make_contact_law("return_map", k_n=1.0, mu=0.1, eps_slip_mm=1e-3, k_t=2.0), ReturnMapCoulomb)
    with pytest.raises(ValueError, match="expected one of regularised, return_map"):
        make_contact_law("coulomb", k_n=1.0, mu=0.1, eps_slip_mm=1e-3)


def _cube():
    from tkrwear_cli.fem.friction_state import FrictionState

    msh = mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2)
    fdim = 2
    top = mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[2], 1.0))
    ft = mesh.meshtags(msh, fdim, top, np.full(len(top), 7, dtype=np.int32))
    V1 = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    return msh, V1, FrictionState(V1, ft, [7])


def test_ufl_twin_equals_numpy_twin_at_the_vertices_and_state_commits_reverts():
    """The UFL law interpolated at the vertices (what FrictionState commits) equals the NumPy law."""
    msh, V1, st = _cube()
    law = ReturnMapCoulomb(k_n=100.0, mu=0.3, k_t=50.0)
    x = ufl.SpatialCoordinate(msh)
    g = -0.05 * (1 + x[0])  # penetration 0.05-0.1 mm: p = 5-10 MPa
    n = ufl.as_vector([0.0, 0.0, 1.0])
    slip = fem.Function(V1)
    slip.interpolate(lambda X: np.vstack([-0.04 * X[1], 0.01 * X[0], 0 * X[0]]))  # sticks for small y
    st.t_old.interpolate(lambda X: np.vstack([0.5 + 0 * X[0], 0 * X[0], 0.3 + 0 * X[0]]))
    st._committed[:] = st.t_old.x.array
    st.bind(law.tangential_ufl(law.pressure_ufl(g), n, slip, st.t_old))
    X = V1.tabulate_dof_coordinates()
    gx = -0.05 * (1 + X[:, 0])
    p = law.pressure_np(gx)
    t0 = st.t_old.x.array.reshape(-1, 3).copy()
    expect = law.friction_np(p, slip.x.array.reshape(-1, 3), t0, np.tile(N, (len(p), 1)))
    top = np.isclose(X[:, 2], 1.0)
    change = st.augment()  # Uzawa update: not committed
    got = st.t_old.x.array.reshape(-1, 3)
    assert np.allclose(got[top], expect[top], atol=1e-12)
    stuck = np.linalg.norm(expect[top], axis=1) < 0.3 * p[top] * (1 - 1e-9)
    assert stuck.any() and (~stuck).any()  # both branches are exercised
    assert change == pytest.approx(np.abs(expect[top] - t0[top]).max())
    st.revert()
    assert np.allclose(st.t_old.x.array.reshape(-1, 3), t0)
    st.commit()
    st.revert()  # the committed value is now the new one
    assert np.allclose(st.t_old.x.array.reshape(-1, 3)[top], expect[top])


def test_mindlin_formulas_reduce_to_their_limits():
    a, p0 = mindlin.hertz_contact(665.0, 35.0, 680.0, 0.46)
    assert (a, p0) == pytest.approx((2.725, 42.75), abs=5e-3)  # the config comment's rounded values
    assert mindlin.stick_radius_mm(a, 0.0) == a and mindlin.stick_radius_mm(a, 1.0) == 0.0
    # integral of Cattaneo's q over the contact equals Q = mu P (1 - (c/a)^3)
    r = np.linspace(0, a, 20001)
    for ratio in (0.25, 0.75):
        c = mindlin.stick_radius_mm(a, ratio)
        q = mindlin.cattaneo_traction_mpa(r, a, c, 0.3, p0)
        Q = float(np.sum(0.5 * (q[1:] * r[1:] + q[:-1] * r[:-1]) * np.diff(r))) * 2 * math.pi
        assert Q == pytest.approx(ratio * 0.3 * 665.0, rel=1e-4)
        # q in the stick zone stays below mu p; in the slip zone it equals mu p
        p = p0 * np.sqrt(1 - (r / a) ** 2)
        assert np.all(q[r < c] < 0.3 * p[r < c]) and np.allclose(q[r > c], 0.3 * p[r > c])
    # small Q: delta = Q (2 - nu) / (8 G a) (full-stick compliance); unloading to -Q* mirrors loading
    G = 680.0 / (2 * 1.46)
    assert mindlin.mindlin_travel_mm(1e-3, 0.3, 665.0, a, 680.0, 0.46) == pytest.approx(1e-3 * 1.54 / (8 * G * a),
                                                                                       rel=1e-5)
    qs = 0.6 * 0.3 * 665.0
    d_star = mindlin.mindlin_travel_mm(qs, 0.3, 665.0, a, 680.0, 0.46)
    assert mindlin.unloading_travel_mm(-qs, qs, 0.3, 665.0, a, 680.0, 0.46) == pytest.approx(-d_star)


@pytest.mark.parametrize("contact, needle", [
    ({"friction_law": "regularised", "tangential_stiffness_factor": 2.0},
     "contact.tangential_stiffness_factor: given, but contact.friction_law = 'regularised' does not use it"),
    ({"friction_law": "return_map", "slip_regularisation_mm": 2e-3},
     "contact.slip_regularisation_mm: given, but contact.friction_law = 'return_map' does not use it"),
    ({"friction_law": "return_map", "uzawa_tol_mm": 1e-4}, "uzawa_tol_mm: given"),
    ({"friction_law": "return_map", "uzawa_relaxation": 1.5},
     ("uzawa_relaxation: given, but contact.friction_law = 'return_map' without uzawa_iterations does not use it")),
    ({"friction_law": "regularised", "uzawa_update": "in_newton"}, "uzawa_update: given"),
    ({"friction_law": "return_map", "uzawa_iterations": 3, "uzawa_update": "in_newton"},
     "contact.uzawa_update: given, but contact.friction_law = 'return_map' does not use it"),
    ({"friction_law": "return_map", "uzawa_iterations": 3, "uzawa_surfaces": "tray"},
     "contact.uzawa_surfaces: given, but contact.friction_law = 'return_map' does not use it"),
    ({"friction_law": "return_map", "friction_coefficient": 0.3}, "needs mesh.degree = 1"),
])
def test_benchmark_config_refuses_settings_the_chosen_law_ignores(contact, needle):
    from tkrwear_cli.config.load import validate
    from tkrwear_cli.errors import TkrwearError

    data = {"geometry": {"kind": "block"}, "mesh": {"degree": 2}, "contact": contact}
    with pytest.raises(TkrwearError) as e:
        validate(data, "cfg.toml")
    assert needle in str(e.value) and "\n" not in str(e.value).strip()


def test_knee_config_refuses_the_return_map_on_the_rigid_path_and_unused_settings():
    from tkrwear_cli.config.knee import KneeRunConfig

    from conftest import amk_config

    assert amk_config(contact={"friction_law": "return_map"}).contact.friction_law == "return_map"
    with pytest.raises(ValueError, match="rigid-body fast path"):
        amk_config(material={"name": "rigid_j2rb"}, contact={"friction_law": "return_map"})
    with pytest.raises(ValueError, match="slip_regularisation_mm: given"):
        amk_config(contact={"friction_law": "return_map", "slip_regularisation_mm": 1e-3})
    # a dump / validate round trip (the stages' config snapshots) keeps every default and passes
    for law in ("regularised", "return_map"):
        cfg = amk_config(contact={"friction_law": law})
        assert KneeRunConfig.model_validate(cfg.model_dump()) == cfg


def test_knee_config_takes_a_friction_law_per_surface_and_refuses_what_no_law_reads():
    from conftest import amk_config

    hybrid = {"friction_law": "return_map", "articular_friction_law": "regularised"}
    c = amk_config(contact=hybrid).contact
    assert (c.friction_law, c.articular_law) == ("return_map", "regularised")
    assert amk_config(contact={"friction_law": "return_map"}).contact.articular_law == "return_map"
    # the articular surface's regularised law reads the slip regularisation; the return map alone does not
    assert amk_config(contact={**hybrid, "slip_regularisation_mm": 2e-4}).contact.slip_regularisation_mm == 2e-4
    assert amk_config(contact={"friction_law": "regularised", "articular_friction_law": "return_map",
                               "tangential_stiffness_factor": 0.1}).contact.articular_law == "return_map"
    with pytest.raises(ValueError, match="tangential_stiffness_factor: given, but contact.friction_law = "
                                         "'regularised' does not use it"):
        amk_config(contact={"friction_law": "regularised", "articular_friction_law": "regularised",
                            "tangential_stiffness_factor": 0.1})
    with pytest.raises(ValueError, match="uzawa_tol_mm: given, but contact.friction_law = 'regularised' and "
                                         "contact.articular_friction_law = 'return_map' without uzawa_iterations"):
        amk_config(contact={"friction_law": "regularised", "articular_friction_law": "return_map",
                            "uzawa_tol_mm": 1e-4})
    with pytest.raises(ValueError, match="articular_friction_law = 'return_map': the rigid-body fast path"):
        amk_config(material={"name": "rigid_j2rb"}, contact={"friction_law": "regularised",
                                                              "articular_friction_law": "return_map"})
    with pytest.raises(ValueError, match="uzawa_surfaces = 'tray': the tray's law contact.friction_law = "
                                         "'regularised' has no stick traction"):
        amk_config(contact={"friction_law": "regularised", "articular_friction_law": "return_map",
                            "uzawa_iterations": 3, "uzawa_surfaces": "tray"})


def test_knee_friction_law_unset_takes_the_tray_finishs_settings_and_refuses_their_keys_alone():
    from tkrwear_cli.config.knee import FINISH_LAWS, KneeRunConfig
    from tkrwear_cli.stages.runconfig import with_overrides

    from conftest import amk_config

    cfg = amk_config()
    assert cfg.contact.friction_law is None  # the dump keeps "unset", so a later tray_finish change re-resolves
    for finish, law in FINISH_LAWS.items():
        c = amk_config(contact={"tray_finish": finish}).contact.resolved()
        assert c.law_settings() == {**c.law_settings(), **law}
    ti = amk_config(contact={"tray_finish": "ti_grit_blasted"}).contact.resolved()
    assert ti.laws_in_use() == {"friction_law": "return_map", "articular_friction_law": "regularised"}
    assert ti.uzawa_iterations == 10 and ti.uzawa_surfaces == "tray"
    assert cfg.contact.resolved().laws_in_use() == {"friction_law": "regularised"}
    ti = with_overrides(cfg, ["contact.tray_finish=\"ti_grit_blasted\""], "conditions.ti")
    assert ti.contact.resolved().law_settings() == amk_config(
        contact={"tray_finish": "ti_grit_blasted"}).contact.resolved().law_settings()
    assert KneeRunConfig.model_validate(cfg.model_dump()) == cfg
    # the rigid fast path has only the regularised law
    assert amk_config(material={"name": "rigid_j2rb"}, gait={"femur_ml": "fixed"}).contact.resolved(
        rigid=True).laws_in_use() == {"friction_law": "regularised"}
    # a key of the finish's settings without the law: refused in one line, naming the key
    for key, value in (("tangential_stiffness_factor", 0.2), ("uzawa_iterations", 3),
                       ("articular_friction_law", "return_map")):
        with pytest.raises(ValueError, match=f"contact.{key} = .*given without contact.friction_law"):
            amk_config(contact={key: value})
    # given with the law, the keys are the user's
    own = amk_config(contact={"friction_law": "return_map", "tangential_stiffness_factor": 0.2}).contact
    assert own.resolved() is own and own.articular_law == "return_map"


def test_stick_motion_bound_is_mu_p_over_k_t_for_the_plain_return_map_and_the_uzawa_tolerance_with_it():
    from tkrwear_cli.contact.friction import stick_motion_bound_um

    from conftest import amk_config

    plain = amk_config(contact={"friction_law": "return_map", "tangential_stiffness_factor": 0.05}).contact
    # 0.04 x 10 MPa / (0.05 x 1e4 N/mm^3) = 8e-4 mm
    assert stick_motion_bound_um(plain.law_settings(), mu=0.04, pressure_max_mpa=10.0, k_n=1e4) == \
        pytest.approx(0.8, rel=1e-12)
    ti = amk_config(contact={"tray_finish": "ti_grit_blasted"}).contact.resolved().law_settings()
    assert stick_motion_bound_um(ti, mu=0.5, pressure_max_mpa=10.0, k_n=1e4) == pytest.approx(0.1, rel=1e-12)
    cocr = amk_config().contact.resolved().law_settings()  # the polished tray's default: regularised
    assert stick_motion_bound_um(cocr, mu=0.04, pressure_max_mpa=10.0, k_n=1e4) is None
