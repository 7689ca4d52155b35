"""Triangulated rigid surfaces (user CAD): exact closest point, signs, normals, STL/STEP I/O,
CAD femur / tray pieces against the analytic ones, speed report, one-line file errors."""

from __future__ import annotations

import math
import time

import meshio
import numpy as np
import pytest

from tkrwear_cli.config.design import KneeDesign, PfcRimLock, load_design
from tkrwear_cli.contact.triangle_search import closest_point_barycentric
from tkrwear_cli.contact.triangulated import TriangulatedSurface
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.contact.cad import classify_tray_triangles, femur_from_cad, tray_from_cad
from tkrwear_cli.geometry.gmsh_session import gmsh_session
from tkrwear_cli.contact.rigid_parts import femoral_component, tray
from tkrwear_cli.geometry.tags import SurfaceTag

RNG = np.random.default_rng(20240607)


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------
def _sphere_step(path, R):
    with gmsh_session("sphere") as gmsh:
        gmsh.model.occ.addSphere(0, 0, 0, R)
        gmsh.model.occ.synchronize()
        gmsh.write(str(path))
    return path


def _u3(phi):
    return np.stack([np.zeros_like(phi), -np.sin(phi), -np.cos(phi)], axis=-1)


def _tube_centre(c, phi):
    """Tube-centre curve point (femur frame) of condyle c at sagittal angle phi (array)."""
    (cd, Rd, _), (cp, Rp, _) = c.pieces()
    r = c.coronal_radius_mm
    tt = math.radians(c.transition_deg)
    post = phi > tt
    C = np.where(post[:, None], np.r_[c.x_mm, cp][None], np.r_[c.x_mm, cd][None])
    a = np.where(post, Rp - r, Rd - r)
    return C + a[:, None] * _u3(phi), post


def _condyle_surface_point(c, phi, psi):
    """Outer surface point and its outward normal at (phi, psi) (femur frame)."""
    cen, _ = _tube_centre(c, phi)
    nrm = np.cos(psi)[:, None] * _u3(phi) + np.sin(psi)[:, None] * np.array([1.0, 0, 0])
    return cen + c.coronal_radius_mm * nrm, nrm


def _condyle_mesh(c, h, phi_range_deg=(-90.0, 150.0)):
    """Closed tessellation of one condyle: the outer half of the J-curve tube (|psi| <= 90),
    closed by the ribbon through the tube-centre curve and two flat end caps (a swept D)."""
    (cd, Rd, _), (cp, Rp, _) = c.pieces()
    r = c.coronal_radius_mm
    tt = math.radians(c.transition_deg)
    lo, hi = (math.radians(a) for a in phi_range_deg)
    phi = np.r_[np.linspace(lo, tt, max(2, int(math.ceil((tt - lo) * Rd / h))) + 1)[:-1],
                np.linspace(tt, hi, max(2, int(math.ceil((hi - tt) * Rp / h))) + 1)]
    npsi = int(math.ceil(math.pi * r / h)) + 1
    psi = np.linspace(-math.pi / 2, math.pi / 2, npsi)
    nphi = len(phi)
    cen, _ = _tube_centre(c, phi)
    ex = np.array([1.0, 0.0, 0.0])
    ring = []
    for j in range(npsi):  # outer arc
        ring.append(cen + r * (np.cos(psi[j]) * _u3(phi) + np.sin(psi[j]) * ex))
    for j in range(npsi - 2, 0, -1):  # chord (ribbon) back, interior points only
        ring.append(cen + r * np.sin(psi[j]) * ex)
    M = len(ring)
    V = np.stack(ring, axis=1).reshape(-1, 3)  # index i * M + j
    idx = lambda i, j: i * M + (j % M)  # noqa: E731
    tris = []
    for i in range(nphi - 1):
        for j in range(M):
            a, b, cc, d = idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j)
            tris += [(a, b, cc), (a, cc, d)]
    extra = []
    for i in (0, nphi - 1):  # end caps: fans from a point inside the D
        k = len(V) + len(extra)
        extra.append(cen[i] + 0.4 * r * _u3(phi[i : i + 1])[0])
        for j in range(M):
            tris.append((k, idx(i, j), idx(i, j + 1)))
    V = np.vstack([V, np.array(extra)])
    outer = np.zeros(len(tris), bool)  # triangles of the outer (articular) half tube
    jj = np.tile(np.repeat(np.arange(M), 2), nphi - 1)
    outer[: len(jj)] = jj < npsi - 1
    return np.asarray(V), np.asarray(tris), outer


