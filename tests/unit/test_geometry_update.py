"""Worn-geometry update (tkrwear_cli.wear.geometry_update): mesh motion, volumes, files.

Box meshes are built with gmsh here; expected values are analytic: a flat face moved along its
normal loses exactly depth x area, and on a flat face the P1 volume between the old and the new
surface is sum(depth NA) (seed eq. 17 areas), so both volume measures agree to rounding there.
The knee insert checks the curved case, where they differ by O(depth / radius).
"""

from __future__ import annotations

import math
from pathlib import Path

import meshio
import numpy as np
import pytest

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry.gmsh_session import gmsh_session
from tkrwear_cli.wear.frames import nodal_areas
from tkrwear_cli.wear.geometry_update import (check_no_inversion, depth_volume_mm3, mesh_volume_mm3,
                                              orient_triangles, read_tagged_msh, surface_normals,
                                              tet_volume_ratio, volume_lost_mm3, worn_mesh,
                                              write_stl, write_worn_msh)

ROOT = Path(__file__).resolve().parents[2]
L, W, H = 10.0, 8.0, 4.0  # box (mm)
TOP, BOTTOM, SIDE = 1, 2, 3  # physical tags written by _box


def _box(path, h=1.0):
    """A gmsh 4.1 box [0,L]x[0,W]x[0,H], tets tag 100, faces tagged TOP/BOTTOM/SIDE."""
    with gmsh_session("box") as g:
        occ = g.model.occ
        v = occ.addBox(0, 0, 0, L, W, H)
        occ.synchronize()
        groups = {TOP: [], BOTTOM: [], SIDE: []}
        for _, f in g.model.getBoundary([(3, v)], oriented=False):
            z = occ.getCenterOfMass(2, f)[2]
            groups[TOP if abs(z - H) < 1e-9 else BOTTOM if abs(z) < 1e-9 else SIDE].append(f)
        for tag, faces in groups.items():
            g.model.addPhysicalGroup(2, faces, tag=tag)
        g.model.addPhysicalGroup(3, [v], tag=100)
        g.option.setNumber("Mesh.MeshSizeMin", h)
        g.option.setNumber("Mesh.MeshSizeMax", h)
        g.model.mesh.generate(3)
        g.option.setNumber("Mesh.MshFileVersion", 4.1)
        g.write(str(path))
    return path


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    path = _box(tmp_path_factory.mktemp("box") / "box.msh")
    m = read_tagged_msh(path)
    tri = m.triangles(TOP)
    s = m.nodes(TOP)
    n = surface_normals(m.points, tri, m.tets)[s]
    na = nodal_areas(m.points, tri)[s]
    return {"path": path, "mesh": m, "tri": tri, "s": s, "n": n, "na": na, "fixed": m.nodes(BOTTOM)}


def _gauss(xy, centre, depth, sigma):
    r2 = ((xy - np.asarray(centre)) ** 2).sum(axis=1)
    return depth * np.exp(-r2 / (2 * sigma**2))


# ---------------------------------------------------------------- normals

def test_box_normals_point_out_whatever_the_winding(box):
    m = box["mesh"]
    tri = np.concatenate([m.triangles(TOP, BOTTOM, SIDE)])
    rng = np.random.default_rng(0)
    flip = rng.random(len(tri)) < 0.5
    scrambled = tri.copy()
    scrambled[flip] = scrambled[flip][:, [0, 2, 1]]
    fixed = orient_triangles(m.points, scrambled, m.tets)
    c = m.points[fixed].mean(axis=1)
    fn = np.cross(m.points[fixed[:, 1]] - m.points[fixed[:, 0]], m.points[fixed[:, 2]] - m.points[fixed[:, 0]])
    assert np.all(np.einsum("ij,ij->i", fn, c - [L / 2, W / 2, H / 2]) > 0)
    # top face alone: exactly +z at every node (also on its edges)
    n_top = surface_normals(m.points, scrambled[np.isin(scrambled, box["s"]).all(axis=1)], m.tets)[box["s"]]
    np.testing.assert_allclose(n_top, np.tile([0, 0, 1.0], (len(box["s"]), 1)), atol=1e-12)
    # closed surface without tets: the signed volume decides (here: all flipped -> restored)
    inward = orient_triangles(m.points, fixed, m.tets)[:, [0, 2, 1]]
    np.testing.assert_array_equal(orient_triangles(m.points, inward), fixed)
    # unused points get a zero normal
    assert np.all(surface_normals(m.points, m.triangles(TOP))[m.nodes(BOTTOM)] == 0)


