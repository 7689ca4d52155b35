"""The rigid-body fast path's geometry: the insert's articular surface nodes and the femur's pose.

:class:`ArticularSurface` (:func:`read_articular_surface`) holds the articular nodes of the insert
mesh with their seed eq. (17) areas, normals and local thickness; :class:`FemurPose` places the
femoral component for one frame (:mod:`tkrwear_cli.geometry.rotations`), and
:func:`slip_increment` / :func:`shear_traction` give the tangential slip and friction between two
poses (docs/knee_rigid.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry.rotations import rx, ry, rz
from tkrwear_cli.geometry.tags import SurfaceTag
from tkrwear_cli.io.meshfiles import read_mesh
from tkrwear_cli.wear.frames import nodal_areas

ARTICULAR_TAGS = (int(SurfaceTag.ARTICULAR_MEDIAL), int(SurfaceTag.ARTICULAR_LATERAL))


# ----------------------------------------------------------------------------------------
# surface
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArticularSurface:
    """Articular surface nodes of the insert mesh (tags 11 and 12), insert frame, mm.

    ``node_ids`` are 0-based indices into the mesh file's point list (sorted);
    ``triangles`` index rows of ``points_mm`` and are oriented counter-clockwise seen from
    above; ``normals`` are unit area-weighted triangle normals (up / out of the insert);
    ``thickness_mm`` = z (height above the backside plane z = 0); ``tag`` per node is the
    tag of its first triangle (11 medial, 12 lateral).
    """

    node_ids: np.ndarray
    points_mm: np.ndarray
    triangles: np.ndarray
    nodal_area_mm2: np.ndarray
    normals: np.ndarray
    thickness_mm: np.ndarray
    tag: np.ndarray

    @property
    def n_nodes(self) -> int:
        return int(self.points_mm.shape[0])


def read_articular_surface(msh_path) -> ArticularSurface:
    """Extract the articular surface (physical tags 11 and 12) of a gmsh insert mesh."""

    msh_path = Path(msh_path)
    try:
        m = read_mesh(msh_path)
    except Exception as exc:  # meshio raises many kinds
        raise TkrwearError(f"{msh_path}: cannot read the insert mesh: {exc}") from None
    phys = m.cell_data.get("gmsh:physical")
    if phys is None:
        raise TkrwearError(f"{msh_path}: no gmsh:physical cell data; expected a tagged insert mesh")
    tris, tags = [], []
    for block, t in zip(m.cells, phys):
        if block.type == "triangle":
            keep = np.isin(t, ARTICULAR_TAGS)
            tris.append(np.asarray(block.data)[keep])
            tags.append(np.asarray(t)[keep])
    tri_g = np.vstack(tris) if tris else np.zeros((0, 3), np.int64)
    if tri_g.shape[0] == 0:
        raise TkrwearError(f"{msh_path}: no triangles tagged ARTICULAR_MEDIAL (11) or ARTICULAR_LATERAL (12)")
    tri_tag = np.concatenate(tags)
    node_ids, tri = np.unique(tri_g, return_inverse=True)
    tri = tri.reshape(-1, 3).astype(np.int64)
    pts = np.asarray(m.points, float)[node_ids]
    cr = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
    down = cr[:, 2] < 0
    tri[down] = tri[down][:, [0, 2, 1]]
    cr[down] *= -1.0
    nrm = np.zeros_like(pts)
    for c in range(3):
        np.add.at(nrm, tri[:, c], cr)  # |cr| = 2 x area: area-weighted
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    node_tag = np.zeros(len(node_ids), np.int64)
    node_tag[tri[::-1].ravel()] = np.repeat(tri_tag[::-1], 3)
    h = pts[:, 2].copy()
    if np.any(h <= 0):
        raise TkrwearError(f"{msh_path}: articular nodes at z <= 0; expected the backside at z = 0 below them")
    return ArticularSurface(node_ids=node_ids.astype(np.int64), points_mm=pts, triangles=tri,
                            nodal_area_mm2=nodal_areas(pts, tri), normals=nrm, thickness_mm=h, tag=node_tag)


# ----------------------------------------------------------------------------------------
# kinematics
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FemurPose:
    """Femur placement for one frame: prescribed ISO inputs plus the two equilibrium unknowns.

    ``flexion_deg`` (femur about its flexion axis), ``ap_mm`` and ``ie_deg`` (tray, see the
    module docstring), ``dz_mm`` (vertical offset of the femur), ``vv_rad`` (varus-valgus
    tilt about the AP direction through the flexion axis, + = medial condyle down).
    """

    flexion_deg: float = 0.0
    ap_mm: float = 0.0
    ie_deg: float = 0.0
    dz_mm: float = 0.0
    vv_rad: float = 0.0

    def transform(self, axis_point) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) of ``x = R xi + t``: femur frame to insert frame."""
        A = np.asarray(axis_point, float)
        Q = rz(math.radians(self.ie_deg))
        Rw = ry(self.vv_rad) @ rx(math.radians(self.flexion_deg))
        R = Q.T @ Rw
        t = Q.T @ (A + np.array([0.0, 0.0, self.dz_mm]) - np.array([0.0, self.ap_mm, 0.0])) - R @ A
        return R, t

    def with_unknowns(self, dz_mm: float, vv_rad: float) -> "FemurPose":
        return FemurPose(self.flexion_deg, self.ap_mm, self.ie_deg, float(dz_mm), float(vv_rad))


def slip_increment(pose_prev: FemurPose, pose_now: FemurPose, points_mm, normals, axis_point) -> np.ndarray:
    """Tangential slip (n, 3) of the insert nodes relative to the femur from one pose to the next.

    ``s = x - T_now(T_prev^{-1}(x))`` projected onto the tangent plane of ``normals``.
    """
    x = np.asarray(points_mm, float)
    n = np.asarray(normals, float)
    R0, t0 = pose_prev.transform(axis_point)
    R1, t1 = pose_now.transform(axis_point)
    moved = ((x - t0) @ R0) @ R1.T + t1  # T1(T0^-1 x), row vectors
    s = x - moved
    return s - np.sum(s * n, axis=1)[:, None] * n


def shear_traction(pressure_mpa, slip_mm, mu: float, eps_slip_mm: float) -> np.ndarray:
    """Friction traction on the insert, ``-mu p s / sqrt(|s|^2 + eps^2)`` (MPa): the regularised
    Coulomb law of the FE stage, :meth:`tkrwear_cli.contact.penalty.PenaltyCoulomb.friction_np`
    (the normal pressure here comes from the rigid-body model, not the penalty)."""
    from tkrwear_cli.contact.penalty import PenaltyCoulomb

    return PenaltyCoulomb(0.0, mu, eps_slip_mm).friction_np(pressure_mpa, slip_mm)
