"""User CAD for the rigid parts: femoral component and tibial tray from STL or STEP.

The pieces are :class:`~tkrwear_cli.contact.triangulated.TriangulatedSurface` objects and
replace the analytic pieces of :mod:`tkrwear_cli.contact.rigid_parts` one for one: same
``gap_np(X) -> (g, n)`` protocol, ``acts_on`` and ``name`` (docs/cad.md).

Frame convention (the insert frame of docs/geometry.md; the CAD must already be in it, in mm)
    +x medial, +y anterior, +z superior; origin = tray reference point (stem axis in the
    tray-insert interface); the tray's backside-supporting plane is z = 0.
    Femur: the component at 0 deg flexion and zero offset, seated on the insert (its
    distal points on the dwell points).  Flexion is a rotation by +flexion about +x (the
    posterior condyles come down) about the flexion axis (parallel to x through
    (0, y_a, z_a)), then the translation ``offset_mm`` -- exactly as
    :class:`~tkrwear_cli.contact.rigid_parts.FemoralCondyle`.  The axis is
    ``design.femur.flexion_axis_y_mm`` / ``_z_mm``; unset, the parametric default (the
    centre of the distal sagittal arc) is used, which is only meaningful if the CAD matches
    the design's radii, so set it for a real CAD femur.

Femur pieces
    ``[femur_medial, femur_lateral]``: both measure the signed distance to the *whole*
    femur surface (one shared mesh, no copy); they differ only in ``acts_on``
    (ARTICULAR_MEDIAL / ARTICULAR_LATERAL).  An insert node therefore never sees a cut
    edge of the intercondylar notch.

Tray pieces: which insert tag each tray triangle acts on (first match wins, tol 0.05 mm;
n = outward triangle normal, c = centroid, z over the triangle's vertices)
    1. BACKSIDE: n_z > 0.99 and |z| <= tol for all vertices (the plane z = 0).
    2. LOCK_PIN (dovetail): all vertices within pin radius + tol of the pin axis
       (x = 0, y = lock.pin_y_mm) and -tol <= z <= pin_depth + tol (pin wall and cap).
    3. Lock faces: all vertices in -tol <= z <= lock height + tol and either facing up
       (n_z > 0.99: rail top / rim top) or a wall facing the stem axis
       (|n_z| < 0.95 and n_xy . c_xy < 0: the dovetail undercut walls, the rim's inner
       wall).  Dovetail: LOCK_DOVETAIL_MEDIAL if c_x > 0 else LOCK_DOVETAIL_LATERAL;
       pfc_rim: LOCK_RIM.  These are the tray faces that the insert faces of
       docs/geometry.md rule 4 (everything below the lock height) seat on.
    4. Everything else (periphery facing outwards, rail ends, baseplate sides and bottom,
       stem) acts on nothing: it is part of the body for the sign but of no piece.
    Each piece measures the distance to its own triangles and takes the sign from the whole
    closed tray, so any point inside the tray is negative.  Lock pieces are offset by
    ``lock.interference_mm`` towards the insert (``g - interference``), like the analytic
    tray; pass ``apply_interference=False`` if the CAD already has the press fit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tkrwear_cli.config.design import KneeDesign
from tkrwear_cli.contact.triangulated import TriangulatedSurface
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry.rotations import rx
from tkrwear_cli.geometry.tags import SurfaceTag

TRAY_TOL_MM = 0.05  #: height / radius tolerance of the tray rules
DEFAULT_STEP_SIZE_MM = 0.3  #: default triangle size when tessellating a STEP

_STL = (".stl",)
_STEP = (".step", ".stp")

#: tray tags that must receive triangles, per lock kind
TRAY_EXPECTED_TAGS = {
    "dovetail": (SurfaceTag.BACKSIDE, SurfaceTag.LOCK_DOVETAIL_MEDIAL, SurfaceTag.LOCK_DOVETAIL_LATERAL,
                 SurfaceTag.LOCK_PIN),
    "pfc_rim": (SurfaceTag.BACKSIDE, SurfaceTag.LOCK_RIM),
}


def load_rigid_surface(path, *, field_name: str, size_mm: float = DEFAULT_STEP_SIZE_MM,
                       name: str = "cad") -> TriangulatedSurface:
    """Read an STL (meshio) or a STEP (gmsh OCC import + 2D meshing at ``size_mm``)."""
    if isinstance(path, TriangulatedSurface):
        return path
    p = Path(path)
    if not p.is_file():
        raise TkrwearError(f"{field_name}: {p}: file not found")
    suffix = p.suffix.lower()
    if suffix in _STL:
        return TriangulatedSurface.from_stl(p, name=name, field_name=field_name)
    if suffix in _STEP:
        return TriangulatedSurface.from_step(p, size_mm, name=name, field_name=field_name)
    raise TkrwearError(f"{field_name}: {p}: expected a .stl, .step or .stp file")



def femur_axis_yz(design: KneeDesign) -> tuple[float, float]:
    """Flexion axis (y, z): the design's, else the parametric default (as femoral_component)."""
    fem, ins = design.femur, design.insert
    cd = (ins.dwell_point_y_mm, design.dish_bottom_z_mm + fem.sagittal_radius_distal_mm)
    return (
        cd[0] if fem.flexion_axis_y_mm is None else float(fem.flexion_axis_y_mm),
        cd[1] if fem.flexion_axis_z_mm is None else float(fem.flexion_axis_z_mm),
    )


