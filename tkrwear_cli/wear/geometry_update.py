"""Worn-geometry update of the insert mesh and wear-volume accounting (pure NumPy/SciPy).

Seed section 3.5.3 / Figure 23: after each geometric update interval (0.25 Mc for the new wear
model, 0.5 Mc for the Archard identification of section 3.4) the surface nodes are moved into
the material along their normals by the wear depth plus the creep depth, and the FE model is
re-run on the revised geometry. Here:

* :func:`surface_normals` gives area-weighted vertex normals pointing out of the volume;
* :func:`worn_mesh` moves the worn-surface nodes by ``-depth * n`` and extends the displacement
  smoothly into the interior (a weighted graph-Laplace problem) with the nodes that must not
  move held fixed; it refuses (``TkrwearError``) an update that inverts a tetrahedron;
* :func:`mesh_volume_mm3`, :func:`volume_lost_mm3` and :func:`depth_volume_mm3` are the two
  ways of measuring the removed volume (the seed measured the mesh volume difference with a
  Delaunay wrap in Matlab; ``sum(depth NA)`` is the wear law's own volume). On a flat face
  with normal displacement they are equal to rounding; on a curved face they differ by
  O(depth x curvature);
* :func:`write_worn_msh` rewrites the coordinates of a gmsh 4.1 ASCII file in place of the
  ``$Nodes`` block, keeping every entity, element and physical tag byte for byte, and
  :func:`write_stl` writes a triangle surface for inspection.

Node numbering: a "node index" is the 0-based position of the node in the ``$Nodes`` block of
the .msh file (the order of ``meshio.read(path).points``, docs/fields.md ``node_ids``).

Creep changes the geometry but removes no material: pass ``depth = wear + creep`` to
:func:`worn_mesh`, but count only the wear depth in a wear volume.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.io.atomic import atomic_path
from tkrwear_cli.io.meshfiles import read_mesh

#: tetrahedron faces as local vertex triples, face j is opposite vertex j
_TET_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


# ----------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------
def _points(points, name="points") -> np.ndarray:
    x = np.asarray(points, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise TkrwearError(f"{name}: expected shape (N, 3), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise TkrwearError(f"{name}: expected finite coordinates, found NaN or inf")
    return x


def _cells(cells, nv: int, n_points: int, name: str) -> np.ndarray:
    c = np.asarray(cells)
    if c.ndim != 2 or c.shape[1] != nv or not np.issubdtype(c.dtype, np.integer):
        raise TkrwearError(f"{name}: expected an integer array of shape (m, {nv}), got {c.dtype} {c.shape}")
    if c.size and (c.min() < 0 or c.max() >= n_points):
        raise TkrwearError(f"{name}: node indices must lie in [0, {n_points - 1}]")
    return c.astype(np.int64, copy=False)


def _signed_vol6(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Six times the signed volume of each tetrahedron."""
    p0 = x[tets[:, 0]]
    return np.einsum("ij,ij->i", np.cross(x[tets[:, 1]] - p0, x[tets[:, 2]] - p0), x[tets[:, 3]] - p0)


# ----------------------------------------------------------------------------------------
# normals
# ----------------------------------------------------------------------------------------
def _face_keys(tri_sorted: np.ndarray, n: int) -> np.ndarray:
    t = tri_sorted.astype(np.int64)
    if n > 2_000_000:
        raise TkrwearError(f"surface_normals: {n} nodes exceed the face-key range (2e6)")
    return (t[:, 0] * n + t[:, 1]) * n + t[:, 2]


