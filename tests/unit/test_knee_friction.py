"""The knee gait with ``contact.friction_law = "return_map"`` (coarse P1 insert, grit-blasted Ti tray).

The written backside traction is the committed state of the forms (NumPy twin = UFL twin), obeys
Coulomb's cone with both stuck and sliding nodes, and the state goes through a checkpoint. The
Uzawa loop (``contact.uzawa_iterations``) removes the plain return map's elastic stick motion
|t_T| / k_t: its stuck backside nodes slip less than the loop's tolerance per step, where the plain
return map's slip by micrometres (a bound the plain law fails); both multiplier updates (in-Newton
and re-solve) do, and they give the same AP micromotion.
"""

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
from tkrwear_cli.fem.knee import Kinematics, KneeGaitModel, run_knee_gait

from conftest import amk_config, insert_mesh

FRAMES = [(1, Kinematics(0.0, 800.0, 0.0, 0.0)), (2, Kinematics(0.0, 2000.0, 0.0, 0.0)),
          (3, Kinematics(4.0, 2000.0, -1.0, -2.0))]


#: the Uzawa settings of the exact-stick check (benchmarks/out/knee_friction_law.md)
UZAWA = {"uzawa_iterations": 10, "uzawa_tol_mm": 1e-4, "uzawa_update": "in_newton", "uzawa_surfaces": "tray"}


def _cfg(law="return_map", **contact):
    # k_t = 0.1 k_n: with k_t = k_n the bordered Newton did not converge on this tray at frame 3
    return amk_config(mesh={"size_contact_mm": 2.5}, material={"name": "j2"},
                      contact={"tray_finish": "ti_grit_blasted", "friction_law": law,
                               "tangential_stiffness_factor": 0.1, **contact})


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    return insert_mesh(tmp_path_factory, _cfg())  # the friction settings do not enter the mesh


@pytest.fixture(scope="module")
def run(mesh):
    cfg = _cfg()
    model = KneeGaitModel(cfg, mesh)
    res = run_knee_gait(cfg, mesh, frames=FRAMES, cycles=1, model=model)
    return model, res


def test_backside_traction_is_the_committed_state_and_obeys_the_cone(run):
    model, res = run
    assert res.error is None and len(res.records) == len(FRAMES)
    plane = model.tray_pieces[0]
    state = model.friction_states[int(plane.acts_on)]
    committed = model.s_back.sample(state.t_old)  # UFL law at the vertices, committed after the last frame
    b = res.fields["backside"]
    t, p = b["shear_traction_mpa"][-1], b["pressure_mpa"][-1]  # NumPy law, written before the commit
    assert np.allclose(t, committed, atol=1e-9 * np.abs(committed).max())
    mu = model.mu_b
    on = p > 0
    ratio = np.linalg.norm(t[on], axis=1) / (mu * p[on])
    assert ratio.max() <= 1 + 1e-9
    assert (ratio < 0.99).sum() > 5 and (ratio > 1 - 1e-9).sum() > 5  # stuck and sliding nodes
    # no traction off contact, and the traction is tangential to the tray plane (normal z)
    assert np.abs(b["shear_traction_mpa"][-1][~on]).max(initial=0) == 0.0
    assert np.abs(t[:, 2]).max() < 1e-9 * np.abs(t).max()


def test_friction_state_goes_through_the_checkpoint(run):
    model, _ = run
    d = model.state_dict()
    assert set(d["friction"]) == set(model.friction_states) and len(d["friction"]) >= 2
    before = {k: v.copy() for k, v in d["friction"].items()}
    for st in model.friction_states.values():
        st.reset()
    model.load_state(d)
    for tag, st in model.friction_states.items():
        assert np.array_equal(st.t_old.x.array, before[tag])
    with pytest.raises(ValueError, match="friction state"):
        model.load_state({**d, "friction": {}})


def _stuck_slip_um(res, mu):
    """Slip (um) over each frame of the backside nodes stuck at its end (in contact, |t| < mu p)."""
    b = res.fields["backside"]
    p, t = b["pressure_mpa"], np.linalg.norm(b["shear_traction_mpa"], axis=2)
    stuck = (p > 0) & (t < mu * p * (1 - 1e-6))
    return 1e3 * np.linalg.norm(b["slip_mm"], axis=2)[stuck], stuck


@pytest.fixture(scope="module")
def exact(mesh):
    """The in-Newton Uzawa run (the exact-stick settings of benchmarks/knee_micromotion.py)."""
    cfg = _cfg(**UZAWA)
    model = KneeGaitModel(cfg, mesh)
    return model, run_knee_gait(cfg, mesh, frames=FRAMES, cycles=1, model=model)


def _stuck_bound_um(res):
    """Each (sub)step leaves a stuck node at most uzawa_tol_mm of motion; a frame has <= substeps of them."""
    return 1e3 * UZAWA["uzawa_tol_mm"] * max(r.substeps for r in res.records)


def test_uzawa_removes_the_stuck_nodes_elastic_slip(run, exact):
    """The in-Newton Uzawa loop; the re-solve loop: the next test (and the Mindlin block,
    tests/scenario/test_mindlin.py)."""
    model, plain = run
    exact_model, exact_res = exact
    assert exact_res.error is None
    s_plain, stuck_plain = _stuck_slip_um(plain, model.mu_b)
    s_exact, stuck_exact = _stuck_slip_um(exact_res, model.mu_b)
    assert stuck_plain.sum() > 10 and stuck_exact.sum() > 10
    bound_um = _stuck_bound_um(exact_res)
    assert s_exact.max() <= bound_um
    assert s_plain.max() > 10 * bound_um  # the plain return map's elastic stick motion |t| / k_t
    assert exact_model.uzawa_counts["updates"] > 0