def _condyle_points(c, n, delta_mm=2.0, phi_deg=(-50.0, 100.0), psi_deg=60.0):
    phi = np.radians(RNG.uniform(*phi_deg, n))
    psi = np.radians(RNG.uniform(-psi_deg, psi_deg, n))
    S, nrm = _condyle_surface_point(c, phi, psi)
    d = RNG.uniform(-delta_mm, delta_mm, n)
    return S + d[:, None] * nrm, d, nrm


# ----------------------------------------------------------------------------------------
# point-triangle kernel
# ----------------------------------------------------------------------------------------
def test_point_triangle_kernel_matches_brute_force():
    k = 4000
    A, B, C = (RNG.normal(size=(k, 3)) for _ in range(3))
    P = 2.0 * RNG.normal(size=(k, 3))
    b = closest_point_barycentric(P, A, B, C)
    assert np.all(b >= -1e-12) and np.allclose(b.sum(axis=1), 1.0)
    q = b[:, :1] * A + b[:, 1:2] * B + b[:, 2:] * C
    d = np.linalg.norm(P - q, axis=1)
    s = np.linspace(0, 1, 121)
    u, v = np.meshgrid(s, s)
    keep = (u + v) <= 1
    u, v = u[keep], v[keep]
    grid = A[:, None] + u[None, :, None] * (B - A)[:, None] + v[None, :, None] * (C - A)[:, None]
    dbf = np.linalg.norm(grid - P[:, None], axis=2).min(axis=1)
    assert np.all(d <= dbf + 1e-12)  # never worse than any sample point of the triangle
    assert np.all(dbf - d < 0.05 * np.linalg.norm(B - A, axis=1) + 0.05 * np.linalg.norm(C - A, axis=1))


# ----------------------------------------------------------------------------------------
# sphere (gmsh STEP tessellation)
# ----------------------------------------------------------------------------------------
def test_sphere_gap_sign_normal(tmp_path):
    R, h = 20.0, 0.8
    s = TriangulatedSurface.from_step(_sphere_step(tmp_path / "sphere.step", R), size_mm=h)
    assert s._geo.closed
    rho = s.max_enclosing_radius_mm
    # vertices on the sphere -> the inscribed polyhedron lies between radius
    # R_in = sqrt(R^2 - rho_enc^2) and R: 0 <= g_mesh - g_exact <= R - R_in ~ rho^2/(2R) = h_e^2/(8R)
    bound = R - math.sqrt(R**2 - rho**2)
    d = RNG.normal(size=(6000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    r = np.r_[RNG.uniform(0.5 * R, 1.5 * R, 3000), R + RNG.uniform(-0.5, 0.5, 3000)]
    X = d * r[:, None]
    g, n = s.gap_np(X)
    err = g - (r - R)
    assert err.min() >= -1e-9 and err.max() <= bound + 1e-9
    assert np.all(np.sign(g[np.abs(r - R) > bound]) == np.sign((r - R)[np.abs(r - R) > bound]))
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, d), -1, 1)))
    ang_bound = np.degrees(2 * math.asin(rho / R))
    assert ang.max() <= ang_bound
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    print(f"\nsphere R={R} h={h}: {s.n_triangles} tris, rho_enc={rho:.3f}, max err {err.max():.2e} mm "
          f"(bound {bound:.2e}, h_e^2/(8R)={(2 * rho) ** 2 / (8 * R):.2e}), max angle {ang.max():.2f} deg "
          f"(bound {ang_bound:.2f})")
    # on-surface points (vertices): g ~ 0, normal = pseudo-normal, pointing out
    gv, nv = s.gap_np(s.vertices[:200])
    assert np.abs(gv).max() < 1e-9 and np.all(np.einsum("ij,ij->i", nv, s.vertices[:200]) > 0)
    # transforms return new objects, shared trees, same result as moving the points
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t = np.array([3.0, -2.0, 1.0])
    s2 = s.transformed(Rz, t)
    assert s2 is not s and s2._index is s._index and np.allclose(s.translation, 0)
    g2, n2 = s2.gap_np(X @ Rz.T + t)
    assert np.allclose(g2, g, atol=1e-10) and np.allclose(n2, n @ Rz.T, atol=1e-9)
    g3, _ = s.gap_np(X @ Rz.T + t, transform=(Rz, t))
    assert np.allclose(g3, g, atol=1e-10)


def test_cube_edges_and_corners_sign(tmp_path):
    """Sharp convex edges/corners: the pseudo-normal sign is exact (no false inside)."""
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    T = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    T[::3] = T[::3][:, [0, 2, 1]]  # scramble the orientation: from_arrays must fix it
    s = TriangulatedSurface.from_arrays(V, T)
    X = RNG.uniform(-0.5, 1.5, size=(20000, 3))
    inside = np.all((X > 0) & (X < 1), axis=1)
    d_out = np.linalg.norm(X - np.clip(X, 0, 1), axis=1)
    d_in = np.minimum(X, 1 - X).min(axis=1)
    exact = np.where(inside, -d_in, d_out)
    g, n = s.gap_np(X)
    assert np.abs(g - exact).max() < 1e-12
    assert np.all(np.einsum("ij,ij->i", n, X - s.closest_points_np(X)) * np.sign(g) >= -1e-12)


