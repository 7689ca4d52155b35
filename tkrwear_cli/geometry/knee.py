"""Parametric UHMWPE tibial insert (gmsh OCC) and its tetrahedral mesh.

Frame: x = medial-lateral (+x medial), y = anterior-posterior (+y anterior), z = superior;
origin on the tray stem axis in the tray-insert interface, backside plane z = 0.

The insert is built as one OCC solid (rounded-rectangle outline, flat plateau at
``nominal_thickness_mm``, two toroidal dishes, U-shaped posterior PCL cut-out, lock
features on the backside) and then split at the sagittal plane x = 0 into a medial and a
lateral volume (conformal interface, both in the physical volume ``VolumeTag.PART``) so that
the plateau can be tagged medial/lateral.  Faces are tagged by the rules of
:func:`classify_faces` (documented in docs/geometry.md); the same rules tag a user STEP
in :func:`build_insert_from_step`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from tkrwear_cli.config.design import KneeDesign
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry.gmsh_session import gmsh_session
from tkrwear_cli.geometry.tags import SurfaceTag, VolumeTag
from tkrwear_cli.io.atomic import atomic_path

#: faces that get the contact element size
REFINED_TAGS = (
    SurfaceTag.ARTICULAR_MEDIAL,
    SurfaceTag.ARTICULAR_LATERAL,
    SurfaceTag.BACKSIDE,
    SurfaceTag.LOCK_DOVETAIL_MEDIAL,
    SurfaceTag.LOCK_DOVETAIL_LATERAL,
    SurfaceTag.LOCK_PIN,
    SurfaceTag.LOCK_RIM,
)

#: tags that must be present (> 0 facets) for each lock kind
EXPECTED_TAGS = {
    "dovetail": (
        SurfaceTag.ARTICULAR_MEDIAL, SurfaceTag.ARTICULAR_LATERAL, SurfaceTag.BACKSIDE,
        SurfaceTag.LOCK_DOVETAIL_MEDIAL, SurfaceTag.LOCK_DOVETAIL_LATERAL, SurfaceTag.LOCK_PIN,
        SurfaceTag.RIM, SurfaceTag.PCL_CUTOUT,
    ),
    "pfc_rim": (
        SurfaceTag.ARTICULAR_MEDIAL, SurfaceTag.ARTICULAR_LATERAL, SurfaceTag.BACKSIDE,
        SurfaceTag.LOCK_RIM, SurfaceTag.RIM, SurfaceTag.PCL_CUTOUT,
    ),
}

_TOL = 0.05  # mm, bounding-box tolerance of the tagging rules


# ----------------------------------------------------------------------------------------
# analytic description (shared with rigid_parts / previews / tests)
# ----------------------------------------------------------------------------------------
def dish_centres(design: KneeDesign) -> dict[str, tuple[float, float, float]]:
    """(x, y, z) of each dish's lowest (dwell) point."""
    s2 = design.femur.condyle_spacing_mm / 2
    y, z = design.insert.dwell_point_y_mm, design.dish_bottom_z_mm
    return {"medial": (s2, y, z), "lateral": (-s2, y, z)}