def orient_triangles(points, triangles, tets=None) -> np.ndarray:
    """Return ``triangles`` with each row wound so that its normal points out of the volume.

    With ``tets`` (indices into the same ``points``) every triangle is oriented on its own:
    it must be a face of exactly one tetrahedron, and its normal is turned away from that
    tetrahedron's fourth vertex. Without ``tets`` the winding is taken as given, except that
    a closed surface (every edge on exactly two triangles) is flipped as a whole when the
    volume it encloses comes out negative.
    """
    x = _points(points)
    tri = _cells(triangles, 3, len(x), "triangles").copy()
    if len(tri) == 0:
        return tri
    if tets is not None:
        tt = _cells(tets, 4, len(x), "tets")
        faces = np.sort(tt[:, _TET_FACES].reshape(-1, 3), axis=1)  # (4M, 3), row 4e+j opp. j
        keys = _face_keys(faces, len(x))
        order = np.argsort(keys, kind="stable")
        sk = keys[order]
        tkeys = _face_keys(np.sort(tri, axis=1), len(x))
        lo = np.searchsorted(sk, tkeys, side="left")
        count = np.searchsorted(sk, tkeys, side="right") - lo
        if np.any(count == 0):
            bad = int(np.flatnonzero(count == 0)[0])
            raise TkrwearError(f"triangles: row {bad} {tri[bad].tolist()} is not a face of any tetrahedron")
        if np.any(count > 1):
            bad = int(np.flatnonzero(count > 1)[0])
            raise TkrwearError(f"triangles: row {bad} {tri[bad].tolist()} is an interior face (shared by "
                               "two tetrahedra), not a boundary face")
        pos = lo
        flat = order[pos]
        e, j = flat // 4, flat % 4
        opp = x[tt[e, j]]
        n = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
        inward = np.einsum("ij,ij->i", n, opp - x[tri[:, 0]]) > 0
        tri[inward] = tri[inward][:, [0, 2, 1]]
        return tri
    edges = np.sort(tri[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if np.all(counts == 2):
        a, b, c = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
        if np.einsum("ij,ij->", a, np.cross(b, c)) < 0:
            tri = tri[:, [0, 2, 1]]
    return tri


def surface_normals(points, triangles, tets=None) -> np.ndarray:
    """Area-weighted vertex normals of a triangle surface, pointing out of the volume.

    ``n_i = sum_{T at i} A_T nhat_T / |...|``: each triangle contributes its (outward) normal
    weighted by its area. Orientation: see :func:`orient_triangles` (pass ``tets`` to orient
    each triangle against the tetrahedron it bounds; without it, triangles wound consistently
    outward are expected, which gmsh does not guarantee for an open patch).

    Parameters
    ----------
    points : (n, 3) array, mm
    triangles : (m, 3) integer array of indices into ``points``
    tets : (M, 4) integer array of indices into ``points``, optional

    Returns
    -------
    (n, 3) array of unit vectors; rows of points on no triangle are 0.
    """
    x = _points(points)
    tri = orient_triangles(x, triangles, tets)
    acc = np.zeros_like(x)
    if len(tri):
        cr = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])  # 2 A nhat
        for c in range(3):
            np.add.at(acc, tri[:, c], cr)
    norm = np.linalg.norm(acc, axis=1)
    used = norm > 0
    acc[used] /= norm[used, None]
    return acc


# ----------------------------------------------------------------------------------------
# mesh motion
# ----------------------------------------------------------------------------------------
def _laplacian(x: np.ndarray, tets: np.ndarray) -> sp.csr_matrix:
    """Graph Laplacian of the tetrahedral edges, weights 1 / edge length (an M-matrix)."""
    n = len(x)
    e = np.sort(tets[:, _TET_EDGES].reshape(-1, 2), axis=1)
    e = np.unique(e, axis=0)
    length = np.linalg.norm(x[e[:, 1]] - x[e[:, 0]], axis=1)
    if np.any(length <= 0):
        raise TkrwearError("tets: found an edge of zero length (coincident nodes)")
    w = 1.0 / length
    W = sp.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()


def _solve(A: sp.csr_matrix, b: np.ndarray, solver: str) -> np.ndarray:
    if solver == "auto":
        solver = "direct" if A.shape[0] <= 150_000 else "cg"
    if solver == "direct":
        u = spla.spsolve(A.tocsc(), b)
        u = np.asarray(u).reshape(b.shape)
    elif solver == "cg":
        d = A.diagonal()
        M = sp.diags(1.0 / d)
        u = np.zeros_like(b)
        for c in range(b.shape[1]):
            if not np.any(b[:, c]):
                continue
            u[:, c], info = spla.cg(A, b[:, c], M=M, rtol=1e-12, atol=0.0, maxiter=20 * A.shape[0])
            if info != 0:
                raise TkrwearError(f"worn_mesh: conjugate gradients did not converge (info = {info})")
    else:
        raise TkrwearError(f"worn_mesh.solver = {solver!r}: expected 'auto', 'direct' or 'cg'")
    if not np.all(np.isfinite(u)):
        raise TkrwearError("worn_mesh: the interior displacement is not finite (a mesh part with no "
                           "prescribed node? check fixed_nodes)")
    return u