# ----------------------------------------------------------------------------------------
# femoral condyles: tessellate the analytic surface, STL round trip, CAD femur pieces
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("flexion_deg", [0.0, 40.0])
def test_condyle_stl_round_trip_vs_analytic(tmp_path, flexion_deg):
    design = KneeDesign()
    med = femoral_component(design)[0]
    h = 0.8
    V, T, outer = _condyle_mesh(med, h)
    stl = tmp_path / "condyle.stl"
    meshio.write_points_cells(str(stl), V, [("triangle", T)], file_format="stl", binary=True)
    pieces = femur_from_cad(stl, design, flexion_deg=flexion_deg, offset_mm=(0.5, -1.0, 0.2))
    assert [p.acts_on for p in pieces] == [SurfaceTag.ARTICULAR_MEDIAL, SurfaceTag.ARTICULAR_LATERAL]
    assert pieces[0]._index is pieces[1]._index  # one shared body
    surf = pieces[0]
    assert surf._geo.closed
    ana = femoral_component(design, flexion_deg=flexion_deg, offset_mm=(0.5, -1.0, 0.2))[0]
    xi, d, nrm = _condyle_points(med, 4000)
    X = med.to_world_np(xi, translation=(0.5, -1.0, 0.2)) if flexion_deg == 0 else ana.to_world_np(xi)
    g_ana, n_ana = ana.gap_np(X)
    assert np.allclose(g_ana, d, atol=1e-9)  # the sampling is exact on the analytic surface
    g, n = surf.gap_np(X)
    # principal curvatures of the outer half tube are <= 1/r (coronal); bound kappa rho_enc^2 / 2,
    # +5 % for the higher-order terms, + float32 rounding of the STL (~1e-5 mm at 60 mm)
    kappa = 1.0 / med.coronal_radius_mm
    rho = surf._geo.r_enclosing[outer].max()  # the caps' fan triangles are far from the samples
    bound = 1.05 * 0.5 * kappa * rho**2 + 1e-5
    err = np.abs(g - g_ana)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, n_ana), -1, 1)))
    ang_bound = np.degrees(4 * kappa * rho)
    print(f"\ncondyle flex {flexion_deg}: {surf.n_triangles} tris, max |dg| {err.max():.2e} mm "
          f"(bound {bound:.2e}), max angle {ang.max():.3f} deg (bound {ang_bound:.3f})")
    assert err.max() <= bound
    assert np.all(np.sign(g[np.abs(d) > bound]) == np.sign(d[np.abs(d) > bound]))
    assert ang.max() <= ang_bound


def test_speed_report_200k_triangles():
    """Evaluations per second, 10k points within +-2 mm of a ~200k-triangle condyle."""
    med = femoral_component(KneeDesign())[0]
    V, T, _ = _condyle_mesh(med, 0.39)
    t0 = time.perf_counter()
    s = TriangulatedSurface.from_arrays(V, T)
    t_build = time.perf_counter() - t0
    assert s.n_triangles > 180_000
    rows = []
    for dmax in (0.2, 2.0):
        X, d, _ = _condyle_points(med, 10_000, delta_mm=dmax)
        t0 = time.perf_counter()
        g, _ = s.gap_np(X)
        dt = time.perf_counter() - t0
        rows.append((dmax, 10_000 / dt, np.abs(g - d).max()))
    print(f"\nspeed: {s.n_triangles} triangles, build {t_build:.2f} s; "
          + "; ".join(f"|g|<={a} mm: {b:,.0f} evals/s (max err {c:.1e} mm)" for a, b, c in rows))