def test_triangle_that_is_not_a_boundary_face_is_refused(box):
    m = box["mesh"]
    corners = [int(np.argmin(np.linalg.norm(m.points - c, axis=1))) for c in ([0, 0, 0], [L, W, H], [L, 0, 0])]
    with pytest.raises(TkrwearError, match="not a face"):
        orient_triangles(m.points, np.array([corners]), m.tets)
    all_faces = np.sort(m.tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    uniq, c2 = np.unique(all_faces, axis=0, return_counts=True)
    interior = uniq[np.flatnonzero(c2 == 2)[0]]
    with pytest.raises(TkrwearError, match="interior face"):
        orient_triangles(m.points, interior[None, :], m.tets)


# ---------------------------------------------------------------- mesh motion and volumes

def test_zero_depth_leaves_geometry_unchanged_exactly(box):
    m = box["mesh"]
    before = m.points.copy()
    new = worn_mesh(m.points, m.tets, box["s"], np.zeros(len(box["s"])), box["n"], box["fixed"])
    assert new is not m.points
    np.testing.assert_array_equal(new, before)
    np.testing.assert_array_equal(m.points, before)
    assert volume_lost_mm3(m.points, new, m.tets) == 0.0


def test_mesh_volume_of_box(box):
    assert mesh_volume_mm3(box["mesh"].points, box["mesh"].tets) == pytest.approx(L * W * H, rel=1e-12)


def test_uniform_depth_on_top_face_loses_depth_times_area(box):
    m, s = box["mesh"], box["s"]
    t = 0.1
    before = m.points.copy()
    new = worn_mesh(m.points, m.tets, s, np.full(len(s), t), box["n"], box["fixed"])
    np.testing.assert_array_equal(m.points, before)  # pure
    lost = volume_lost_mm3(m.points, new, m.tets)
    dvol = depth_volume_mm3(np.full(len(s), t), box["na"])
    assert lost == pytest.approx(t * L * W, rel=0.005)
    assert dvol == pytest.approx(lost, rel=0.02)
    assert abs(lost - t * L * W) / (t * L * W) < 1e-12  # measured: exact to rounding
    assert mesh_volume_mm3(m.points, m.tets) - mesh_volume_mm3(new, m.tets) == pytest.approx(lost, rel=1e-10)
    np.testing.assert_allclose(new[s, 2], H - t, atol=1e-12)
    np.testing.assert_array_equal(new[box["fixed"]], m.points[box["fixed"]])
    # the x, y components are prescribed 0 everywhere: only z moves, between 0 and -t
    # (maximum principle), close to the linear profile (graph Laplacian: not exactly linear)
    np.testing.assert_array_equal(new[:, :2], m.points[:, :2])
    uz = new[:, 2] - m.points[:, 2]
    assert np.all(uz <= 0) and np.all(uz >= -t - 1e-15)
    assert np.abs(uz + t * m.points[:, 2] / H).max() < 0.2 * t
    assert check_no_inversion(m.points, new, m.tets) > 0.9


def test_gaussian_scar_volumes_agree_and_no_tet_inverts(box):
    """A 0.2 mm deep scar (sigma 1.5 mm) on a 1 mm mesh."""
    m, s = box["mesh"], box["s"]
    d0, sigma = 0.2, 1.5
    depth = _gauss(m.points[s, :2], (L / 2, W / 2), d0, sigma)
    new = worn_mesh(m.points, m.tets, s, depth, box["n"], box["fixed"])
    lost = volume_lost_mm3(m.points, new, m.tets)
    dvol = depth_volume_mm3(depth, box["na"])
    assert lost == pytest.approx(dvol, rel=0.02)
    assert abs(lost - dvol) / dvol < 1e-10  # flat face: the P1 volume IS sum(depth NA)
    # the continuous scar volume, truncated to the face, within the P1 discretisation error
    exact = d0 * 2 * math.pi * sigma**2 * math.erf(L / 2 / (sigma * math.sqrt(2))) * math.erf(W / 2 / (sigma * math.sqrt(2)))
    assert lost == pytest.approx(exact, rel=0.02)
    r = tet_volume_ratio(m.points, new, m.tets)
    assert r.min() > 0.5
    # the interior follows smoothly: between the extremes of the surface displacement
    assert np.all(new[:, 2] - m.points[:, 2] >= -d0 - 1e-12) and np.all(new[:, 2] - m.points[:, 2] <= 1e-12)
    # sides move in their plane only (z), so the volume is only removed under the scar
    side = np.setdiff1d(m.nodes(SIDE), np.r_[s, box["fixed"]])
    np.testing.assert_allclose(new[side, :2], m.points[side, :2], atol=1e-12)


def test_cg_matches_direct(box):
    m, s = box["mesh"], box["s"]
    depth = _gauss(m.points[s, :2], (3.0, 5.0), 0.15, 2.0)
    a = worn_mesh(m.points, m.tets, s, depth, box["n"], box["fixed"], solver="direct")
    b = worn_mesh(m.points, m.tets, s, depth, box["n"], box["fixed"], solver="cg")
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_too_deep_scar_raises(box):
    m, s = box["mesh"], box["s"]
    depth = _gauss(m.points[s, :2], (L / 2, W / 2), 3.5, 0.7)
    with pytest.raises(TkrwearError, match="inverted"):
        worn_mesh(m.points, m.tets, s, depth, box["n"], box["fixed"])


def test_node_in_surface_and_fixed_takes_the_surface_displacement(box):
    m, s = box["mesh"], box["s"]
    both = np.intersect1d(s, m.nodes(SIDE))  # top edges
    new = worn_mesh(m.points, m.tets, s, np.full(len(s), 0.05), box["n"], np.r_[box["fixed"], both])
    np.testing.assert_allclose(new[both, 2], H - 0.05, atol=1e-12)


@pytest.mark.parametrize("kw, msg", [
    ({"depth_mm": "neg"}, "depth_mm"),
    ({"normals": "short"}, "unit vectors"),
    ({"surface_nodes": "dup"}, "distinct"),
    ({"solver": "magic"}, "solver"),
])
def test_bad_inputs_refused(box, kw, msg):
    m, s = box["mesh"], box["s"]
    args = {"surface_nodes": s, "depth_mm": np.full(len(s), 0.01), "normals": box["n"], "solver": "auto"}
    if kw.get("depth_mm") == "neg":
        args["depth_mm"] = -args["depth_mm"]
    if kw.get("normals") == "short":
        args["normals"] = 0.5 * box["n"]
    if kw.get("surface_nodes") == "dup":
        args["surface_nodes"] = np.r_[s[:-1], s[0]]
    if "solver" in kw:
        args["solver"] = kw["solver"]
    with pytest.raises(TkrwearError, match=msg):
        worn_mesh(m.points, m.tets, args["surface_nodes"], args["depth_mm"], args["normals"], box["fixed"],
                  solver=args["solver"])


def test_depth_volume_shapes_checked():
    assert depth_volume_mm3([0.1, 0.2], [2.0, 3.0]) == pytest.approx(0.8)
    with pytest.raises(TkrwearError):
        depth_volume_mm3([0.1, 0.2], [2.0])


# ---------------------------------------------------------------- files

def test_written_msh_rereads_with_same_tags(box, tmp_path):
    m, s = box["mesh"], box["s"]
    depth = _gauss(m.points[s, :2], (L / 2, W / 2), 0.2, 1.5)
    new = worn_mesh(m.points, m.tets, s, depth, box["n"], box["fixed"])
    dst = write_worn_msh(box["path"], new, tmp_path / "worn.msh")
    # the node order of meshio is the $Nodes order the rewrite uses
    np.testing.assert_array_equal(meshio.read(box["path"]).points, m.points)
    w = read_tagged_msh(dst)
    np.testing.assert_array_equal(w.points, new)  # full double precision
    np.testing.assert_array_equal(w.tets, m.tets)
    assert w.triangles_by_tag.keys() == m.triangles_by_tag.keys()
    for tag in m.triangles_by_tag:
        np.testing.assert_array_equal(w.triangles_by_tag[tag], m.triangles_by_tag[tag])
    # only coordinate lines differ
    a, b = box["path"].read_text().splitlines(), dst.read_text().splitlines()
    assert len(a) == len(b)
    assert a[:a.index("$Nodes")] == b[:b.index("$Nodes")]
    assert a[a.index("$EndNodes"):] == b[b.index("$EndNodes"):]
    # gmsh reads the physical groups back
    with gmsh_session("reread") as g:
        g.open(str(dst))
        groups = sorted(g.model.getPhysicalGroups())
        node_tags, xyz, _ = g.model.mesh.getNodes()
    assert groups == sorted([(2, TOP), (2, BOTTOM), (2, SIDE), (3, 100)])
    assert len(node_tags) == len(new)
    assert mesh_volume_mm3(w.points, w.tets) == pytest.approx(L * W * H - volume_lost_mm3(m.points, new, m.tets),
                                                              rel=1e-12)


def test_worn_msh_reads_in_dolfinx(box, tmp_path):
    pytest.importorskip("dolfinx_solver")
    import dolfinx_solver  # noqa: F401  (must precede dolfinx)
    import dolfinx.io.gmsh as dgmsh
    from mpi4py import MPI

    m, s = box["mesh"], box["s"]
    new = worn_mesh(m.points, m.tets, s, np.full(len(s), 0.1), box["n"], box["fixed"])
    dst = write_worn_msh(box["path"], new, tmp_path / "worn.msh")
    with gmsh_session("dolfinx") as g:
        g.open(str(dst))
        md = dgmsh.model_to_mesh(g.model, MPI.COMM_SELF, 0, gdim=3)
    assert md.mesh.topology.index_map(3).size_global == len(m.tets)
    assert set(np.unique(md.facet_tags.values)) == {TOP, BOTTOM, SIDE}
    assert md.mesh.geometry.x[:, 2].max() == pytest.approx(H - 0.1, abs=1e-12)


def test_write_msh_refuses_wrong_point_count_and_binary(box, tmp_path):
    m = box["mesh"]
    with pytest.raises(TkrwearError, match="nodes"):
        write_worn_msh(box["path"], m.points[:-1], tmp_path / "x.msh")
    binary = tmp_path / "bin.msh"
    text = box["path"].read_text().replace("4.1 0 8", "4.1 1 8", 1)
    binary.write_text(text)
    with pytest.raises(TkrwearError, match="ASCII"):
        write_worn_msh(binary, m.points, tmp_path / "y.msh")
    assert not (tmp_path / "y.msh").exists()


def test_write_stl_roundtrip(box, tmp_path):
    m = box["mesh"]
    tri = orient_triangles(m.points, m.triangles(TOP, BOTTOM, SIDE), m.tets)
    path = write_stl(m.points, tri, tmp_path / "s.stl")
    assert path.stat().st_size == 84 + 50 * len(tri)
    st = meshio.read(path)
    assert st.cells[0].data.shape == tri.shape
    v = st.points[st.cells[0].data]
    np.testing.assert_allclose(v, m.points[tri].astype(np.float32), atol=1e-6)


# ---------------------------------------------------------------- knee insert (curved dish)

def test_knee_insert_dish_scar(tmp_path):
    """0.2 mm scars on both dishes of the low AMK insert, every non-articular face fixed."""
    from tkrwear_cli.config.design import KneeDesign, load_design
    from tkrwear_cli.geometry.knee import build_insert, dish_centres
    from tkrwear_cli.geometry.tags import SurfaceTag as T

    data = load_design(ROOT / "configs" / "designs" / "amk_dovetail.toml").model_dump()
    data["mesh"].update(level="low", size_contact_mm=None)
    design = KneeDesign.model_validate(data)
    msh = tmp_path / "insert.msh"
    build_insert(design, msh)
    m = read_tagged_msh(msh)
    art = (T.ARTICULAR_MEDIAL, T.ARTICULAR_LATERAL)
    tri = m.triangles(*art)
    s = m.nodes(*art)
    fixed = m.nodes(*[t for t in m.triangles_by_tag if t not in (int(a) for a in art)])
    n = surface_normals(m.points, tri, m.tets)[s]
    assert np.all(n[:, 2] > 0.5)  # the dishes face up, out of the insert
    na = nodal_areas(m.points, tri)[s]
    depth = sum(_gauss(m.points[s, :2], (xc, yc), 0.2, 4.0) for xc, yc, _ in dish_centres(design).values())
    new = worn_mesh(m.points, m.tets, s, depth, n, fixed)
    lost = volume_lost_mm3(m.points, new, m.tets)
    dvol = depth_volume_mm3(depth, na)
    # concave dish: the surface offset into the material is larger, lost > sum(depth NA) by ~depth/R
    assert lost == pytest.approx(dvol, rel=0.02)
    assert lost > dvol
    assert tet_volume_ratio(m.points, new, m.tets).min() > 0
    dst = write_worn_msh(msh, new, tmp_path / "worn.msh")
    w = read_tagged_msh(dst)
    assert {t: len(v) for t, v in w.triangles_by_tag.items()} == {t: len(v) for t, v in m.triangles_by_tag.items()}
    np.testing.assert_array_equal(w.points, new)