def worn_mesh(points, tets, surface_nodes, depth_mm, normals, fixed_nodes=None, *,
              solver: str = "auto") -> np.ndarray:
    """Coordinates of the worn mesh: the surface moved into the material, the interior following.

    The worn-surface nodes move by ``-depth_i n_i`` (``n`` outward, so into the material; the
    seed's surface evolution of 3.5.3, wear plus creep). The displacement ``u`` of every other
    node solves the weighted graph-Laplace problem ``sum_j w_ij (u_i - u_j) = 0``,
    ``w_ij = 1 / |x_i - x_j|`` over the tetrahedral edges, with ``u`` prescribed on the worn
    surface and ``u = 0`` on ``fixed_nodes`` (the faces that must not move: backside, lock,
    rim). Free boundary nodes (not listed in either) follow the interior. A node listed in both
    ``surface_nodes`` and ``fixed_nodes`` takes its surface displacement (the edge of a worn
    face moves with the face). The problem is a discrete harmonic extension: each displacement
    component lies between its surface extremes (maximum principle).

    Parameters
    ----------
    points : (N, 3) array, mm, the current (unworn) coordinates
    tets : (M, 4) integer array, node indices
    surface_nodes : (k,) integer array, distinct node indices of the worn surface
    depth_mm : (k,) array, mm, >= 0: surface recession at each of those nodes
    normals : (k, 3) array of unit outward normals at those nodes (:func:`surface_normals`)
    fixed_nodes : integer array of node indices held in place, optional
    solver : ``"auto"`` (sparse direct up to 150 000 free nodes, else CG), ``"direct"``, ``"cg"``

    Returns
    -------
    (N, 3) new array; ``points`` is not modified. Zero depth returns an exact copy.

    Raises
    ------
    TkrwearError
        On bad shapes or values, or when a tetrahedron would invert (its signed volume changes
        sign or vanishes): the depth is too large for the mesh; refine it or shorten the update
        interval.
    """
    x = _points(points)
    tt = _cells(tets, 4, len(x), "tets")
    s = np.asarray(surface_nodes)
    if s.ndim != 1 or not np.issubdtype(s.dtype, np.integer):
        raise TkrwearError(f"surface_nodes: expected a 1-D integer array, got {s.dtype} {s.shape}")
    s = s.astype(np.int64)
    if s.size and (s.min() < 0 or s.max() >= len(x)):
        raise TkrwearError(f"surface_nodes: node indices must lie in [0, {len(x) - 1}]")
    if len(np.unique(s)) != len(s):
        raise TkrwearError("surface_nodes: node indices must be distinct")
    d = np.asarray(depth_mm, dtype=float)
    if d.shape != s.shape:
        raise TkrwearError(f"depth_mm: expected shape {s.shape}, got {d.shape}")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise TkrwearError("depth_mm: expected finite depths >= 0 mm (positive = into the material)")
    nrm = np.asarray(normals, dtype=float)
    if nrm.shape != (len(s), 3):
        raise TkrwearError(f"normals: expected shape {(len(s), 3)}, got {nrm.shape}")
    if not np.all(np.isfinite(nrm)):
        raise TkrwearError("normals: expected finite values, found NaN or inf")
    moving = d > 0
    if np.any(np.abs(np.linalg.norm(nrm[moving], axis=1) - 1.0) > 1e-6):
        raise TkrwearError("normals: expected unit vectors at the nodes with depth > 0")
    fixed = np.zeros(0, dtype=np.int64) if fixed_nodes is None else np.asarray(fixed_nodes)
    if fixed.ndim != 1 or (fixed.size and not np.issubdtype(fixed.dtype, np.integer)):
        raise TkrwearError(f"fixed_nodes: expected a 1-D integer array, got {fixed.dtype} {fixed.shape}")
    fixed = fixed.astype(np.int64)
    if fixed.size and (fixed.min() < 0 or fixed.max() >= len(x)):
        raise TkrwearError(f"fixed_nodes: node indices must lie in [0, {len(x) - 1}]")

    new = x.copy()
    if not np.any(moving):
        return new
    u_s = -d[:, None] * nrm
    n = len(x)
    prescribed = np.zeros(n, dtype=bool)
    prescribed[s] = True
    prescribed[fixed] = True
    in_tet = np.zeros(n, dtype=bool)
    in_tet[tt.ravel()] = True
    prescribed |= ~in_tet  # orphan nodes (on no tetrahedron) do not move
    u = np.zeros_like(x)
    u[s] = u_s
    free = np.flatnonzero(~prescribed)
    if free.size:
        L = _laplacian(x, tt)
        pres = np.flatnonzero(prescribed)
        A = L[free][:, free]
        b = -(L[free][:, pres] @ u[pres])
        if np.any(b):
            u[free] = _solve(A, b, solver)
    new += u
    check_no_inversion(x, new, tt)
    return new