def femur_pose(flexion_deg: float, offset_mm, axis_yz) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with X = R xi + t: rotation about the flexion axis, then the offset."""
    R = rx(math.radians(float(flexion_deg)))
    A = np.array([0.0, float(axis_yz[0]), float(axis_yz[1])])
    return R, A - R @ A + np.asarray(offset_mm, float).reshape(3)


def femur_from_cad(path, design: KneeDesign | None = None, *, flexion_deg: float = 0.0,
                   offset_mm=(0.0, 0.0, 0.0), axis_yz=None, size_mm: float = DEFAULT_STEP_SIZE_MM,
                   field_name: str = "cad.femur_mesh") -> list[TriangulatedSurface]:
    """[femur_medial, femur_lateral] pieces of a CAD femoral component at a pose.

    ``path`` may be an STL / STEP path or an already loaded :class:`TriangulatedSurface`
    (reuse it frame by frame: a new pose costs no rebuild).
    """
    surf = load_rigid_surface(path, field_name=field_name, size_mm=size_mm, name="femur")
    if axis_yz is None:
        axis_yz = femur_axis_yz(design if design is not None else KneeDesign())
    R, t = femur_pose(flexion_deg, offset_mm, axis_yz)
    surf = surf.with_pose(R, t)
    return [
        surf.piece(name="femur_medial", acts_on=SurfaceTag.ARTICULAR_MEDIAL),
        surf.piece(name="femur_lateral", acts_on=SurfaceTag.ARTICULAR_LATERAL),
    ]


def classify_tray_triangles(surf: TriangulatedSurface, design: KneeDesign,
                            tol_mm: float = TRAY_TOL_MM) -> dict[SurfaceTag, np.ndarray]:
    """Triangle ids per insert tag by the rules of the module docstring (body frame)."""
    lock = design.lock
    p = surf.vertices[surf.triangles]
    n = surf.normals
    c = p.mean(axis=1)
    zmin, zmax = p[:, :, 2].min(axis=1), p[:, :, 2].max(axis=1)
    free = np.ones(len(p), bool)
    out: dict[SurfaceTag, np.ndarray] = {}

    def take(tag, mask):
        m = mask & free
        free[m] = False
        out[tag] = np.flatnonzero(m)

    take(SurfaceTag.BACKSIDE, (n[:, 2] > 0.99) & (np.abs(zmin) <= tol_mm) & (np.abs(zmax) <= tol_mm))
    h = design.lock_height_mm
    if lock.kind == "dovetail":
        rr = np.hypot(p[:, :, 0], p[:, :, 1] - lock.pin_y_mm).max(axis=1)
        take(SurfaceTag.LOCK_PIN, (rr <= lock.pin_diameter_mm / 2 + tol_mm) & (zmin >= -tol_mm)
             & (zmax <= lock.pin_depth_mm + tol_mm))
    band = (zmin >= -tol_mm) & (zmax <= h + tol_mm)
    inward = np.einsum("ij,ij->i", n[:, :2], c[:, :2]) < 0
    lockface = band & ((n[:, 2] > 0.99) | ((np.abs(n[:, 2]) < 0.95) & inward))
    if lock.kind == "dovetail":
        take(SurfaceTag.LOCK_DOVETAIL_MEDIAL, lockface & (c[:, 0] > 0))
        take(SurfaceTag.LOCK_DOVETAIL_LATERAL, lockface & (c[:, 0] <= 0))
    else:
        take(SurfaceTag.LOCK_RIM, lockface)
    return out


def tray_from_cad(path, design: KneeDesign, *, size_mm: float = DEFAULT_STEP_SIZE_MM,
                  tol_mm: float = TRAY_TOL_MM, apply_interference: bool = True,
                  field_name: str = "cad.tray_mesh") -> list[TriangulatedSurface]:
    """Tray pieces [backside, lock pieces...] of a CAD tray (in place, z = 0 backside plane)."""
    surf = load_rigid_surface(path, field_name=field_name, size_mm=size_mm, name="tray")
    groups = classify_tray_triangles(surf, design, tol_mm)
    src = f"{field_name}: {path if not isinstance(path, TriangulatedSurface) else surf.name}"
    bz = surf.vertices[:, 2].max()
    missing = [t.name for t in TRAY_EXPECTED_TAGS[design.lock.kind] if len(groups.get(t, ())) == 0]
    if missing:
        raise TkrwearError(
            f"{src}: no tray faces for {', '.join(missing)} (lock kind {design.lock.kind!r}, lock height "
            f"{design.lock_height_mm} mm, top of the mesh z = {bz:.4g} mm); the tray must be in the insert "
            "frame with its backside plane at z = 0 and match the design's [lock]"
        )
    d = float(design.lock.interference_mm) if apply_interference else 0.0
    names = {
        SurfaceTag.BACKSIDE: "tray_backside",
        SurfaceTag.LOCK_DOVETAIL_MEDIAL: "tray_rail_medial",
        SurfaceTag.LOCK_DOVETAIL_LATERAL: "tray_rail_lateral",
        SurfaceTag.LOCK_PIN: "tray_pin",
        SurfaceTag.LOCK_RIM: "tray_rim",
    }
    out = []
    for tag in TRAY_EXPECTED_TAGS[design.lock.kind]:
        off = 0.0 if tag == SurfaceTag.BACKSIDE else d
        out.append(surf.piece(name=names[tag], acts_on=tag, active=groups[tag], offset_mm=off))
    return out
