"""Rigid bodies given as a closed triangulated surface (user CAD: STL, or STEP via gmsh).

:class:`TriangulatedSurface` implements the NumPy half of the rigid-surface protocol of
:mod:`tkrwear_cli.contact.surfaces`: ``gap_np(X) -> (g, n)`` with ``g`` the signed distance
from the rigid surface (mm, > 0 separated, < 0 penetrating) and ``n`` the unit normal
pointing out of the rigid body (towards the deformable part).  There is no ``gap_ufl``: a
closest-point search cannot be written in UFL, so a solver using it evaluates ``gap_np``
per node (as :mod:`tkrwear_cli.contact.knee_rigid` and the post-processing already do).

Algorithm (exact, vectorised; docs/cad.md)
    * Closest point: the triangles are grouped into size classes by their centroid radius
      ``rho_T = max_i |v_i - c_T|`` (factor 2 per class) and each class gets a
      :class:`scipy.spatial.cKDTree` on its centroids.  For each query point the ``k``
      nearest centroids of every class are tested with the exact point-triangle distance
      (Ericson's Voronoi-region algorithm); the result is *certified* when, in every
      class, either all triangles were tested or the k-th centroid is farther than
      ``d* + rho_class`` (every point of a triangle lies within ``rho_T`` of its
      centroid, so an untested triangle is farther than ``d*``).  Uncertified points are
      retried with ``2k``.  The bound uses ``rho_T``, not the circumradius: a thin
      right triangle has ``rho_T > circumradius``, an obtuse one an unbounded
      circumradius, so the circumradius is not a valid search radius.
    * Sign: Baerentzen & Aanaes (2005): ``sign((X - P) . N)`` with ``N`` the pseudo-normal
      of the closest *feature* -- the face normal (face interior), the sum of the two face
      normals (edge), the angle-weighted vertex normal (vertex).  This is exact for a
      closed, manifold, consistently oriented surface, also at sharp edges and corners.
      The feature is read from the barycentric coordinates of P (a coordinate below
      1e-10 counts as zero).
    * Normal: ``n = sign * (X - P) / |X - P|`` (the gradient of the signed distance),
      or the feature pseudo-normal when ``|g| < 1e-9 x bbox diagonal``.

Pieces of one body
    ``active`` restricts the *distance* to a subset of the triangles (for example the tray
    faces a lock tag acts on) while the *sign* still comes from the whole closed surface,
    so a point inside the rigid body is negative whichever faces the piece measures to.
    ``offset_mm`` offsets the surface outwards (``g - offset``; the tray's interference).

Pose
    The arrays are stored in the body's own frame; ``rotation`` R and ``translation`` t
    place it: ``X_world = R xi + t``.  ``transformed(R, t)`` composes a further rigid
    motion and returns a new object that shares the arrays and the search trees (no
    rebuild); ``gap_np(X, transform=(R, t))`` overrides the stored pose, as the
    ``translation`` / ``center`` arguments of the analytic pieces do.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tkrwear_cli.contact.triangle_search import _Geometry, _Index, _closest, _orient_consistently, _pseudo_normal
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.io.meshfiles import read_mesh


def _parse_transform(transform):
    if transform is None:
        return None
    if isinstance(transform, (tuple, list)) and len(transform) == 2:
        R, t = transform
        return np.asarray(R, float).reshape(3, 3), np.asarray(t, float).reshape(3)
    M = np.asarray(transform, float)
    if M.shape == (4, 4):
        return M[:3, :3].copy(), M[:3, 3].copy()
    raise TkrwearError("triangulated surface: transform must be (R, t) or a 4 x 4 matrix")


# ----------------------------------------------------------------------------------------
# the rigid surface
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class TriangulatedSurface:
    """Rigid body bounded by a closed triangulated surface; ``gap_np(X) -> (g, n)``.

    Build it with :meth:`from_arrays`, :meth:`from_stl` or :meth:`from_step` (they fix the
    orientation and check that the surface is closed); see the module docstring.
    """

    vertices: np.ndarray  #: (n, 3) mm, body frame
    triangles: np.ndarray  #: (m, 3) vertex indices, counter-clockwise seen from outside
    normals: np.ndarray  #: (m, 3) outward unit face normals
    name: str = "cad"
    acts_on: int | None = None
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    #: triangle ids the distance is measured to (None = all); the sign uses all triangles
    active: np.ndarray | None = None
    #: outward offset of the surface: g = distance - offset_mm
    offset_mm: float = 0.0
    _geo: _Geometry | None = field(default=None, repr=False)
    _index: _Index | None = field(default=None, repr=False)
    _active_index: _Index | None = field(default=None, repr=False)

    def __post_init__(self):
        geo = self._geo
        if geo is None or geo.vertices is not self.vertices or geo.triangles is not self.triangles:
            geo = _Geometry.build(np.asarray(self.vertices, float), np.asarray(self.triangles, np.int64))
            object.__setattr__(self, "_geo", geo)
            object.__setattr__(self, "vertices", geo.vertices)
            object.__setattr__(self, "triangles", geo.triangles)
            object.__setattr__(self, "normals", geo.face_normals)
            object.__setattr__(self, "_index", None)
            object.__setattr__(self, "_active_index", None)
        if self._index is None:
            object.__setattr__(self, "_index", _Index.build(geo, np.arange(len(geo.triangles))))
        R = np.asarray(self.rotation, float).reshape(3, 3)
        t = np.asarray(self.translation, float).reshape(3)
        object.__setattr__(self, "rotation", R)
        object.__setattr__(self, "translation", t)
        if self.active is not None:
            act = np.unique(np.asarray(self.active, np.int64))
            if self._active_index is None or not np.array_equal(self._active_index.ids_requested, act):
                object.__setattr__(self, "_active_index", _ActiveIndex(act, _Index.build(geo, act)))
            object.__setattr__(self, "active", act)

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_arrays(cls, vertices, triangles, *, name: str = "cad", acts_on=None, source: str = "surface",
                    allow_open: bool = False) -> "TriangulatedSurface":
        """Merge duplicate vertices, drop collapsed triangles, orient outwards, check closed."""
        V = np.asarray(vertices, float).reshape(-1, 3)
        T = np.asarray(triangles, np.int64).reshape(-1, 3)
        if len(T) == 0:
            raise TkrwearError(f"{source}: no triangles")
        if T.min() < 0 or T.max() >= len(V):
            raise TkrwearError(f"{source}: triangle vertex index out of range")
        uniq, inv = np.unique(V, axis=0, return_inverse=True)
        T = inv.reshape(-1)[T]
        keep = (T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 2] != T[:, 0])
        T = T[keep]
        used = np.unique(T)
        remap = np.full(len(uniq), -1)
        remap[used] = np.arange(len(used))
        V, T = uniq[used], remap[T]
        T = _orient_consistently(V, T)
        surf = cls(vertices=V, triangles=T, normals=np.zeros((0, 3)), name=name, acts_on=acts_on)
        g = surf._geo
        if not allow_open and not g.closed:
            raise TkrwearError(
                f"{source}: the surface is not closed and manifold ({g.boundary_edges} boundary edges, "
                f"{g.nonmanifold_edges} non-manifold edges, {g.inconsistent_edges} unorientable edges); "
                "a rigid CAD body needs a closed, manifold surface"
            )
        return surf

    @classmethod
    def from_stl(cls, path, *, name: str = "cad", acts_on=None, field_name: str | None = None,
                 allow_open: bool = False) -> "TriangulatedSurface":
        """Read an STL (ASCII or binary, mm) with meshio."""
        path = Path(path)
        src = f"{field_name}: {path}" if field_name else str(path)
        if not path.is_file():
            raise TkrwearError(f"{src}: STL file not found")

        try:
            mesh = read_mesh(str(path), file_format="stl")
        except Exception as exc:  # meshio raises assorted exceptions
            msg = " ".join(str(exc).split())
            raise TkrwearError(f"{src}: cannot read STL: {msg}") from None
        tris = [c.data for c in mesh.cells if c.type == "triangle"]
        if not tris:
            raise TkrwearError(f"{src}: no triangles in the STL")
        return cls.from_arrays(mesh.points, np.vstack(tris), name=name, acts_on=acts_on, source=src,
                               allow_open=allow_open)

    @classmethod
    def from_step(cls, path, size_mm: float, *, name: str = "cad", acts_on=None, field_name: str | None = None,
                  curvature_elements: int = 0, verbosity: int = 0) -> "TriangulatedSurface":
        """Import a STEP (OCC, lengths converted to mm) and tessellate it with gmsh 2D meshing.

        ``size_mm`` is the target triangle size (``Mesh.MeshSizeMax``);
        ``curvature_elements`` > 0 also refines curved faces to that many elements per 2 pi.
        """
        from tkrwear_cli.geometry.gmsh_session import gmsh_session

        path = Path(path)
        src = f"{field_name}: {path}" if field_name else str(path)
        if not path.is_file():
            raise TkrwearError(f"{src}: STEP file not found")
        if not size_mm > 0:
            raise TkrwearError(f"{src}: size_mm must be > 0, got {size_mm}")
        with gmsh_session(f"cad_{path.stem}", verbosity=verbosity) as gmsh:
            gmsh.option.setString("Geometry.OCCTargetUnit", "MM")
            try:
                ents = gmsh.model.occ.importShapes(str(path))
            except Exception as exc:  # gmsh raises a bare Exception
                msg = " ".join(str(exc).split())
                raise TkrwearError(f"{src}: cannot import STEP: {msg}") from None
            gmsh.model.occ.synchronize()
            vols = [e for e in ents if e[0] == 3]
            if vols:
                faces = sorted({abs(f) for _, f in gmsh.model.getBoundary(vols, combined=False, oriented=False)})
            else:
                faces = [t for _, t in gmsh.model.getEntities(2)]
            if not faces:
                raise TkrwearError(f"{src}: no surfaces in the STEP file")
            opt = gmsh.option
            opt.setNumber("Mesh.MeshSizeMax", float(size_mm))
            opt.setNumber("Mesh.MeshSizeMin", 0.0)
            opt.setNumber("Mesh.MeshSizeFromPoints", 0)
            opt.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
            opt.setNumber("Mesh.MeshSizeFromCurvature", int(curvature_elements))
            try:
                gmsh.model.mesh.generate(2)
            except Exception as exc:
                msg = " ".join(str(exc).split())
                raise TkrwearError(f"{src}: gmsh could not tessellate the STEP: {msg}") from None
            node_tags, coords, _ = gmsh.model.mesh.getNodes()
            xyz = coords.reshape(-1, 3)
            index = np.zeros(int(node_tags.max()) + 1, np.int64)
            index[node_tags.astype(np.int64)] = np.arange(len(node_tags))
            tris = []
            for f in faces:
                types, _, enodes = gmsh.model.mesh.getElements(2, f)
                for ty, en in zip(types, enodes):
                    if ty != 2:
                        raise TkrwearError(f"{src}: unexpected surface element type {ty} (expected 3-node triangles)")
                    tris.append(index[en.astype(np.int64)].reshape(-1, 3))
        if not tris:
            raise TkrwearError(f"{src}: gmsh produced no triangles")
        return cls.from_arrays(xyz, np.vstack(tris), name=name, acts_on=acts_on, source=src)

    def write_stl(self, path, binary: bool = True) -> Path:
        """Write the body-frame triangles (all of them) as STL."""
        import meshio

        path = Path(path)
        meshio.write_points_cells(str(path), self.vertices, [("triangle", self.triangles)],
                                  file_format="stl", binary=binary)
        return path

    # -- derived sizes ----------------------------------------------------------------------
    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    @property
    def max_edge_mm(self) -> float:
        p = self.vertices[self.triangles]
        return float(max(np.linalg.norm(p[:, i] - p[:, (i + 1) % 3], axis=1).max() for i in range(3)))

    @property
    def max_enclosing_radius_mm(self) -> float:
        """Largest smallest-enclosing-circle radius of the triangles (the error-bound size)."""
        return float(self._geo.r_enclosing.max())

    def representation_error_bound_mm(self, max_curvature_per_mm: float) -> float:
        """Leading-order bound of |g_mesh - g_smooth| when the vertices lie on a smooth
        surface with principal curvatures <= kappa: kappa rho_enc^2 / 2 = h_e^2 kappa / 8,
        h_e = 2 rho_enc (for a sphere of radius R exactly R - sqrt(R^2 - rho_enc^2))."""
        return 0.5 * float(max_curvature_per_mm) * self.max_enclosing_radius_mm**2

    # -- transforms -----------------------------------------------------------------------
    def transformed(self, R, t) -> "TriangulatedSurface":
        """The body after a further rigid motion X -> R X + t (shares arrays and trees)."""
        R = np.asarray(R, float).reshape(3, 3)
        t = np.asarray(t, float).reshape(3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise TkrwearError("triangulated surface: R must be a proper rotation matrix")
        return replace(self, rotation=R @ self.rotation, translation=R @ self.translation + t)

    def translated(self, dx) -> "TriangulatedSurface":
        return replace(self, translation=self.translation + np.asarray(dx, float).reshape(3))

    def with_pose(self, R, t) -> "TriangulatedSurface":
        """The same body at the absolute pose X = R xi + t."""
        return replace(self, rotation=np.asarray(R, float), translation=np.asarray(t, float))

    def piece(self, *, name: str, acts_on, active=None, offset_mm: float = 0.0) -> "TriangulatedSurface":
        """A contact piece of the same body: shares arrays, trees and pose."""
        return replace(self, name=name, acts_on=acts_on, active=active, offset_mm=float(offset_mm),
                       _active_index=None)

    # -- gap --------------------------------------------------------------------------------
    def gap_np(self, X: np.ndarray, transform=None):
        """Signed gap g (mm, > 0 open) and unit normal n (out of the body) at points X (..., 3)."""
        pose = _parse_transform(transform)
        R, t = (self.rotation, self.translation) if pose is None else pose
        X = np.asarray(X, float)
        shape = X.shape[:-1]
        x = ((X.reshape(-1, 3) - t) @ R)  # R^T (X - t), row vectors
        geo = self._geo
        eps = 1e-9 * max(geo.diagonal, 1.0)
        d, q, tri, bary = _closest(geo, self._index, x)
        N = _pseudo_normal(geo, tri, bary)
        diff = x - q
        s = np.where((d <= eps) | (np.einsum("ij,ij->i", diff, N) >= 0.0), 1.0, -1.0)
        if self.active is not None:
            d, q, tri, bary = _closest(geo, self._active_index.index, x)
            N = _pseudo_normal(geo, tri, bary)
            diff = x - q
        with np.errstate(invalid="ignore", divide="ignore"):
            n = np.where((d > eps)[:, None], s[:, None] * diff / d[:, None], N)
        g = s * d - self.offset_mm
        return g.reshape(shape), (n @ R.T).reshape(*shape, 3)

    def closest_points_np(self, X: np.ndarray, transform=None) -> np.ndarray:
        """World closest points of the (active) triangles to X."""
        pose = _parse_transform(transform)
        R, t = (self.rotation, self.translation) if pose is None else pose
        X = np.asarray(X, float)
        x = (X.reshape(-1, 3) - t) @ R
        idx = self._index if self.active is None else self._active_index.index
        _, q, _, _ = _closest(self._geo, idx, x)
        return (q @ R.T + t).reshape(X.shape)


@dataclass(frozen=True, eq=False)
class _ActiveIndex:
    ids_requested: np.ndarray
    index: _Index