def tet_volume_ratio(old_points, new_points, tets) -> np.ndarray:
    """Signed volume of each tetrahedron after / before (1 = unchanged, <= 0 = inverted)."""
    x0, x1 = _points(old_points, "old_points"), _points(new_points, "new_points")
    if x0.shape != x1.shape:
        raise TkrwearError(f"new_points: expected shape {x0.shape}, got {x1.shape}")
    tt = _cells(tets, 4, len(x0), "tets")
    v0 = _signed_vol6(x0, tt)
    if np.any(v0 == 0):
        raise TkrwearError(f"tets: {int(np.sum(v0 == 0))} tetrahedra of zero volume in the original mesh")
    return _signed_vol6(x1, tt) / v0


class InvertedMeshError(TkrwearError):
    """A geometry update would invert tetrahedra (the wear loop may retry it in shorter steps)."""


def check_no_inversion(old_points, new_points, tets) -> float:
    """Raise ``InvertedMeshError`` if a tetrahedron inverted; return the smallest volume ratio."""
    r = tet_volume_ratio(old_points, new_points, tets)
    bad = r <= 0
    if np.any(bad):
        raise InvertedMeshError(
            f"worn mesh: {int(bad.sum())} of {len(r)} tetrahedra inverted (smallest volume ratio "
            f"{r.min():.3g}): the depth is too large for the mesh; refine the mesh near the worn "
            f"surface or shorten the geometric update interval")
    return float(r.min()) if len(r) else 1.0


# ----------------------------------------------------------------------------------------
# volumes
# ----------------------------------------------------------------------------------------
def mesh_volume_mm3(points, tets) -> float:
    """Volume of a tetrahedral mesh, ``sum |V_e|`` (mm^3)."""
    x = _points(points)
    tt = _cells(tets, 4, len(x), "tets")
    return float(np.abs(_signed_vol6(x, tt)).sum() / 6.0)


def volume_lost_mm3(old_points, new_points, tets) -> float:
    """Volume removed between two meshes of the same topology, ``V(old) - V(new)`` (mm^3).

    Summed per element as ``sign(V0_e) (V0_e - V1_e)``, which equals the difference of
    :func:`mesh_volume_mm3` when no element inverted and loses no digits to cancellation.
    """
    x0, x1 = _points(old_points, "old_points"), _points(new_points, "new_points")
    if x0.shape != x1.shape:
        raise TkrwearError(f"new_points: expected shape {x0.shape}, got {x1.shape}")
    tt = _cells(tets, 4, len(x0), "tets")
    v0 = _signed_vol6(x0, tt)
    v1 = _signed_vol6(x1, tt)
    return float(np.sum(np.sign(v0) * (v0 - v1)) / 6.0)


def depth_volume_mm3(depth_mm, nodal_area_mm2) -> float:
    """Wear volume of a nodal depth field, ``sum_i depth_i NA_i`` (mm^3), seed eqs. (9), (17)."""
    d = np.asarray(depth_mm, dtype=float)
    a = np.asarray(nodal_area_mm2, dtype=float)
    if d.ndim != 1 or a.shape != d.shape:
        raise TkrwearError(f"depth_volume_mm3: depth_mm {d.shape} and nodal_area_mm2 {a.shape} must be 1-D of equal length")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(a))):
        raise TkrwearError("depth_volume_mm3: expected finite depths and areas")
    if np.any(a < 0):
        raise TkrwearError("depth_volume_mm3.nodal_area_mm2: expected areas >= 0 mm^2")
    return float(np.dot(d, a))


# ----------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TaggedMesh:
    """A gmsh mesh read back: points, tetrahedra and the triangles of each physical tag."""

    points: np.ndarray  #: (N, 3) mm, in $Nodes order
    tets: np.ndarray  #: (M, 4) node indices (all tetrahedra, any physical tag)
    triangles_by_tag: dict  #: {physical tag: (m, 3) node indices}

    def triangles(self, *tags) -> np.ndarray:
        """The triangles of the given physical tags, stacked (empty (0, 3) if none)."""
        blocks = [self.triangles_by_tag[int(t)] for t in tags if int(t) in self.triangles_by_tag]
        return np.concatenate(blocks) if blocks else np.zeros((0, 3), dtype=np.int64)

    def nodes(self, *tags) -> np.ndarray:
        """Sorted distinct node indices on the triangles of the given tags."""
        return np.unique(self.triangles(*tags))


