"""ISO 14243-1 force control in the deformable knee gait (tkrwear_cli/fem/knee/): the femur's AP
translation and IE rotation as unknowns of the bordered Newton, balanced by the applied AP force and
IE torque, the soft-tissue restraint and the articular contact (friction included).

Coarse P1 insert (2.5 mm), short load sequences (not the ISO cycle; its figures are in
benchmarks/force_vs_displacement.py). One module-scoped force-controlled run is shared.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
from tkrwear_cli.fem.knee import Kinematics, KneeGaitModel, run_knee_gait
from tkrwear_cli.loading.iso14243 import RESTRAINTS, SoftTissueRestraint, restraint_force

from conftest import amk_config, insert_mesh

#: force control: (flexion, axial force, -, -, applied AP force N, applied IE torque N mm)
FORCE_FRAMES = [(1, Kinematics(0.0, 1000.0, 0.0, 0.0, 50.0, 1000.0)),
                (2, Kinematics(3.0, 2000.0, 0.0, 0.0, -150.0, 2500.0))]
#: displacement control for the stiff-restraint comparison: AP -1 mm, IE -2 deg at 2000 N
DISP_FRAMES = [(1, Kinematics(0.0, 800.0, 0.0, 0.0)), (2, Kinematics(2.0, 2000.0, -1.0, -2.0))]


def _cfg(waveform="iso14243_1", restraint="iso14243_1_2009"):
    gait = {"waveform": waveform} if waveform == "iso14243_3" else {"waveform": waveform, "restraint": restraint}
    return amk_config(mesh={"size_contact_mm": 2.5}, material={"name": "linear_elastic"}, gait=gait)


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    return insert_mesh(tmp_path_factory, _cfg())


@pytest.fixture(scope="module")
def force_run(mesh):
    model = KneeGaitModel(_cfg(), mesh, prefix="tkw_force_")
    return model, run_knee_gait(_cfg(), mesh, frames=FORCE_FRAMES, cycles=1, model=model)


def test_restraint_terms_are_restraint_force_in_the_femur_unknowns():
    """The AP / IE equations' restraint part (G4, G5 via BorderedNewton.scalar_terms) is restraint_force at the
    tray's a = -t_y and theta = -psi (deg), exactly; its derivative matches a centred finite difference on both
    sides of the free zones (piecewise linear springs)."""
    r = RESTRAINTS["iso14243_1_2009_gaps"]
    fake = SimpleNamespace(idx=[0, 1, 2, 3, 4], restraint=r)
    for ty, psi in ((-3.1, 0.12), (1.0, -0.05), (4.0, -0.2)):  # in / beyond the 2.5 mm, 6 deg free zones
        p = np.array([0.1, 0.1, 0.0, ty, psi])
        s, dS = KneeGaitModel.restraint_terms(fake, p)
        f_r, t_r = restraint_force(-ty, -math.degrees(psi), r)
        assert s[3] == f_r and s[4] == t_r and s[:3].tolist() == [0.0, 0.0, 0.0]
        for k in (3, 4):
            h = 1e-6
            hi, lo = p.copy(), p.copy()
            hi[k] += h
            lo[k] -= h
            fd = (KneeGaitModel.restraint_terms(fake, hi)[0][k] - KneeGaitModel.restraint_terms(fake, lo)[0][k]) / (2 * h)
            assert dS[k, k] == pytest.approx(fd, rel=1e-6, abs=1e-9)
        assert np.count_nonzero(dS - np.diag(np.diag(dS))) == 0
    # fixed ML: the solver's unknowns are (d_m, d_l, t_y, psi), the restraint rows move with them
    s, dS = KneeGaitModel.restraint_terms(SimpleNamespace(idx=[0, 1, 3, 4], restraint=RESTRAINTS["iso14243_1_2009"]),
                                          np.array([0.0, 0.0, 2.0, 0.0]))
    assert s[2] == pytest.approx(9.3 * 2.0) and dS[2, 2] == pytest.approx(9.3) and s.shape == (4,)


def test_restraint_and_femur_ml_settings_reach_the_model(mesh, force_run):
    """gait.restraint is the model's restraint (in G4, G5 and the records); gait.femur_ml = fixed drops t_x from the
    solver's unknowns and keeps t_y, psi; displacement control has neither."""
    model, _ = force_run
    assert model.restraint == RESTRAINTS["iso14243_1_2009"] and model.idx == [0, 1, 2, 3, 4]
    d = _cfg(restraint="iso14243_1_2009_gaps").model_dump()
    d["gait"]["femur_ml"] = "fixed"
    from tkrwear_cli.config.knee import KneeRunConfig

    fixed = KneeGaitModel(KneeRunConfig.model_validate(d), mesh, prefix="tkw_force_fixed_")
    assert fixed.restraint == RESTRAINTS["iso14243_1_2009_gaps"] and fixed.idx == [0, 1, 3, 4] and fixed.solver.m == 4
    disp = KneeGaitModel(_cfg("iso14243_3"), mesh, prefix="tkw_force_disp_")
    assert disp.restraint is None and disp.idx == [0, 1, 2] and disp.solver.scalar_terms is None