def insert_top_z(design: KneeDesign, x, y):
    """Height of the articular surface (plateau or dish) at (x, y), ignoring the cut-out."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    T = design.insert.nominal_thickness_mm
    Rs, rc = design.dish_sagittal_radius_mm, design.dish_coronal_radius_mm
    a = Rs - rc
    z = np.full(np.broadcast(x, y).shape, T)
    for xc, yc, zb in dish_centres(design).values():
        za = zb + Rs  # torus axis height
        dy = y - yc
        # tube centre circle (radius a about the axis) in the y-z plane, lowest branch
        # a surface point (x, y, zs) is at distance r_ax from the torus axis with
        # (r_ax - a)^2 + (x - xc)^2 = rc^2 (outer branch), r_ax^2 = dy^2 + (za - zs)^2
        r_ax = a + np.sqrt(np.maximum(rc**2 - (x - xc) ** 2, 0.0))
        zs = za - np.sqrt(np.maximum(r_ax**2 - dy**2, 0.0))
        inside = (np.abs(x - xc) < rc) & (np.abs(dy) < r_ax)
        z = np.where(inside & (zs < z), zs, z)
    return z


# ----------------------------------------------------------------------------------------
# OCC construction
# ----------------------------------------------------------------------------------------
def _rounded_prism(occ, x0, y0, z0, dx, dy, dz, r):
    s = occ.addRectangle(x0, y0, z0, dx, dy, roundedRadius=r)
    out = occ.extrude([(2, s)], 0, 0, dz)
    return [e for e in out if e[0] == 3]


def _xz_polygon_prism(occ, pts_xz, y0, length):
    """Prism of a polygon given in the x-z plane at y = y0, extruded along +y."""
    p = [occ.addPoint(x, y0, z) for x, z in pts_xz]
    lines = [occ.addLine(p[i], p[(i + 1) % len(p)]) for i in range(len(p))]
    s = occ.addPlaneSurface([occ.addCurveLoop(lines)])
    out = occ.extrude([(2, s)], 0, length, 0)
    return [e for e in out if e[0] == 3]


def _build_insert_solid(gmsh, design: KneeDesign) -> list[tuple[int, int]]:
    """Create the insert as one OCC solid; returns its dimtags."""
    occ = gmsh.model.occ
    ins, lock = design.insert, design.lock
    W, D, T, rc = ins.insert_ml_width_mm, ins.insert_ap_depth_mm, ins.nominal_thickness_mm, ins.outline_corner_radius_mm

    if lock.kind == "dovetail":
        body = _rounded_prism(occ, -W / 2, -D / 2, 0, W, D, T, rc)
        h = lock.rail_height_mm
        e = h * math.tan(math.radians(lock.undercut_deg))
        xr = W / 2 - lock.rail_width_mm
        tools = []
        for sgn in (1.0, -1.0):
            pts = [(xr, h), (W / 2 + 1, h), (W / 2 + 1, -1.0), (xr + e * (h + 1.0) / h, -1.0)]
            pts = [(sgn * x, z) for x, z in pts]
            tools += _xz_polygon_prism(occ, pts, -D / 2 - 1.0, D + 2.0)
        r = lock.pin_diameter_mm / 2
        tools.append((3, occ.addCylinder(0, lock.pin_y_mm, -1.0, 0, 0, lock.pin_depth_mm + 1.0, r)))
        body, _ = occ.cut(body, tools)
    else:
        w, h = lock.rim_width_mm, lock.rim_height_mm
        lower = _rounded_prism(occ, -W / 2 + w, -D / 2 + w, 0, W - 2 * w, D - 2 * w, h, rc - w)
        upper = _rounded_prism(occ, -W / 2, -D / 2, h, W, D, T - h, rc)
        body, _ = occ.fuse(lower, upper)

    # dishes: solid tori (axis along x) whose lowest points are the dwell points
    Rs, rcor = design.dish_sagittal_radius_mm, design.dish_coronal_radius_mm
    tori = []
    for xc, yc, zb in dish_centres(design).values():
        tori.append((3, occ.addTorus(xc, yc, zb + Rs, Rs - rcor, rcor, zAxis=[1, 0, 0])))
    body, _ = occ.cut(body, tori)

    # U-shaped posterior PCL cut-out
    wn, dn = ins.pcl_cutout_width_mm, ins.pcl_cutout_depth_mm
    yc = -D / 2 + dn - wn / 2
    notch = [(3, occ.addCylinder(0, yc, -1.0, 0, 0, T + 2.0, wn / 2))]
    if yc > -D / 2 - 1.0:
        notch.append((3, occ.addBox(-wn / 2, -D / 2 - 1.0, -1.0, wn, yc + D / 2 + 1.0, T + 2.0)))
    body, _ = occ.cut(body, notch)
    occ.synchronize()
    vols = [e for e in body if e[0] == 3]
    if len(vols) != 1:
        raise TkrwearError(f"insert geometry: expected one solid after the booleans, got {len(vols)}")
    return vols


def _split_medial_lateral(gmsh, vols, half_extent_mm: float) -> list[tuple[int, int]]:
    """Split the solid(s) at x = 0 into conformal medial (x > 0) and lateral volumes."""
    occ = gmsh.model.occ
    L = half_extent_mm
    box_m = occ.addBox(0, -L, -L, L, 2 * L, 2 * L)
    box_l = occ.addBox(-L, -L, -L, L, 2 * L, 2 * L)
    med, _ = occ.intersect(vols, [(3, box_m)], removeObject=False, removeTool=True)
    lat, _ = occ.intersect(vols, [(3, box_l)], removeObject=True, removeTool=True)
    out, _ = occ.fragment(med, lat)
    occ.synchronize()
    return [e for e in out if e[0] == 3]


# ----------------------------------------------------------------------------------------
# tagging rules (parametric model and user STEP)
# ----------------------------------------------------------------------------------------
def _face_info(gmsh, f):
    m = gmsh.model
    bb = m.getBoundingBox(2, f)
    c = np.array(m.occ.getCenterOfMass(2, f))
    _, uv = m.getClosestPoint(2, f, c.tolist())
    n = np.array(m.getNormal(f, list(uv)))
    n = n / max(np.linalg.norm(n), 1e-300)
    return {"bbox": bb, "centroid": c, "normal": n, "type": m.getType(2, f)}


def classify_faces(gmsh, design: KneeDesign, vols) -> dict[SurfaceTag, list[int]]:
    """Tag the boundary faces of ``vols`` by the documented rules (first match wins).

    1. BACKSIDE: planar face, |n_z| > 0.99, entirely at z <= tol (the backside plane z = 0).
    2. LOCK_PIN (dovetail): face inside the pin hole's cylinder (radius + tol about the pin
       axis) and below pin_depth + tol.
    3. PCL_CUTOUT: near-vertical face (|n_z| < 0.5) inside the cut-out's box
       |x| <= width/2 + tol, y <= -D/2 + depth + tol.
    4. LOCK_*: any other face entirely below the lock height + tol: LOCK_DOVETAIL_MEDIAL
       (centroid x > 0) / LOCK_DOVETAIL_LATERAL (x < 0), or LOCK_RIM for the PFC step.
    5. ARTICULAR_MEDIAL / _LATERAL: |n_z| > 0.5 (normal at the face point closest to its
       centroid) and centroid above mid-height; medial if centroid x > 0.
    6. RIM: everything else (free periphery).
    Faces shared by two volumes (the x = 0 split) are interior and not tagged.
    """
    ins, lock = design.insert, design.lock
    D = ins.insert_ap_depth_mm
    counts: dict[int, int] = {}
    for v in vols:
        for _, f in gmsh.model.getBoundary([v], combined=False, oriented=False):
            counts[abs(f)] = counts.get(abs(f), 0) + 1
    faces = sorted(f for f, k in counts.items() if k == 1)
    zs = [gmsh.model.getBoundingBox(3, v[1]) for v in vols]
    zmid = 0.5 * (min(b[2] for b in zs) + max(b[5] for b in zs))
    h_lock = design.lock_height_mm
    out: dict[SurfaceTag, list[int]] = {t: [] for t in SurfaceTag}
    for f in faces:
        info = _face_info(gmsh, f)
        x0, y0, z0, x1, y1, z1 = info["bbox"]
        c, n = info["centroid"], info["normal"]
        nz = abs(n[2])
        if info["type"] == "Plane" and nz > 0.99 and z1 <= _TOL:
            tag = SurfaceTag.BACKSIDE
        elif (
            lock.kind == "dovetail"
            and max(abs(x0), abs(x1)) <= lock.pin_diameter_mm / 2 + _TOL
            and y0 >= lock.pin_y_mm - lock.pin_diameter_mm / 2 - _TOL
            and y1 <= lock.pin_y_mm + lock.pin_diameter_mm / 2 + _TOL
            and z1 <= lock.pin_depth_mm + _TOL
        ):
            tag = SurfaceTag.LOCK_PIN
        elif (
            nz < 0.5
            and max(abs(x0), abs(x1)) <= ins.pcl_cutout_width_mm / 2 + _TOL
            and y1 <= -D / 2 + ins.pcl_cutout_depth_mm + _TOL
        ):
            tag = SurfaceTag.PCL_CUTOUT
        elif z1 <= h_lock + _TOL:
            if lock.kind == "dovetail":
                tag = SurfaceTag.LOCK_DOVETAIL_MEDIAL if c[0] > 0 else SurfaceTag.LOCK_DOVETAIL_LATERAL
            else:
                tag = SurfaceTag.LOCK_RIM
        elif nz > 0.5 and c[2] > zmid:
            tag = SurfaceTag.ARTICULAR_MEDIAL if c[0] > 0 else SurfaceTag.ARTICULAR_LATERAL
        else:
            tag = SurfaceTag.RIM
        out[tag].append(f)
    return out


# ----------------------------------------------------------------------------------------
# meshing
# ----------------------------------------------------------------------------------------
def _mesh_tag_write(gmsh, design: KneeDesign, vols, msh_path, t0: float) -> dict:
    m = gmsh.model
    occ_volume = float(sum(m.occ.getMass(3, v[1]) for v in vols))
    groups = classify_faces(gmsh, design, vols)
    missing = [t.name for t in (SurfaceTag.ARTICULAR_MEDIAL, SurfaceTag.ARTICULAR_LATERAL) if not groups[t]]
    if missing:  # seen at insert.sagittal_conformity_ratio <= 1.2 (a study found it): refuse before meshing
        what = "cad.insert_step" if design.cad is not None and design.cad.insert_step else \
            f"insert.sagittal_conformity_ratio = {design.insert.sagittal_conformity_ratio}"
        raise TkrwearError(f"{what}: the built insert has no {' / '.join(missing)} face by the rules of "
                           f"docs/geometry.md (this geometry cannot be tagged; change the insert design)")
    for tag in SurfaceTag:
        if groups[tag]:
            m.addPhysicalGroup(2, groups[tag], tag=int(tag), name=tag.name)
    m.addPhysicalGroup(3, [v[1] for v in vols], tag=int(VolumeTag.PART), name=VolumeTag.PART.name)

    missing = [t.name for t in EXPECTED_TAGS[design.lock.kind] if not groups[t]]
    if missing:
        raise TkrwearError(f"insert: no face is tagged {', '.join(missing)} by the rules of docs/geometry.md; expected "
                           f"a {design.lock.kind} insert (lock.kind) in the frame of docs/geometry.md")
    h = float(design.mesh.size_contact_mm)
    hmax = h * design.mesh.interior_size_factor
    refined = [f for t in REFINED_TAGS for f in groups[t]]
    fd = m.mesh.field.add("Distance")
    m.mesh.field.setNumbers(fd, "SurfacesList", refined)
    extent = max(design.insert.insert_ml_width_mm, design.insert.insert_ap_depth_mm)
    m.mesh.field.setNumber(fd, "Sampling", int(min(400, max(60, 2.0 * extent / h))))
    ft = m.mesh.field.add("Threshold")
    m.mesh.field.setNumber(ft, "InField", fd)
    m.mesh.field.setNumber(ft, "SizeMin", h)
    m.mesh.field.setNumber(ft, "SizeMax", hmax)
    m.mesh.field.setNumber(ft, "DistMin", design.mesh.refine_band_mm)
    m.mesh.field.setNumber(ft, "DistMax", design.mesh.refine_band_mm + design.mesh.grading_distance_mm)
    m.mesh.field.setAsBackgroundMesh(ft)
    opt = gmsh.option
    opt.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    opt.setNumber("Mesh.MeshSizeFromPoints", 0)
    opt.setNumber("Mesh.MeshSizeFromCurvature", 0)
    opt.setNumber("Mesh.MeshSizeMin", 0.25 * h)
    opt.setNumber("Mesh.MeshSizeMax", hmax)
    opt.setNumber("Mesh.Optimize", 1)
    m.mesh.generate(3)

    # ---- summary ----
    node_tags, coords, _ = m.mesh.getNodes()
    xyz = coords.reshape(-1, 3)
    index = {int(t): i for i, t in enumerate(node_tags)}
    tet_tags, tet_nodes = [], []
    for v in vols:
        types, etags, enodes = m.mesh.getElements(3, v[1])
        for ty, et, en in zip(types, etags, enodes):
            if ty != 4:
                raise TkrwearError(f"insert mesh: unexpected 3D element type {ty}")
            tet_tags.append(et)
            tet_nodes.append(en)
    tet_tags = np.concatenate(tet_tags)
    conn = np.vectorize(index.__getitem__)(np.concatenate(tet_nodes).astype(np.int64)).reshape(-1, 4)
    p = xyz[conn]
    vol6 = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    mesh_volume = float(np.abs(vol6).sum() / 6.0)
    q_sicn = np.asarray(m.mesh.getElementQualities(tet_tags, "minSICN"))
    q_gamma = np.asarray(m.mesh.getElementQualities(tet_tags, "gamma"))
    tri_counts, backside_z = {}, []
    for tag in SurfaceTag:
        n = 0
        for f in groups[tag]:
            types, etags, enodes = m.mesh.getElements(2, f)
            n += sum(len(et) for et in etags)
            if tag == SurfaceTag.BACKSIDE:
                nt, nc, _ = m.mesh.getNodes(2, f, includeBoundary=True)
                backside_z.append(nc.reshape(-1, 3)[:, 2])
        if groups[tag]:
            tri_counts[tag.name] = n
    bz = np.concatenate(backside_z) if backside_z else np.zeros(1)
    summary = {
        "design": design.name,
        "lock": design.lock.kind,
        "interference_mm": design.lock.interference_mm,
        "mesh_level": design.mesh.level,
        "size_contact_mm": h,
        "size_interior_mm": hmax,
        "nodes": int(len(node_tags)),
        "tetrahedra": int(len(tet_tags)),
        "triangles": tri_counts,
        "faces": {t.name: groups[t] for t in SurfaceTag if groups[t]},
        "quality_minSICN": {"min": float(q_sicn.min()), "mean": float(q_sicn.mean())},
        "quality_gamma": {"min": float(q_gamma.min()), "mean": float(q_gamma.mean())},
        "bbox_mm": {"min": xyz.min(axis=0).tolist(), "max": xyz.max(axis=0).tolist()},
        "volume_mesh_mm3": mesh_volume,
        "volume_occ_mm3": occ_volume,
        "backside_max_abs_z_mm": float(np.abs(bz).max()),
        "msh_path": str(msh_path),
    }
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.option.setNumber("Mesh.SaveAll", 0)
    with atomic_path(msh_path, ".msh") as tmp:
        gmsh.write(str(tmp))
    summary["build_seconds"] = time.perf_counter() - t0
    return summary


def build_insert(design: KneeDesign, msh_path, *, verbosity: int = 0, threads: int = 1) -> dict:
    """Build, tag and mesh the parametric insert; write ``msh_path`` (gmsh 4.1).

    Returns a summary dict: node / tetrahedron counts, triangles per tag name, gmsh
    quality (minSICN and gamma, min and mean), element sizes, bounding box, mesh and OCC
    volumes, the maximum |z| of the backside nodes and the build time.
    """
    t0 = time.perf_counter()
    msh_path = Path(msh_path)
    with gmsh_session(f"insert_{design.name}", verbosity=verbosity, threads=threads) as gmsh:
        vols = _build_insert_solid(gmsh, design)
        vols = _split_medial_lateral(gmsh, vols, _half_extent(design))
        return _mesh_tag_write(gmsh, design, vols, msh_path, t0)


def export_insert_step(design: KneeDesign, step_path) -> Path:
    """Write the parametric insert (one solid, not split) as a STEP file."""
    step_path = Path(step_path)
    with gmsh_session(f"insert_step_{design.name}") as gmsh:
        _build_insert_solid(gmsh, design)
        with atomic_path(step_path, ".step") as tmp:
            gmsh.write(str(tmp))
    return step_path


def build_insert_from_step(step_path, design: KneeDesign, msh_path, *, verbosity: int = 0, threads: int = 1) -> dict:
    """Import a user insert from STEP (mm, the frame of docs/geometry.md), tag and mesh it.

    The solid is split at x = 0 like the parametric model, then tagged by
    :func:`classify_faces` using the design's lock kind / lock height / pin / cut-out
    dimensions as the rule thresholds.
    """
    t0 = time.perf_counter()
    step_path, msh_path = Path(step_path), Path(msh_path)
    if not step_path.is_file():
        raise TkrwearError(f"{step_path}: STEP file not found")
    with gmsh_session(f"insert_from_step_{design.name}", verbosity=verbosity, threads=threads) as gmsh:
        gmsh.option.setString("Geometry.OCCTargetUnit", "MM")
        try:
            ents = gmsh.model.occ.importShapes(str(step_path))
        except Exception as exc:  # gmsh raises a bare Exception
            raise TkrwearError(f"{step_path}: cannot import STEP: {exc}") from None
        gmsh.model.occ.synchronize()
        vols = [e for e in ents if e[0] == 3]
        if len(vols) != 1:
            raise TkrwearError(f"{step_path}: expected exactly one solid, found {len(vols)}")
        bb = gmsh.model.getBoundingBox(3, vols[0][1])
        if abs(bb[2]) > 1e-3:
            raise TkrwearError(f"{step_path}: the backside must lie in z = 0 (found z_min = {bb[2]:.4g} mm)")
        vols = _split_medial_lateral(gmsh, vols, 2 * max(abs(c) for c in bb) + 10.0)
        return _mesh_tag_write(gmsh, design, vols, msh_path, t0)


def _half_extent(design: KneeDesign) -> float:
    ins = design.insert
    return max(ins.insert_ml_width_mm, ins.insert_ap_depth_mm, ins.nominal_thickness_mm) + 10.0