#: |AP micromotion (re-solve) - AP micromotion (in-Newton)| per frame and condyle, um. Measured on these
#: frames (2026-12-17): 5.7e-4 um medial, 2.7e-5 um lateral (the two loops stop at different iterates
#: within uzawa_tol_mm of stick motion); the plain return map differs from the in-Newton run by
#: 0.05-0.36 um, so this bound (17 x the measured gap) still tells the Uzawa fixed point from no loop
RESOLVE_AP_TOL_UM = 0.01


def test_resolve_uzawa_bounds_the_stuck_motion_and_matches_in_newton(run, exact, mesh):
    """``contact.uzawa_update = "resolve"`` (the re-solve loop at converged (sub)steps) on the knee: its stuck
    backside nodes move at most uzawa_tol_mm per (sub)step, as the in-Newton loop's, and the frames' AP
    micromotion agrees with the in-Newton run's within RESOLVE_AP_TOL_UM."""
    model, plain = run
    cfg = _cfg(**{**UZAWA, "uzawa_update": "resolve"})
    res_model = KneeGaitModel(cfg, mesh)
    resolve = run_knee_gait(cfg, mesh, frames=FRAMES, cycles=1, model=res_model)
    assert resolve.error is None and len(resolve.records) == len(FRAMES)
    s_res, stuck_res = _stuck_slip_um(resolve, model.mu_b)
    assert stuck_res.sum() > 10
    assert s_res.max() <= _stuck_bound_um(resolve)
    assert res_model.uzawa_counts["updates"] > 0
    s_plain, _ = _stuck_slip_um(plain, model.mu_b)
    assert s_plain.max() > 10 * _stuck_bound_um(resolve)  # the bound is not met without the loop
    _, inn = exact
    for side in ("medial", "lateral"):
        a = np.array([getattr(r, f"ap_micromotion_{side}_um") for r in resolve.records])
        b = np.array([getattr(r, f"ap_micromotion_{side}_um") for r in inn.records])
        assert np.abs(a - b).max() <= RESOLVE_AP_TOL_UM, (side, a, b)
    # the tolerance separates the loop's fixed point from the plain law's (its elastic stick motion)
    gap_plain = max(np.abs(np.array([getattr(r, f"ap_micromotion_{s}_um") for r in plain.records])
                           - np.array([getattr(r, f"ap_micromotion_{s}_um") for r in inn.records])).max()
                    for s in ("medial", "lateral"))
    assert gap_plain > 10 * RESOLVE_AP_TOL_UM


#: |AP micromotion (articular regularised) - AP micromotion (return map on both)| per frame and condyle, um, both
#: with the tray's in-Newton Uzawa loop. Measured on these frames (2026-12-23): 0.035 um medial, 0.040 um lateral
#: (of 0.6-10.6 um); the articular law moves the backside's AP motion by less than 0.4 %
HYBRID_AP_TOL_UM = 0.1


def test_exact_stick_on_the_tray_with_the_regularised_law_on_the_articular_surface(run, exact, mesh):
    """``contact.articular_friction_law = "regularised"`` beside the tray's return map + Uzawa: the condyles carry
    no friction state (the smooth law), the stuck backside nodes still move at most uzawa_tol_mm per (sub)step,
    and AP micromotion stays within HYBRID_AP_TOL_UM of the return map on both surfaces."""
    model, _ = run
    cfg = _cfg(**UZAWA, articular_friction_law="regularised")
    hyb_model = KneeGaitModel(cfg, mesh)
    tray_tags = {int(p.acts_on) for p in hyb_model.tray_pieces}
    assert set(hyb_model.friction_states) == set(exact[0].friction_states) & tray_tags
    assert set(hyb_model.friction_states) and not {int(c.acts_on) for c in hyb_model.condyles} & \
        set(hyb_model.friction_states)
    hyb = run_knee_gait(cfg, mesh, frames=FRAMES, cycles=1, model=hyb_model)
    assert hyb.error is None and len(hyb.records) == len(FRAMES)
    s_h, stuck_h = _stuck_slip_um(hyb, model.mu_b)
    assert stuck_h.sum() > 10 and s_h.max() <= _stuck_bound_um(hyb)
    assert hyb_model.uzawa_counts["updates"] > 0
    # the articular traction is the regularised law's: strictly below mu p (the return map's sliding nodes are at it)
    a = hyb.fields["articular"]
    p, t = a["pressure_mpa"][-1], np.linalg.norm(a["shear_traction_mpa"][-1], axis=1)
    on = p > 0
    assert on.sum() > 5 and (t[on] < model.mu_a * p[on]).all()
    _, inn = exact
    for side in ("medial", "lateral"):
        h = np.array([getattr(r, f"ap_micromotion_{side}_um") for r in hyb.records])
        e = np.array([getattr(r, f"ap_micromotion_{side}_um") for r in inn.records])
        assert np.abs(h - e).max() <= HYBRID_AP_TOL_UM, (side, h, e)