def test_ap_and_ie_balance_in_every_frame(force_run):
    """R_AP = F_AP + F_r + F_contact and R_IE = T_IE + T_r + T_contact, recomputed per frame from the assembled
    contact loads and restraint_force (contact.knee_force.balance_row), are within the solver's tolerances
    (5e-6 F in N, 2e-5 F in N mm); the applied loads are the frames'; the femur moved (AP and IE not 0)."""
    _, res = force_run
    assert res.error is None, res.error
    for r, (_, kin) in zip(res.records, FORCE_FRAMES):
        F = kin.axial_force_n
        assert r.applied_ap_force_n == kin.ap_force_n and r.applied_ie_torque_nmm == kin.ie_torque_nmm
        assert abs(r.ap_force_residual_n) <= 5e-6 * F, r
        assert abs(r.ie_torque_residual_nmm) <= 2e-5 * F, r
        assert abs(r.force_residual_n) <= 1e-5 * F and abs(r.ml_force_residual_n) <= 1e-5 * F
        f_r, t_r = restraint_force(r.ap_displacement_mm, r.ie_rotation_deg, RESTRAINTS["iso14243_1_2009"])
        assert r.restraint_ap_force_n == f_r and r.restraint_ie_torque_nmm == t_r
        assert abs(r.tray_friction_ap_force_n) > 0 and abs(r.tray_friction_ie_torque_nmm) > 0  # friction acts
    last = res.records[-1]
    assert abs(last.ap_displacement_mm) > 0.1 and abs(last.ie_rotation_deg) > 0.5
    # signs (docs/loading.md): a posterior AP force on the tray moves it posterior, an internal torque internal
    assert last.ap_displacement_mm < 0 and last.ie_rotation_deg > 0
    assert set(last.summary()) >= {"applied_ap_force_n", "ap_force_residual_n", "ie_torque_residual_nmm"}


def test_stiff_restraint_reproduces_displacement_control(mesh):
    """A restraint of k_AP = 1e5 N/mm, k_IE = 1e6 N mm/deg loaded by F_AP = k_AP a_d, T_IE = k_IE theta_d holds the
    tray at the displacement-control position (a_d, theta_d) up to the contact's own load / k:
    |a - a_d - F_c/k_AP| and |theta - theta_d - T_c/k_IE| within the equation tolerances / k, and |a - a_d| <= 5e-3
    mm, |theta - theta_d| <= 5e-3 deg. The femur's depths, medial share and the contact loads then match the
    displacement-controlled run's (depths to 2e-3 mm, share to 1e-3, contact AP force to 2 % + 1 N)."""
    k_ap, k_ie = 1e5, 1e6
    disp = run_knee_gait(_cfg("iso14243_3"), mesh, frames=DISP_FRAMES, cycles=1)
    frames = [(p, Kinematics(k.flexion_deg, k.axial_force_n, 0.0, 0.0, k_ap * k.ap_displacement_mm,
                             k_ie * k.ie_rotation_deg)) for p, k in DISP_FRAMES]
    model = KneeGaitModel(_cfg(), mesh, prefix="tkw_force_stiff_")
    model.restraint = SoftTissueRestraint(k_ap, k_ie, source="test: stiff spring")
    force = run_knee_gait(_cfg(), mesh, frames=frames, cycles=1, model=model)
    assert disp.error is None and force.error is None, (disp.error, force.error)
    for a, b, (_, k) in zip(disp.records, force.records, DISP_FRAMES):
        assert abs(b.ap_displacement_mm - k.ap_displacement_mm - b.tray_contact_ap_force_n / k_ap) <= 0.02 / k_ap
        assert abs(b.ie_rotation_deg - k.ie_rotation_deg - b.tray_contact_ie_torque_nmm / k_ie) <= 2e-5 * 2000 / k_ie * 5
        assert abs(b.ap_displacement_mm - k.ap_displacement_mm) <= 5e-3
        assert abs(b.ie_rotation_deg - k.ie_rotation_deg) <= 5e-3
        assert b.depth_medial_mm == pytest.approx(a.depth_medial_mm, abs=2e-3)
        assert b.depth_lateral_mm == pytest.approx(a.depth_lateral_mm, abs=2e-3)
        assert b.medial_share == pytest.approx(a.medial_share, abs=1e-3)
        assert b.tray_contact_ap_force_n == pytest.approx(a.tray_contact_ap_force_n, rel=0.02, abs=1.0)


