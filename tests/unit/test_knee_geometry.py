"""Knee design configs, parametric insert meshes, rigid femur/tray pieces, STEP import."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import meshio
import numpy as np
import pytest

from tkrwear_cli.config.design import MESH_LEVEL_SIZE_MM, KneeDesign, load_design
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry.knee import (
    EXPECTED_TAGS,
    build_insert,
    build_insert_from_step,
    export_insert_step,
    insert_top_z,
)
from tkrwear_cli.contact.rigid_parts import (
    FemoralCondyle,
    RoundedRectWall,
    femoral_component,
    tray,
)
from tkrwear_cli.geometry.tags import SurfaceTag, VolumeTag

ROOT = Path(__file__).resolve().parents[2]
DESIGNS = ROOT / "configs" / "designs"


def _low(name: str, interference: float | None = None) -> KneeDesign:
    data = load_design(DESIGNS / f"{name}.toml").model_dump()
    data["mesh"].update(level="low", size_contact_mm=None)
    if interference is not None:
        data["lock"]["interference_mm"] = interference
    return KneeDesign.model_validate(data)


# ----------------------------------------------------------------------------------------
# configs
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["amk_dovetail", "pfc_lock"])
def test_design_files_validate_and_tables_match_model(name):
    path = DESIGNS / f"{name}.toml"
    raw = tomllib.loads(path.read_text())
    tables = {k for k, v in raw.items() if isinstance(v, dict)}
    assert tables == {"insert", "femur", "lock", "tray", "mesh"}
    d = load_design(path)
    assert d.mesh.size_contact_mm == pytest.approx(MESH_LEVEL_SIZE_MM[d.mesh.level])
    assert d.insert.nominal_thickness_mm == 10.0


def test_both_designs_share_insert_and_femur():
    a, p = load_design(DESIGNS / "amk_dovetail.toml"), load_design(DESIGNS / "pfc_lock.toml")
    assert a.insert == p.insert and a.femur == p.femur and a.tray == p.tray
    assert (a.lock.kind, p.lock.kind) == ("dovetail", "pfc_rim")


def test_mesh_size_from_level_unless_given():
    assert KneeDesign(mesh={"level": "high"}).mesh.size_contact_mm == 0.635
    assert KneeDesign(mesh={"level": "high", "size_contact_mm": 1.0}).mesh.size_contact_mm == 1.0


BAD = [
    ({"insert": {"dish_depth_mm": 7.0}}, "insert.dish_depth_mm"),
    ({"femur": {"condyle_spacing_mm": 60.0}}, "femur.condyle_spacing_mm"),
    ({"lock": {"kind": "pfc_rim", "rim_width_mm": 0.2, "interference_mm": 0.254}}, "lock.interference_mm"),
    ({"lock": {"kind": "pfc_rim", "rim_height_mm": 0.1, "interference_mm": 0.2}}, "lock.interference_mm"),
    ({"lock": {"kind": "dovetail", "interference_mm": 0.3}}, "lock.dovetail.interference_mm"),
    ({"insert": {"insert_ml_width_mm": -5.0}}, "insert.insert_ml_width_mm"),
    ({"femur": {"coronal_radius_mm": 30.0}}, "femur.coronal_radius_mm"),
    ({"lock": {"kind": "dovetail", "rail_height_mm": 6.0}}, "lock: height"),
    ({"insert": {"coronal_conformity_ratio": 1.6}}, "insert.coronal_conformity_ratio"),
    ({"insert": {"thickness_mm": 10.0}}, "insert.thickness_mm"),
    ({"lock": {"kind": "snap"}}, "lock"),
    ({"lock": {"kind": "dovetail", "interference_mm": 0.1, "rail_clearance_mm": 0.1}}, "lock.rail_clearance_mm"),
    ({"lock": {"kind": "dovetail", "pin_clearance_mm": 0.5, "pin_diameter_mm": 1.0}}, "lock.pin_clearance_mm"),
]


@pytest.mark.parametrize("data,field", BAD)
def test_impossible_geometry_refused_with_one_line_message(tmp_path, data, field):
    lines = []
    for table, kv in data.items():
        lines.append(f"[{table}]")
        for k, v in kv.items():
            lines.append(f"{k} = {v!r}".replace("'", '"'))
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(TkrwearError) as exc:
        load_design(path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(str(path))
    assert field in msg, msg


# ----------------------------------------------------------------------------------------
# meshes
# ----------------------------------------------------------------------------------------
CASES = {"amk": ("amk_dovetail", None), "pfc0": ("pfc_lock", 0.0), "pfc254": ("pfc_lock", 0.254)}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = {}
    tmp = tmp_path_factory.mktemp("knee")
    for key, (name, itf) in CASES.items():
        d = _low(name, itf)
        path = tmp / f"{key}.msh"
        out[key] = (d, build_insert(d, path), path)
    return out


def _triangles(path):
    m = meshio.read(path)
    conn, tags = [], []
    for i, c in enumerate(m.cells):
        if c.type == "triangle":
            conn.append(c.data)
            tags.append(m.cell_data["gmsh:physical"][i])
    return m, np.vstack(conn), np.concatenate(tags)


@pytest.mark.parametrize("key", list(CASES))
def test_low_mesh_tags_volume_backside(built, key):
    d, s, path = built[key]
    assert s["size_contact_mm"] == pytest.approx(1.397)
    for t in EXPECTED_TAGS[d.lock.kind]:
        assert s["triangles"].get(t.name, 0) > 0, t.name
    assert abs(s["volume_mesh_mm3"] / s["volume_occ_mm3"] - 1.0) < 0.02
    assert s["backside_max_abs_z_mm"] < 1e-9
    assert s["quality_minSICN"]["min"] > 0.05
    m, tri, tag = _triangles(path)
    assert set(np.unique(tag)) == {int(t) for t in EXPECTED_TAGS[d.lock.kind]}
    assert m.points.shape[0] == s["nodes"]
    tets = [i for i, c in enumerate(m.cells) if c.type == "tetra"]
    assert sum(len(m.cells[i].data) for i in tets) == s["tetrahedra"]
    assert all(np.all(m.cell_data["gmsh:physical"][i] == int(VolumeTag.PART)) for i in tets)
    back = np.unique(tri[tag == SurfaceTag.BACKSIDE])
    assert np.abs(m.points[back, 2]).max() < 1e-9
    W, D = d.insert.insert_ml_width_mm, d.insert.insert_ap_depth_mm
    assert s["bbox_mm"]["min"] == pytest.approx([-W / 2, -D / 2, 0.0], abs=1e-6)
    assert s["bbox_mm"]["max"] == pytest.approx([W / 2, D / 2, d.insert.nominal_thickness_mm], abs=1e-6)
    # articular nodes lie on the analytic plateau/dish surface
    art = np.unique(tri[(tag == SurfaceTag.ARTICULAR_MEDIAL) | (tag == SurfaceTag.ARTICULAR_LATERAL)])
    P = m.points[art]
    assert np.abs(insert_top_z(d, P[:, 0], P[:, 1]) - P[:, 2]).max() < 1e-5
    assert m.points[np.unique(tri[tag == SurfaceTag.ARTICULAR_MEDIAL]), 0].min() >= -1e-9
    assert m.points[np.unique(tri[tag == SurfaceTag.ARTICULAR_LATERAL]), 0].max() <= 1e-9


@pytest.mark.parametrize("key", list(CASES))
def test_rigid_parts_seat_on_the_mesh(built, key):
    """Tray pieces touch their facets at g = -interference .. 0; femur touches the dwell points."""
    d, _, path = built[key]
    m, tri, tag = _triangles(path)
    for piece in tray(d):
        nodes = np.unique(tri[tag == piece.acts_on])
        g, n = piece.gap_np(m.points[nodes])
        assert g.max() == pytest.approx(0.0, abs=1e-6), piece.name
        expect = 0.0 if piece.acts_on in (SurfaceTag.BACKSIDE, SurfaceTag.LOCK_PIN) else -d.lock.interference_mm
        assert g.min() == pytest.approx(expect, abs=1e-6), piece.name
        assert np.allclose(np.linalg.norm(n, axis=-1), 1.0)
    for c in femoral_component(d, 0.0):
        nodes = np.unique(tri[tag == c.acts_on])
        g, _ = c.gap_np(m.points[nodes])
        assert g.min() == pytest.approx(0.0, abs=1e-6)


def test_interference_changes_only_the_tray(built):
    s0, s1 = built["pfc0"][1], built["pfc254"][1]
    assert (s0["nodes"], s0["tetrahedra"], s0["triangles"]) == (s1["nodes"], s1["tetrahedra"], s1["triangles"])
    w0 = [p for p in tray(built["pfc0"][0]) if p.acts_on == SurfaceTag.LOCK_RIM][0]
    w1 = [p for p in tray(built["pfc254"][0]) if p.acts_on == SurfaceTag.LOCK_RIM][0]
    X = np.array([[0.0, 10.0, 1.0], [20.0, -5.0, 1.2]])
    assert np.allclose(w0.gap_np(X)[0] - w1.gap_np(X)[0], 0.254)


def test_build_is_deterministic(built, tmp_path):
    d, s, _ = built["amk"]
    s2 = build_insert(d, tmp_path / "again.msh")
    assert (s2["nodes"], s2["tetrahedra"], s2["triangles"]) == (s["nodes"], s["tetrahedra"], s["triangles"])


def test_step_round_trip_tags(built, tmp_path):
    for key in ("amk", "pfc0"):
        d, s, _ = built[key]
        step = export_insert_step(d, tmp_path / f"{key}.step")
        assert step.stat().st_size > 1000
        s2 = build_insert_from_step(step, d, tmp_path / f"{key}_step.msh")
        assert set(s2["triangles"]) == set(s["triangles"])
        assert {k: len(v) for k, v in s2["faces"].items()} == {k: len(v) for k, v in s["faces"].items()}
        assert s2["volume_occ_mm3"] == pytest.approx(s["volume_occ_mm3"], rel=1e-6)
        for name, n in s["triangles"].items():
            assert s2["triangles"][name] == pytest.approx(n, rel=0.1), name


def test_step_import_refuses_missing_file(tmp_path):
    with pytest.raises(TkrwearError, match="not found"):
        build_insert_from_step(tmp_path / "nope.step", KneeDesign(), tmp_path / "x.msh")


def test_previews_written(built, tmp_path):
    from tkrwear_cli.geometry.previews import render_previews

    d, _, path = built["amk"]
    paths = render_previews(path, d, femoral_component(d, 0.0), tmp_path)
    assert len(paths) == 3 and all(p.stat().st_size > 10_000 for p in paths)


# ----------------------------------------------------------------------------------------
# rigid parts against brute force
# ----------------------------------------------------------------------------------------
def _torus_points(c_yz, R, r, x0, phi, psi):
    """Points of a torus piece (sagittal angle phi, coronal angle psi), femur frame."""
    u = np.stack([-np.sin(phi), -np.cos(phi)], axis=-1)
    yz = c_yz + (R - r + r * np.cos(psi))[..., None] * u
    return np.concatenate([(x0 + r * np.sin(psi))[..., None], yz], axis=-1)


def _brute_distance(cond: FemoralCondyle, X: np.ndarray) -> np.ndarray:
    """Closest distance from world points X to the composite condyle surface by a
    point cloud search zoomed three times in parameter space."""
    r = cond.coronal_radius_mm
    out = np.full(len(X), np.inf)
    for k, x in enumerate(X):
        Rm = np.array([[1, 0, 0], [0, math.cos(math.radians(cond.flexion_deg)), -math.sin(math.radians(cond.flexion_deg))],
                       [0, math.sin(math.radians(cond.flexion_deg)), math.cos(math.radians(cond.flexion_deg))]])
        A = np.array([0.0, *cond.axis_yz])
        xf = Rm.T @ (x - A - np.asarray(cond.translation, float)) + A
        best = np.inf
        for c, R, (p0, p1) in cond.pieces():
            lo = np.array([p0, -math.pi / 2])
            hi = np.array([p1, math.pi / 2])
            for _ in range(4):
                phi, psi = np.meshgrid(np.linspace(lo[0], hi[0], 161), np.linspace(lo[1], hi[1], 161), indexing="ij")
                P = _torus_points(c, R, r, cond.x_mm, phi, psi)
                dist = np.linalg.norm(P - xf, axis=-1)
                i, j = np.unravel_index(np.argmin(dist), dist.shape)
                dphi, dpsi = (hi - lo) / 160 * 3
                lo = np.maximum([phi[i, j] - dphi, psi[i, j] - dpsi], [p0, -math.pi / 2])
                hi = np.minimum([phi[i, j] + dphi, psi[i, j] + dpsi], [p1, math.pi / 2])
            best = min(best, dist[i, j])
        out[k] = best
    return out


@pytest.mark.parametrize("flexion", [0.0, 20.0, 45.0])
def test_condyle_gap_matches_brute_force(flexion):
    d = KneeDesign()
    rng = np.random.default_rng(1)
    for cond in femoral_component(d, flexion, offset_mm=(0.3, -1.2, 0.5)):
        # sample surface points, push them along the normal by t in [-3, 3] mm
        X, T = [], []
        for c, R, (p0, p1) in cond.pieces():
            phi = rng.uniform(max(p0, math.radians(-40)), min(p1, math.radians(100)), 12)
            psi = rng.uniform(-1.0, 1.0, 12)
            S = _torus_points(c, R, cond.coronal_radius_mm, cond.x_mm, phi, psi)
            tube = _torus_points(c, R - cond.coronal_radius_mm, 0.0, cond.x_mm, phi, psi)  # tube centres
            nrm = (S - tube) / np.linalg.norm(S - tube, axis=-1)[:, None]
            t = rng.uniform(-3, 3, 12)
            X.append(cond.to_world_np(S + t[:, None] * nrm))
            T.append(t)
        X, T = np.vstack(X), np.concatenate(T)
        g, n = cond.gap_np(X)
        assert np.allclose(g, T, atol=1e-9)
        bf = _brute_distance(cond, X)
        assert np.abs(np.abs(g) - bf).max() < 1e-3
        assert np.allclose(np.linalg.norm(n, axis=-1), 1.0)
        # the normal points from the surface to the point for g > 0
        foot = X - g[:, None] * n
        g_foot, _ = cond.gap_np(foot)
        assert np.abs(g_foot).max() < 1e-9


def test_condyle_profile_is_c1_at_transition():
    cond = femoral_component(KneeDesign(), 0.0)[0]
    (cd, Rd, (_, tt)), (cp, Rp, _) = cond.pieces()
    u = np.array([-math.sin(tt), -math.cos(tt)])
    assert np.allclose(cd + Rd * u, cp + Rp * u)
    # gap continuous across the dividing line
    P = cd + (Rd + 1.0) * u
    eps = 1e-7 * np.array([u[1], -u[0]])
    X = np.array([[cond.x_mm, *(P + eps)], [cond.x_mm, *(P - eps)]])
    g, _ = cond.gap_np(X)
    assert g == pytest.approx([1.0, 1.0], abs=1e-6)


def test_rim_wall_matches_brute_force():
    d = KneeDesign(lock={"kind": "pfc_rim", "interference_mm": 0.1})
    rim = [p for p in tray(d) if p.acts_on == SurfaceTag.LOCK_RIM][0]
    wall: RoundedRectWall = rim.parts[0]
    # dense boundary curve of the rounded rectangle
    bx, by, rc = wall.half_x_mm, wall.half_y_mm, wall.corner_mm
    s = np.linspace(0, 2 * math.pi, 200_001)
    cx, cy = (bx - rc) * np.sign(np.cos(s)), (by - rc) * np.sign(np.sin(s))
    curve = np.column_stack([cx + rc * np.cos(s), cy + rc * np.sin(s)])
    curve = np.vstack([curve, np.column_stack([np.linspace(-bx + rc, bx - rc, 100_001), np.full(100_001, by)]),
                       np.column_stack([np.linspace(-bx + rc, bx - rc, 100_001), np.full(100_001, -by)]),
                       np.column_stack([np.full(100_001, bx), np.linspace(-by + rc, by - rc, 100_001)]),
                       np.column_stack([np.full(100_001, -bx), np.linspace(-by + rc, by - rc, 100_001)])])
    rng = np.random.default_rng(2)
    X = np.column_stack([rng.uniform(-bx - 3, bx + 3, 300), rng.uniform(-by - 3, by + 3, 300), rng.uniform(0, 2, 300)])
    g, n = wall.gap_np(X)
    near = np.abs(g) < 4
    bf = np.array([np.min(np.hypot(*(curve - x[:2]).T)) for x in X[near]])
    assert np.abs(np.abs(g[near]) - bf).max() < 1e-3
    inside = (np.abs(X[:, 0]) < bx - rc) & (np.abs(X[:, 1]) < by - rc)
    assert np.all(g[inside] > 0)


def test_dovetail_rail_and_pin_brute_force():
    d = KneeDesign(lock={"kind": "dovetail", "interference_mm": 0.2})
    rail = [p for p in tray(d) if p.acts_on == SurfaceTag.LOCK_DOVETAIL_MEDIAL][0]
    lock, W = d.lock, d.insert.insert_ml_width_mm
    h, e = lock.rail_height_mm, lock.rail_height_mm * math.tan(math.radians(lock.undercut_deg))
    xr = W / 2 - lock.rail_width_mm
    n = rail.parts[1]._n()
    # the rail body in the x-z plane: slanted wall shifted by the interference, top at z = h
    a = np.array([xr + e, 0.0]) + 0.2 * n[[0, 2]]
    b = np.array([xr, h]) + 0.2 * n[[0, 2]]
    b = a + (b - a) * (h - a[1]) / (b[1] - a[1])  # wall end on the top plane
    t = np.linspace(0, 1, 100_001)[:, None]
    wall_pts = a + t * (b - a)
    top_pts = np.column_stack([np.linspace(b[0], W / 2 + 5, 100_001), np.full(100_001, h)])
    cloud = np.vstack([wall_pts, top_pts])
    rng = np.random.default_rng(3)
    # PE-side points in the wall's and the top's normal regions
    X = np.column_stack([rng.uniform(xr - 2, xr + 0.5, 200), np.zeros(200), rng.uniform(0.2, h - 0.5, 200)])
    X = np.vstack([X, np.column_stack([rng.uniform(xr + 1.5, W / 2, 100), np.zeros(100), rng.uniform(h, h + 2, 100)])])
    g, _ = rail.gap_np(X)
    dist = [np.hypot(*(cloud - x[[0, 2]]).T) for x in X]
    bf = np.array([dd.min() for dd in dist])
    # points whose closest point is the rail's edge (wall/top corner) are in the vertex
    # region where max-of-planes is only a lower bound (documented): compare the others
    at_edge = np.array([np.hypot(*(cloud[np.argmin(dd)] - b)) < 1e-3 for dd in dist])
    outside = (g > 0) & ~at_edge
    assert outside.sum() > 100
    assert np.abs(g[outside] - bf[outside]).max() < 1e-3
    assert np.all(g[at_edge & (g > 0)] <= bf[at_edge & (g > 0)] + 1e-9)
    assert np.all(g[~outside] >= -bf[~outside] - 1e-3)
    pin = [p for p in tray(d) if p.acts_on == SurfaceTag.LOCK_PIN][0]
    g, n = pin.gap_np(np.array([[5.0, 0.0, 2.0], [0.0, 3.5, 1.0]]))
    assert g == pytest.approx([2.0, 0.5])


def test_lock_clearances_open_the_gap_by_their_size():
    """pin_clearance_mm shrinks the rigid pin, rail_clearance_mm moves the rail walls away: at an insert point
    on the size-on-size face the gap is the clearance (exact for planes and cylinders)."""
    tight = KneeDesign(lock={"kind": "dovetail"})
    loose = KneeDesign(lock={"kind": "dovetail", "pin_clearance_mm": 0.15, "rail_clearance_mm": 0.08})
    by_tag = lambda d, tag: [p for p in tray(d) if p.acts_on == tag][0]  # noqa: E731
    X_pin = np.array([[3.0, 0.0, 2.0], [0.0, -3.0, 4.0]])  # on the 6 mm pin hole, below the 5 mm cap
    g0, _ = by_tag(tight, SurfaceTag.LOCK_PIN).gap_np(X_pin)
    g1, _ = by_tag(loose, SurfaceTag.LOCK_PIN).gap_np(X_pin)
    assert np.allclose(g0, 0.0, atol=1e-12) and np.allclose(g1, 0.15, atol=1e-12)
    lock, W = tight.lock, tight.insert.insert_ml_width_mm
    e = lock.rail_height_mm * math.tan(math.radians(lock.undercut_deg))
    x_face = W / 2 - lock.rail_width_mm + e  # the insert's dovetail face at z = 0, medial side
    X_rail = np.array([[x_face - 0.01 * e, 5.0, 0.01 * lock.rail_height_mm]])
    r0 = by_tag(tight, SurfaceTag.LOCK_DOVETAIL_MEDIAL).gap_np(X_rail)[0]
    r1 = by_tag(loose, SurfaceTag.LOCK_DOVETAIL_MEDIAL).gap_np(X_rail)[0]
    assert r0 == pytest.approx(0.0, abs=1e-9) and r1 == pytest.approx(0.08, abs=1e-9)


def test_ufl_gap_equals_numpy_gap():
    import dolfinx_solver  # noqa: F401  (before dolfinx)
    import ufl
    from dolfinx import fem, mesh
    from mpi4py import MPI

    msh = mesh.create_box(MPI.COMM_SELF, [[-34.13, -20.29, 0.11], [34.0, 20.0, 12.0]], [6, 4, 3], mesh.CellType.tetrahedron)
    X = ufl.SpatialCoordinate(msh)
    V = fem.functionspace(msh, ("Lagrange", 1))
    Vv = fem.functionspace(msh, ("Lagrange", 1, (3,)))
    pts = V.tabulate_dof_coordinates()
    ptsv = Vv.tabulate_dof_coordinates()
    pieces = femoral_component(KneeDesign(), 30.0, (0.2, 1.0, 0.4))
    pieces += tray(KneeDesign()) + tray(KneeDesign(lock={"kind": "pfc_rim", "interference_mm": 0.1}))
    for p in pieces:
        g, n = p.gap_ufl(X)
        g_np, _ = p.gap_np(pts)
        _, n_np = p.gap_np(ptsv)
        fg = fem.Function(V)
        fg.interpolate(fem.Expression(g, V.element.interpolation_points))
        assert np.allclose(fg.x.array, g_np, atol=1e-9), p.name
        if ufl.domain.extract_domains(n):
            fn = fem.Function(Vv)
            fn.interpolate(fem.Expression(n, Vv.element.interpolation_points))
            n_ufl = fn.x.array.reshape(-1, 3)
        else:  # constant normal (plane)
            n_ufl = np.broadcast_to([float(c) for c in n], n_np.shape)
        assert np.allclose(n_ufl, n_np, atol=1e-9), p.name


def test_an_insert_without_articular_faces_is_refused_before_meshing(tmp_path):
    """At sagittal conformity 1.2 the builder's faces cannot be tagged articular (found by the
    conformity study, issue 17): refused with one line instead of a mesh simulate cannot use."""
    from conftest import amk_config
    from tkrwear_cli.geometry.knee import build_insert

    cfg = amk_config(insert={"sagittal_conformity_ratio": 1.2}, mesh={"level": "low"})
    with pytest.raises(TkrwearError, match=r"insert.sagittal_conformity_ratio = 1.2: the built insert has no "
                                           r"ARTICULAR_MEDIAL / ARTICULAR_LATERAL face"):
        build_insert(cfg, tmp_path / "insert.msh")
    assert not (tmp_path / "insert.msh").exists()