def read_tagged_msh(msh_path) -> TaggedMesh:
    """Read a gmsh .msh (via meshio): points, tetrahedra and tagged triangles."""

    p = Path(msh_path)
    if not p.is_file():
        raise TkrwearError(f"{p}: mesh file not found")
    try:
        m = read_mesh(str(p))
    except Exception as exc:  # meshio raises several kinds
        raise TkrwearError(f"{p}: cannot read the mesh: {exc}") from None
    phys = m.cell_data.get("gmsh:physical")
    if phys is None:
        raise TkrwearError(f"{p}: no gmsh physical tags (gmsh:physical) in the mesh")
    tets, tris = [], {}
    for block, tags in zip(m.cells, phys):
        if block.type == "tetra":
            tets.append(block.data.astype(np.int64))
        elif block.type == "triangle":
            for t in np.unique(tags):
                tris.setdefault(int(t), []).append(block.data[tags == t].astype(np.int64))
    if not tets:
        raise TkrwearError(f"{p}: expected linear tetrahedra (gmsh type 4), found none")
    return TaggedMesh(np.asarray(m.points, dtype=float), np.concatenate(tets),
                      {t: np.concatenate(v) for t, v in sorted(tris.items())})


def _rewrite_nodes(lines: list[str], new_points: np.ndarray, src: Path) -> list[str]:
    try:
        i = lines.index("$MeshFormat")
        version, file_type = lines[i + 1].split()[:2]
    except (ValueError, IndexError):
        raise TkrwearError(f"{src}: no $MeshFormat section: not a gmsh mesh file") from None
    if not version.startswith("4.1") or file_type != "0":
        raise TkrwearError(f"{src}: expected a gmsh 4.1 ASCII mesh (MeshFormat '4.1 0 8'), got "
                           f"'{lines[i + 1].strip()}'; write it with Mesh.MshFileVersion 4.1, Mesh.Binary 0")
    try:
        k = lines.index("$Nodes")
    except ValueError:
        raise TkrwearError(f"{src}: no $Nodes section") from None
    out = lines[:k + 1]
    n_blocks, n_nodes = (int(v) for v in lines[k + 1].split()[:2])
    if n_nodes != len(new_points):
        raise TkrwearError(f"new_points: {src} has {n_nodes} nodes, got {len(new_points)} points")
    out.append(lines[k + 1])
    j, idx = k + 2, 0
    for _ in range(n_blocks):
        head = lines[j]
        out.append(head)
        _dim, _tag, parametric, n_in = (int(v) for v in head.split())
        out.extend(lines[j + 1:j + 1 + n_in])  # node tags
        j += 1 + n_in
        for r in range(n_in):
            old = lines[j + r].split()
            xyz = new_points[idx]
            rest = " ".join(old[3:]) if parametric else ""
            out.append(f"{xyz[0]:.17g} {xyz[1]:.17g} {xyz[2]:.17g}" + (f" {rest}" if rest else ""))
            idx += 1
        j += n_in
    if lines[j] != "$EndNodes" or idx != n_nodes:
        raise TkrwearError(f"{src}: malformed $Nodes section (read {idx} of {n_nodes} nodes)")
    out.extend(lines[j:])
    return out


def write_worn_msh(src_msh, new_points, dst_msh) -> Path:
    """Copy a gmsh 4.1 ASCII .msh with new node coordinates; everything else is unchanged.

    Only the coordinate lines of the ``$Nodes`` block are rewritten (full double precision);
    entities, node tags, elements and physical names stay byte for byte, so gmsh, dolfinx
    (``dolfinx.io.gmsh.model_to_mesh``) and meshio read the same tags as before. The entity
    bounding boxes in ``$Entities`` are not updated (wear moves them by far less than the
    tolerances that use them). ``new_points[i]`` is the i-th node of the ``$Nodes`` block.
    """
    src, dst = Path(src_msh), Path(dst_msh)
    if not src.is_file():
        raise TkrwearError(f"{src}: mesh file not found")
    x = _points(new_points, "new_points")
    lines = src.read_text().splitlines()
    out = _rewrite_nodes(lines, x, src)
    with atomic_path(dst, ".msh") as tmp:
        tmp.write_text("\n".join(out) + "\n")
    return dst


_STL_DTYPE = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def write_stl(points, triangles, path) -> Path:
    """Write a triangle surface as a binary STL (float32, mm, facet normals from the winding)."""
    x = _points(points)
    tri = _cells(triangles, 3, len(x), "triangles")
    v = x[tri]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    ln = np.linalg.norm(n, axis=1)
    n[ln > 0] /= ln[ln > 0, None]
    rec = np.zeros(len(tri), dtype=_STL_DTYPE)
    rec["normal"], rec["v"] = n, v
    header = b"tkrwear worn surface (mm)".ljust(80, b" ")
    path = Path(path)
    with atomic_path(path, ".stl") as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            f.write(np.uint32(len(tri)).tobytes())
            f.write(rec.tobytes())
    return path