def test_ap_ie_border_terms_match_a_finite_difference(force_run):
    """dG4/dt_y and dG5/dpsi along the equilibrium (Schur complement of the exact border terms B, C, D and the
    restraint slope, ``reduced_sensitivity``) equal the change of the AP / IE balance between two equilibria with
    t_y held 1e-6 mm apart and psi 2e-8 rad apart. The steps keep the slip (<= 1e-6 mm) far below the 1e-4 mm
    friction regularisation: the regularised law's curvature makes the difference quotient's error about
    (slip / eps)^2 / 2 (measured 0.5 % with a 1e-5 mm step)."""
    model, res = force_run
    assert res.error is None
    kin = model.kin
    model.set_target(kin)
    sol, tgt = model.solver, model._targets(kin)
    F = kin.axial_force_n
    for held, h in ((3, 1e-6), (4, 2e-8)):
        opts = dict(tol_r=1e-10 * F, tol_g=[1e-10 * F] * 5, max_it=30, held=[held], on_singular=model.recontact_step)
        x0 = float(sol.params[held].value)
        res0 = sol.solve(tgt, **opts, min_it=1)
        slope = sol.reduced_sensitivity([held])[0][0, 0]
        sol.params[held].value = x0 + h
        res1 = sol.solve(tgt, **opts, min_it=1)
        assert res0.converged and res1.converged, (res0, res1)
        fd = (res1.g_residuals[held] - res0.g_residuals[held]) / h
        assert slope > 0  # a femur moved by +t_y (tray by -a) meets a restoring contact: dG4/dt_y = -dR/da > 0
        assert slope == pytest.approx(fd, rel=1e-3), (held, slope, fd)
        model.revert()


def test_warm_start_carries_the_femur_ap_and_ie(mesh, force_run, tmp_path):
    """A worn insert (same topology, articular nodes 10 um down) continues from the force-controlled run's final
    state: the AP / IE unknowns are part of it (no seating; the first frame starts from the last frame's AP / IE),
    and the frames reach the AP / IE balance again."""
    from tkrwear_cli.wear.geometry_update import read_tagged_msh, write_worn_msh

    _, res = force_run
    assert len(res.final_state["model"]["par"]) == 5  # (d_m, d_l, t_x, t_y, psi)
    base = read_tagged_msh(mesh)
    P = base.points.copy()
    P[P[:, 2] > 6.0, 2] -= 0.01
    worn = write_worn_msh(mesh, P, tmp_path / "worn.msh")
    warm = run_knee_gait(_cfg(), worn, frames=FORCE_FRAMES, cycles=1, warm_start=res.final_state)
    assert warm.error is None, warm.error
    assert warm.warm_started and warm.seating == []
    for a, b, (_, kin) in zip(res.records, warm.records, FORCE_FRAMES):
        assert abs(b.ap_force_residual_n) <= 5e-6 * kin.axial_force_n
        assert abs(b.ie_torque_residual_nmm) <= 2e-5 * kin.axial_force_n
    # frame 1 starts from the last frame's AP / IE (the carried state), not from the seated neutral position: friction
    # holds the femur back towards where it comes from (measured 0.237 mm after seating, -0.053 mm after frame 2's
    # -0.881 mm); frame 2 has the same history in both runs and repeats (measured within 0.001 mm, 0.01 deg)
    a1, b1, a2, b2 = res.records[0], warm.records[0], res.records[1], warm.records[1]
    assert a2.ap_displacement_mm < b1.ap_displacement_mm < a1.ap_displacement_mm - 0.1
    assert b2.ap_displacement_mm == pytest.approx(a2.ap_displacement_mm, abs=0.01)
    assert b2.ie_rotation_deg == pytest.approx(a2.ie_rotation_deg, abs=0.05)


def test_force_controlled_run_resumes_from_its_checkpoint(mesh, force_run, tmp_path):
    """A force-controlled run stopped after frame 1 (the checkpoint is saved before the progress callback,
    which raises here as a kill would) continues at frame 2 and ends where the run that never stopped
    ends: the femur's AP / IE unknowns and the fast-path guide are part of the resumed state."""
    from tkrwear_cli.fem.knee import GaitCheckpoint

    class Stop(Exception):
        pass

    def stop_after_first(rec):
        if rec.frame == 1:
            raise Stop

    ck = GaitCheckpoint(tmp_path / "ck", key="force")
    with pytest.raises(Stop):
        run_knee_gait(_cfg(), mesh, frames=FORCE_FRAMES, cycles=1, checkpoint=ck, progress=stop_after_first)
    resumed = run_knee_gait(_cfg(), mesh, frames=FORCE_FRAMES, cycles=1, checkpoint=ck)
    assert resumed.error is None, resumed.error
    assert resumed.resumed_from == {"cycle": 1, "frame": 2}
    straight = force_run[1]
    assert [r.frame for r in resumed.records] == [1, 2]
    for a, b in zip(resumed.records, straight.records):
        assert a.ap_displacement_mm == pytest.approx(b.ap_displacement_mm, rel=1e-9, abs=1e-12)
        assert a.ie_rotation_deg == pytest.approx(b.ie_rotation_deg, rel=1e-9, abs=1e-12)
        assert a.depth_medial_mm == pytest.approx(b.depth_medial_mm, rel=1e-9)
