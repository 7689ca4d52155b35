"""Rigid-body fast path of the knee gait cycle (tkrwear_cli.contact.knee_rigid)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import meshio
import numpy as np
import pytest

from tkrwear_cli.config.knee import KneeRunConfig
from tkrwear_cli.contact.knee_rigid import (
    FemurPose,
    KneeRigidModel,
    read_articular_surface,
    shear_traction,
    simulate_knee_rigid,
    slip_increment,
)
from tkrwear_cli.contact.rigid_body import make_pressure_model
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.wear.frames import SurfaceFrames

from conftest import amk_config, insert_mesh

ROOT = Path(__file__).resolve().parents[2]
FIELD_KEYS = ("node_ids", "points_mm", "triangles", "nodal_area_mm2", "step_load_n", "pressure_mpa",
              "slip_mm", "shear_traction_mpa", "displacement_mm", "gap_mm")


def _cfg(material="rigid_j2rb", level="low", **gait) -> KneeRunConfig:
    return amk_config(mesh={"level": level}, material={"name": material}, **({"gait": gait} if gait else {}))


@pytest.fixture(scope="module")
def low_mesh(tmp_path_factory):
    return insert_mesh(tmp_path_factory, _cfg(), "amk_low.msh")


@pytest.fixture(scope="module")
def surface(low_mesh):
    return read_articular_surface(low_mesh)


@pytest.fixture(scope="module")
def j2rb_cycle(low_mesh):
    cfg = _cfg("rigid_j2rb")
    t0 = time.perf_counter()
    res = simulate_knee_rigid(cfg, low_mesh, n_frames=50)
    return cfg, res, time.perf_counter() - t0


def _model(surface, material, cfg=None):
    cfg = cfg or _cfg(material)
    x_load = cfg.gait.axial_offset_medial_fraction * cfg.tray.tray_ml_width_mm
    return KneeRigidModel(cfg, surface, make_pressure_model(material), x_load)


# ---------------------------------------------------------------------------- surface
def test_articular_surface_extraction(low_mesh, surface):
    m = meshio.read(low_mesh)
    np.testing.assert_array_equal(surface.points_mm, m.points[surface.node_ids])
    assert set(np.unique(surface.tag)) == {11, 12}
    assert np.all(surface.normals[:, 2] > 0.5)  # the articular surface faces up
    np.testing.assert_allclose(np.linalg.norm(surface.normals, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(surface.thickness_mm, surface.points_mm[:, 2])
    p, t = surface.points_mm, surface.triangles
    cr = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    assert np.all(cr[:, 2] > 0)  # triangles oriented up
    assert surface.nodal_area_mm2.sum() == pytest.approx(0.5 * np.linalg.norm(cr, axis=1).sum(), rel=1e-12)
    assert np.all(surface.nodal_area_mm2 > 0)


# ---------------------------------------------------------------------------- equilibrium
def test_cycle_equilibrium_every_frame(j2rb_cycle):
    cfg, res, _ = j2rb_cycle
    W_tray = cfg.tray.tray_ml_width_mm
    assert len(res.rows) == 50
    for row in res.rows:
        W = row["axial_force_n"]
        assert abs(row["reaction_force_n"] - W) <= 1e-6 * W, row
        assert abs(row["moment_residual_nmm"]) <= 1e-6 * W * W_tray, row
        assert row["contact_area_mm2"] > 0 and row["max_pressure_mpa"] >= 12.1
    # reaction recomputed from the fields
    f = res.fields
    n_z = read_normals_z(res)
    fz = (f["pressure_mpa"] * f["nodal_area_mm2"] * n_z).sum(axis=1)
    np.testing.assert_allclose(fz, f["axial_force_n"], rtol=1e-6)


def read_normals_z(res):
    p, t = res.fields["points_mm"], res.fields["triangles"]
    cr = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    n = np.zeros_like(p)
    for c in range(3):
        np.add.at(n, t[:, c], cr)
    return n[:, 2] / np.linalg.norm(n, axis=1)


def test_fields_layout_and_meta(j2rb_cycle):
    _, res, _ = j2rb_cycle
    f = res.fields
    F, n = f["pressure_mpa"].shape
    assert F == 50 and set(FIELD_KEYS) <= set(f) and {"frame_percent", "axial_force_n"} <= set(f)
    assert f["node_ids"].dtype == np.int64 and f["points_mm"].shape == (n, 3)
    assert f["slip_mm"].shape == f["shear_traction_mpa"].shape == f["displacement_mm"].shape == (F, n, 3)
    assert f["gap_mm"].shape == (F, n) and f["step_load_n"].shape == (F,)
    np.testing.assert_allclose(f["frame_percent"], 2.0 * np.arange(50))
    assert np.all(f["pressure_mpa"][f["gap_mm"] > 0] == 0)
    assert res.meta["source"] == "rigid_body" and res.meta["approximate_loading"] is True
    assert res.meta["contact_model"] == "rigid_j2rb-pressure-overclosure"
    assert res.meta["note"] == "rigid-body fast path: articular surface only, no backside"
    assert json.loads(res.meta_json())["surface"] == "articular"


def test_surface_frames_validation(j2rb_cycle):
    cfg, res, _ = j2rb_cycle
    sf = res.surface_frames()
    f = res.fields
    assert isinstance(sf, SurfaceFrames) and sf.n_frames == 50 and sf.n_nodes == f["node_ids"].size
    np.testing.assert_array_equal(sf.slip_mm[..., 0], f["slip_mm"][..., 1])  # AP = y
    np.testing.assert_array_equal(sf.slip_mm[..., 1], f["slip_mm"][..., 0])  # ML = x
    SurfaceFrames(pressure_mpa=f["pressure_mpa"], slip_mm=f["slip_mm"][..., [1, 0]],
                  nodal_area_mm2=f["nodal_area_mm2"])
    assert np.sum(sf.ps_mpa_mm() * sf.nodal_area_mm2) > 0
    # friction: opposite to the slip, |t| = mu p where the node slides
    mu = cfg.contact.friction_coefficient
    t, s, p = f["shear_traction_mpa"], f["slip_mm"], f["pressure_mpa"]
    slide = (p > 0) & (np.linalg.norm(s, axis=2) > 0.1)  # regularisation < 1e-6 relative
    np.testing.assert_allclose(np.linalg.norm(t, axis=2)[slide], mu * p[slide], rtol=1e-6)
    assert np.all(np.sum(t * s, axis=2)[slide] < 0)
    assert np.all(t[p == 0] == 0)


def test_slip_periodic_frame_zero(j2rb_cycle, surface):
    _, res, _ = j2rb_cycle
    model = _model(surface, "rigid_j2rb")
    s0 = slip_increment(res.poses[-1], res.poses[0], surface.points_mm, surface.normals, model.axis)
    np.testing.assert_allclose(res.fields["slip_mm"][0], s0, atol=1e-14)
    assert np.all(np.abs(np.sum(res.fields["slip_mm"] * surface.normals, axis=2)) < 1e-12)


def test_report_cycle_time(j2rb_cycle):
    _, res, wall = j2rb_cycle
    print(f"\n[knee_rigid] amk_dovetail low mesh, rigid_j2rb, 50 frames: {wall:.2f} s "
          f"(solver {res.wall_s:.2f} s, {res.fields['node_ids'].size} articular nodes)")


def test_gap_matches_femoral_component_placed_by_inverse_tray_motion(surface):
    """No IE / tilt: the femur in the insert frame is femoral_component(flexion, (0, -ap, dz))."""
    from tkrwear_cli.contact.rigid_parts import femoral_component

    cfg = _cfg()
    model = _model(surface, "rigid_j2rb", cfg)
    phi, ap, dz = 31.0, -2.7, -0.8
    g, med = model.gaps(FemurPose(phi, ap, 0.0, dz, 0.0))
    gm, gl = (c.gap_np(surface.points_mm)[0] for c in femoral_component(cfg, phi, (0.0, -ap, dz)))
    np.testing.assert_allclose(g, np.minimum(gm, gl), atol=1e-10)
    np.testing.assert_array_equal(med, gm <= gl)


# ---------------------------------------------------------------------------- lever rule
@pytest.mark.parametrize("material", ["rigid_j2rb", "rigid_linear_ef", "rigid_halloran"])
def test_medial_share_lever_rule_at_zero_flexion(surface, material):
    cfg = _cfg(material)
    model = _model(surface, material, cfg)
    pose, st = model.solve_frame(FemurPose(0.0, 0.0, 0.0), 2000.0)
    A = surface.nodal_area_mm2
    fz = st.pressure_mpa * A * surface.normals[:, 2]
    share = fz[st.medial].sum() / fz.sum()
    x_load = 0.07 * cfg.tray.tray_ml_width_mm
    s2 = cfg.femur.condyle_spacing_mm / 2
    assert share > 0.5
    assert share == pytest.approx((x_load + s2) / (2 * s2), abs=0.01)  # 0.618 for amk_dovetail
    # with the actual contact centroids the lever rule holds up to the ML-force term
    x = surface.points_mm[:, 0]
    xm = np.sum(fz[st.medial] * x[st.medial]) / fz[st.medial].sum()
    xl = np.sum(fz[~st.medial] * x[~st.medial]) / fz[~st.medial].sum()
    assert share == pytest.approx((x_load - xl) / (xm - xl), abs=2e-3)
    assert abs(math.degrees(pose.vv_rad)) < 0.5


# ---------------------------------------------------------------------------- slip kinematics
def test_zero_slip_between_identical_frames(surface):
    model = _model(surface, "rigid_j2rb")
    pose = FemurPose(23.0, -3.1, 1.4, -0.37, 0.01)
    s = slip_increment(pose, pose, surface.points_mm, surface.normals, model.axis)
    assert np.abs(s).max() < 1e-12


def test_slip_of_pure_ap_translation(surface):
    """The tray moves by +a along y: each insert node moves by +a relative to the femur."""
    model = _model(surface, "rigid_j2rb")
    a = 0.7
    p0 = FemurPose(20.0, -1.0, 0.0, -0.3, 0.004)
    p1 = FemurPose(20.0, -1.0 + a, 0.0, -0.3, 0.004)
    s = slip_increment(p0, p1, surface.points_mm, surface.normals, model.axis)
    flat = np.flatnonzero(surface.normals[:, 2] > 1 - 1e-12)  # plateau nodes
    assert flat.size > 10
    np.testing.assert_allclose(s[flat], np.tile([0.0, a, 0.0], (flat.size, 1)), atol=1e-9)
    n = surface.normals
    expect = np.array([0.0, a, 0.0]) - a * n[:, 1:2] * n  # tangential part everywhere
    np.testing.assert_allclose(s, expect, atol=1e-12)


def test_slip_of_ie_rotation_is_the_tray_rotation(surface):
    model = _model(surface, "rigid_j2rb")
    d = math.radians(0.5)
    s = slip_increment(FemurPose(0, 0, 0), FemurPose(0, 0, math.degrees(d)), surface.points_mm,
                       surface.normals, model.axis)
    flat = np.flatnonzero(surface.normals[:, 2] > 1 - 1e-12)
    x = surface.points_mm[flat]
    c, sn = math.cos(d), math.sin(d)
    q_t_x = np.column_stack([c * x[:, 0] + sn * x[:, 1], -sn * x[:, 0] + c * x[:, 1], x[:, 2]])  # R_z(-d) x
    np.testing.assert_allclose(s[flat], x - q_t_x, atol=1e-12)
    first_order = np.column_stack([-d * x[:, 1], d * x[:, 0], np.zeros(len(x))])  # d e_z x x
    np.testing.assert_allclose(s[flat], first_order, atol=d * d * np.linalg.norm(x, axis=1).max())


def test_shear_traction_zero_without_slip_or_pressure():
    t = shear_traction(np.array([[0.0, 5.0]]), np.zeros((1, 2, 3)), 0.04, 1e-4)
    assert np.all(t == 0)


# ---------------------------------------------------------------------------- pressure law
def test_linear_ef_pressure_is_eq1(surface):
    model = _model(surface, "rigid_linear_ef")
    pose, st = model.solve_frame(FemurPose(10.0, -2.0, 0.5), 1500.0)
    g, _ = model.gaps(pose)
    d = np.maximum(-g, 0.0)
    E, nu = 680.0, 0.46
    K = (1 - nu) * E / ((1 + nu) * (1 - 2 * nu))
    expect = K * d / surface.points_mm[:, 2]
    assert np.count_nonzero(d) > 20
    np.testing.assert_array_equal(st.overclosure_mm, d)
    np.testing.assert_allclose(st.pressure_mpa, expect, rtol=1e-14, atol=0.0)
    fz = np.sum(st.pressure_mpa * surface.nodal_area_mm2 * surface.normals[:, 2])
    assert fz == pytest.approx(1500.0, rel=1e-9)


def test_j2rb_pressure_is_table_away_from_first_contact(surface):
    model = _model(surface, "rigid_j2rb")
    pose, st = model.solve_frame(FemurPose(0.0, 0.0, 0.0), 2600.0)
    law = make_pressure_model("rigid_j2rb")
    on = st.overclosure_mm >= 1e-5
    np.testing.assert_array_equal(st.pressure_mpa[on], law.pressure(st.overclosure_mm[on]))
    ramp = (st.overclosure_mm > 0) & ~on  # nodes on the first-contact riser
    assert np.all(st.pressure_mpa[ramp] <= 12.1 + 1e-9)
    assert np.count_nonzero(ramp) <= 3


def test_short_cycle_linear_ef_and_progress(low_mesh):
    lines = []
    res = simulate_knee_rigid(_cfg("rigid_linear_ef"), low_mesh, n_frames=8, progress=lines.append)
    assert len(lines) == 8 and len(res.rows) == 8
    for row in res.rows:
        assert row["reaction_force_n"] == pytest.approx(row["axial_force_n"], rel=1e-6)
    assert res.meta["contact_model"] == "rigid_linear_ef-pressure-overclosure"


# ---------------------------------------------------------------------------- refusals
def test_refuses_deformable_material_and_scaled_force_control(low_mesh):
    """Force control is honoured (tests/scenario/test_knee_force.py); its missing displacement channels cannot be scaled."""
    with pytest.raises(TkrwearError, match="material.name"):
        simulate_knee_rigid(_cfg("j2"), low_mesh, n_frames=8)
    with pytest.raises(TkrwearError, match="gait.ie_rotation_scale"):
        simulate_knee_rigid(_cfg("rigid_j2rb", waveform="iso14243_1", ie_rotation_scale=2.0), low_mesh, n_frames=8)


def test_refuses_mesh_without_articular_tags(tmp_path):
    m = meshio.Mesh(np.eye(3), [("triangle", np.array([[0, 1, 2]]))], cell_data={"gmsh:physical": [np.array([13])]})
    path = tmp_path / "x.msh"
    meshio.write(path, m, file_format="gmsh22", binary=False)
    with pytest.raises(TkrwearError, match="ARTICULAR"):
        read_articular_surface(path)