# ----------------------------------------------------------------------------------------
# tray from CAD (PFC-type rim), against the analytic tray
# ----------------------------------------------------------------------------------------
def test_pfc_tray_from_step_vs_analytic(tmp_path):
    design = KneeDesign(lock=PfcRimLock())
    ins, lock = design.insert, design.lock
    W, D, rc = ins.insert_ml_width_mm, ins.insert_ap_depth_mm, ins.outline_corner_radius_mm
    w, hr = lock.rim_width_mm, lock.rim_height_mm
    step = tmp_path / "tray.step"
    with gmsh_session("tray") as gmsh:
        occ = gmsh.model.occ
        s_out = occ.addRectangle(-W / 2, -D / 2, -4.0, W, D, roundedRadius=rc)
        outer = [e for e in occ.extrude([(2, s_out)], 0, 0, 4.0 + hr) if e[0] == 3]
        s_in = occ.addRectangle(-W / 2 + w, -D / 2 + w, 0.0, W - 2 * w, D - 2 * w, roundedRadius=rc - w)
        inner = [e for e in occ.extrude([(2, s_in)], 0, 0, hr + 1.0) if e[0] == 3]
        occ.cut(outer, inner)
        occ.synchronize()
        gmsh.write(str(step))
    pieces = tray_from_cad(step, design, size_mm=0.5)
    assert [p.name for p in pieces] == ["tray_backside", "tray_rim"]
    ana = {p.acts_on: p for p in tray(design)}
    # backside: interior points, planar faces -> exact
    X = np.column_stack([RNG.uniform(-W / 2 + 8, W / 2 - 8, 2000), RNG.uniform(-D / 2 + 8, D / 2 - 8, 2000),
                         RNG.uniform(-0.5, 1.0, 2000)])
    g, n = pieces[0].gap_np(X)
    ga, _ = ana[SurfaceTag.BACKSIDE].gap_np(X)
    assert np.abs(g - ga).max() < 1e-9 and np.allclose(n[np.abs(g) > 1e-6], [0, 0, 1])
    # rim: points along the inner wall (incl. corners), inside and outside the rigid rim
    wall = ana[SurfaceTag.LOCK_RIM].parts[0]
    t = RNG.uniform(0, 2 * math.pi, 3000)
    P = np.column_stack([(W / 2) * np.cos(t), (D / 2) * np.sin(t), RNG.uniform(0.3, hr - 0.3, 3000)])
    # move radially until on the analytic wall, then offset along its normal
    gw, nw = wall.gap_np(P)
    for _ in range(30):
        P = P - gw[:, None] * nw
        gw, nw = wall.gap_np(P)
    dlt = RNG.uniform(-0.25, 0.5, 3000)
    X = P + dlt[:, None] * nw
    g, _ = pieces[1].gap_np(X)
    ga, _ = ana[SurfaceTag.LOCK_RIM].gap_np(X)
    surf = pieces[1]
    bound = surf.representation_error_bound_mm(1.0 / (rc - w)) * 1.05 + 1e-9
    print(f"\npfc tray: {surf.n_triangles} tris, rim max |dg| {np.abs(g - ga).max():.2e} mm (bound {bound:.2e})")
    assert np.abs(g - ga).max() <= bound
    groups = classify_tray_triangles(surf, design)
    assert len(groups[SurfaceTag.BACKSIDE]) > 0 and len(groups[SurfaceTag.LOCK_RIM]) > 0
    # the wrong lock kind finds no pin -> one-line error naming the field
    with pytest.raises(TkrwearError) as ei:
        tray_from_cad(surf, KneeDesign())
    assert "cad.tray_mesh" in str(ei.value) and "LOCK_PIN" in str(ei.value)
    assert "\n" not in str(ei.value)


# ----------------------------------------------------------------------------------------
# errors
# ----------------------------------------------------------------------------------------
def test_missing_files_one_line_errors(tmp_path):
    missing = tmp_path / "nope.stl"
    for call, needle in (
        (lambda: TriangulatedSurface.from_stl(missing, field_name="cad.femur_mesh"), "cad.femur_mesh"),
        (lambda: TriangulatedSurface.from_step(tmp_path / "nope.step", 0.5), "nope.step"),
        (lambda: femur_from_cad(missing), "cad.femur_mesh"),
        (lambda: tray_from_cad(missing, KneeDesign()), "cad.tray_mesh"),
    ):
        with pytest.raises(TkrwearError) as ei:
            call()
        msg = str(ei.value)
        assert needle in msg and "\n" not in msg and "not found" in msg
    toml = tmp_path / "d.toml"
    toml.write_text(f'[cad]\ntray_mesh = "{missing}"\n')
    with pytest.raises(TkrwearError) as ei:
        load_design(toml)
    msg = str(ei.value)
    assert "cad.tray_mesh" in msg and "nope.stl" in msg and "\n" not in msg
    # an open surface is refused with one line
    stl = tmp_path / "open.stl"
    meshio.write_points_cells(str(stl), np.eye(3), [("triangle", np.array([[0, 1, 2]]))], file_format="stl")
    with pytest.raises(TkrwearError) as ei:
        TriangulatedSurface.from_stl(stl, field_name="cad.femur_mesh")
    assert "not closed" in str(ei.value) and "\n" not in str(ei.value)
    # existing file validates and is stored resolved
    good = tmp_path / "good.stl"
    good.write_text("solid x\nendsolid x\n")
    d = KneeDesign.model_validate({"cad": {"femur_mesh": str(good)}})
    assert d.cad.femur_mesh == str(good.resolve()) and d.cad.tray_mesh is None
