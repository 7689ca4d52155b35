"""ISO 14243-1 force control on the rigid-body fast path (tkrwear_cli.contact.knee_force)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tkrwear_cli.contact.knee_force import FOLD_KINEMATIC_TOL, KINEMATIC_TOL, ForceControl, tray_loads
from tkrwear_cli.contact.knee_rigid import KneeRigidModel, read_articular_surface, simulate_knee_rigid
from tkrwear_cli.contact.rigid_body import make_pressure_model
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry.rotations import rz
from tkrwear_cli.loading.cycle import gait_cycle
from tkrwear_cli.loading.gait import SoftTissueRestraint, restraint_force
from tkrwear_cli.loading.waveform import Waveform

from conftest import amk_config, insert_mesh

N_FRAMES = 8


def _cfg(**gait):
    return amk_config(mesh={"level": "low"}, material={"name": "rigid_j2rb"}, gait={"waveform": "iso14243_1", **gait})


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    return insert_mesh(tmp_path_factory, _cfg(), "amk_low.msh")


@pytest.fixture(scope="module")
def force_cycle(mesh):
    cfg = _cfg()
    return cfg, simulate_knee_rigid(cfg, mesh, n_frames=N_FRAMES)


def _force_waveform(load_n, ap_force_n, ie_torque_nmm, flexion_deg=0.0):
    n = len(ap_force_n)
    return Waveform(kind="csv", control="force", percent_cycle=100.0 * np.arange(n) / n, approximate_from_percent=None,
                    source="test", channels={"flexion_deg": np.full(n, flexion_deg), "axial_force_n": np.full(n, load_n),
                                             "ap_force_n": np.asarray(ap_force_n, float),
                                             "ie_torque_nmm": np.asarray(ie_torque_nmm, float)})


@pytest.mark.parametrize("gaps", [(0.0, 0.0), (2.5, 6.0)])
def test_restraint_alone_gives_the_analytic_displacement(mesh, gaps):
    """No axial load: the femur clears the insert (no contact, no friction), so the spring alone balances the
    applied loads: a = sign(F) (g + |F| / k), psi = sign(T) (g + |T| / k)."""
    cfg = _cfg()
    surf = read_articular_surface(mesh)
    model = KneeRigidModel(cfg, surf, make_pressure_model("rigid_j2rb"), 5.0)
    k_ap, k_ie = 9.3, 130.0
    restraint = SoftTissueRestraint(k_ap, k_ie, gaps[0], gaps[1], source="test")
    f_ap = np.array([100.0, -265.0, 40.0, 0.0])
    t_ie = np.array([-1000.0, 6000.0, 2500.0, 0.0])
    fc = ForceControl(model, _force_waveform(0.0, f_ap, t_ie), restraint, 0.04, 1e-4)
    poses, states, _, _ = fc.solve_cycle()
    for f, pose in enumerate(poses):
        assert np.all(states[f].pressure_mpa == 0.0)
        if f_ap[f]:
            assert pose.ap_mm == pytest.approx(np.sign(f_ap[f]) * (gaps[0] + abs(f_ap[f]) / k_ap), abs=1e-9)
        else:  # no load: anywhere in the free zone is an equilibrium
            assert abs(pose.ap_mm) <= gaps[0] + 1e-9
        if t_ie[f]:
            assert pose.ie_deg == pytest.approx(np.sign(t_ie[f]) * (gaps[1] + abs(t_ie[f]) / k_ie), abs=1e-9)
        else:
            assert abs(pose.ie_deg) <= gaps[1] + 1e-9


def test_tray_loads_of_a_single_node_force():
    """One node: normal force -p A n and friction A tau on the insert, AP along R_z(psi) e_y, IE = x f_y - y f_x."""
    x = np.array([[10.0, -5.0, 8.0]])
    n = np.array([[0.0, 0.6, 0.8]])
    tau = np.array([[0.3, -0.2, 0.0]])
    lo = tray_loads(x, n, np.array([2.0]), 30.0, np.array([4.0]), tau)
    f = 2.0 * (-4.0 * n[0] + tau[0])
    assert lo.ap_force_n == pytest.approx((rz(math.radians(30.0)) @ f)[1], rel=1e-12)
    assert lo.ie_torque_nmm == pytest.approx(10.0 * f[1] + 5.0 * f[0], rel=1e-12)
    ft = 2.0 * tau[0]
    assert lo.friction_ap_force_n == pytest.approx((rz(math.radians(30.0)) @ ft)[1], rel=1e-12)
    assert lo.friction_ie_torque_nmm == pytest.approx(10.0 * ft[1] + 5.0 * ft[0], rel=1e-12)


def test_equilibrium_in_every_frame_from_the_written_fields(force_cycle, mesh):
    """R_AP and R_IE recomputed independently from the field arrays (pressure, shear traction) and the
    waveform: within the tolerance, or on a fold worth at most FOLD_KINEMATIC_TOL of motion."""
    cfg, res = force_cycle
    surf = read_articular_surface(mesh)
    wf = gait_cycle(cfg.gait, N_FRAMES)
    P, T = res.fields["pressure_mpa"], res.fields["shear_traction_mpa"]
    A, x, nrm = surf.nodal_area_mm2[:, None], surf.points_mm, surf.normals
    w_tray = cfg.tray.tray_ml_width_mm
    for f, row in enumerate(res.rows):
        fi = A * (-P[f][:, None] * nrm + T[f])
        ap = (rz(math.radians(row["ie_rotation_deg"])) @ fi.sum(axis=0))[1]
        ie = float(np.sum(x[:, 0] * fi[:, 1] - x[:, 1] * fi[:, 0]))
        f_r, t_r = restraint_force(row["ap_displacement_mm"], row["ie_rotation_deg"])
        r_ap = wf.channels["ap_force_n"][f] + f_r + ap
        r_ie = wf.channels["ie_torque_nmm"][f] + t_r + ie
        assert r_ap == pytest.approx(row["ap_force_residual_n"], abs=1e-9 * row["axial_force_n"])
        assert r_ie == pytest.approx(row["ie_torque_residual_nmm"], abs=1e-9 * row["axial_force_n"] * w_tray)
        k_ap, k_ie = row["ap_stiffness_n_per_mm"], row["ie_stiffness_nmm_per_deg"]
        # the chord stiffness is at least the restraint's (contact adds to it)
        assert k_ap >= 0.5 * 9.3 and k_ie >= 0.5 * 130.0
        lim = KINEMATIC_TOL if row["equilibrium"] == "converged" else FOLD_KINEMATIC_TOL
        assert abs(r_ap) <= lim[0] * k_ap + 1e-9 and abs(r_ie) <= lim[1] * k_ie + 1e-9, row
        # in force units, through the stiffness cap (9.3 + 0.2 W N/mm, 130 + 2 W N mm/deg): a fold's residual is
        # at most 0.1 mm x k_AP <= 0.02 W + 0.93 N and 0.25 deg x k_IE <= 0.5 W + 32.5 N mm
        W = row["axial_force_n"]
        assert abs(r_ap) <= 0.02 * W + 0.93 + 1e-9 and abs(r_ie) <= 0.5 * W + 32.5 + 1e-9
        assert row["reaction_force_n"] == pytest.approx(row["axial_force_n"], rel=1e-6)
        assert row["applied_ap_force_n"] == wf.channels["ap_force_n"][f]
    m = res.meta
    assert m["control"] == "force" and m["restraint"]["ap_stiffness_n_per_mm"] == 9.3
    assert "assumption" in m["restraint"]["source"]
    assert m["frames_on_fold"] == sum(r["equilibrium"] == "fold" for r in res.rows) <= N_FRAMES // 2
    assert res.fields["slip_mm"].shape == (N_FRAMES, surf.n_nodes, 3)


def test_stiff_restraint_reproduces_displacement_control(mesh):
    """k -> large: the tray stays at the restraint's neutral position, |a| <= sum|F| / k_AP and
    |psi| <= sum|T| / k_IE (the loads on the tray over the stiffness), and the contact fields are those of
    displacement control with the AP and IE channels at 0."""
    k_ap, k_ie = 1e6, 1e8
    stiff = SoftTissueRestraint(k_ap, k_ie, source="test: very stiff")
    fc = simulate_knee_rigid(_cfg(), mesh, n_frames=N_FRAMES, restraint=stiff)
    disp = simulate_knee_rigid(amk_config(mesh={"level": "low"}, material={"name": "rigid_j2rb"},
                                          gait={"ap_displacement_scale": 0.0, "ie_rotation_scale": 0.0}),
                               mesh, n_frames=N_FRAMES)
    for rf, rd in zip(fc.rows, disp.rows):
        bound_ap = (abs(rf["applied_ap_force_n"]) + abs(rf["tray_contact_ap_force_n"])) / k_ap
        bound_ie = (abs(rf["applied_ie_torque_nmm"]) + abs(rf["tray_contact_ie_torque_nmm"])) / k_ie
        assert abs(rf["ap_displacement_mm"]) <= 1.01 * bound_ap + 1e-12 and bound_ap < 1e-3
        assert abs(rf["ie_rotation_deg"]) <= 1.01 * bound_ie + 1e-12 and bound_ie < 1e-3
        assert rd["ap_displacement_mm"] == 0.0 and rd["ie_rotation_deg"] == 0.0
        # a 1e-3 mm shift of a J2-RB contact moves at most a few nodes on or off the 12.1 MPa step
        assert rf["max_pressure_mpa"] == pytest.approx(rd["max_pressure_mpa"], rel=0.02)
        assert rf["contact_area_mm2"] == pytest.approx(rd["contact_area_mm2"], rel=0.05, abs=2.0)
        assert rf["femur_dz_mm"] == pytest.approx(rd["femur_dz_mm"], abs=2e-3)


def test_restraint_refused_under_displacement_control(mesh):
    with pytest.raises(TkrwearError, match="gait.restraint"):
        simulate_knee_rigid(amk_config(mesh={"level": "low"}, material={"name": "rigid_j2rb"},
                                       gait={"restraint": "iso14243_1_2002"}), mesh, n_frames=N_FRAMES)
    with pytest.raises(TkrwearError, match="force controlled"):
        gait_cycle(_cfg(ap_displacement_scale=2.0).gait)


@pytest.mark.slow  # mesh + a force-controlled simulate + predict through the CLI: about a minute on 2 cores
def test_simulate_and_predict_run_force_control_on_the_fast_path(tmp_path):
    import json
    from pathlib import Path

    from conftest import tkrwear_cli_run

    root = Path(__file__).resolve().parents[2]
    run = tmp_path / "force"
    tkrwear_cli_run("mesh", root / "configs/designs/amk_dovetail.toml", "--run", run, "--set", 'mesh.level="low"',
                    "--set", 'material.name="rigid_j2rb"', "--set", "gait.n_frames=8",
                    "--set", 'gait.waveform="iso14243_1"', "--set", "wear.update_mc=0.5", "--set", "wear.total_mc=0.5")
    tkrwear_cli_run("simulate", "--run", run)
    s = json.loads((run / "simulate/summary.json").read_text())
    assert s["control"] == "force" and len(s["frames"]) == 8 and "kinematics.png" in s["plots"]
    assert (run / "simulate/kinematics.png").is_file()
    assert all("ap_force_residual_n" in f and "applied_ie_torque_nmm" in f for f in s["frames"])
    assert s["ap_range_mm"][1] - s["ap_range_mm"][0] > 0.5  # the tray moves under the applied AP force
    tkrwear_cli_run("predict", "--run", run)
    p = json.loads((run / "predict/summary.json").read_text())
    assert p["status"] == "complete" and p["material"] == "rigid_j2rb"
    lines = [ln for ln in (run / "predict/intervals.csv").read_text().splitlines() if not ln.startswith("#")]
    head = lines[0].split(",")
    rows = [dict(zip(head, ln.split(","))) for ln in lines[1:]]
    assert rows and all(r["surface"] == "articular" and float(r["predicted_mm3"]) > 0 for r in rows)
    assert "iso14243_1" in (run / "predict/intervals.csv").read_text().splitlines()[0]
