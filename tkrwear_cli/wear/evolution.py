"""Wear evolution of an insert: simulate, wear, creep, move the surface, repeat (seed Fig. 23).

Pure orchestration of the numerics: the contact solution is a callable
``simulate(msh_path) -> {surface: fields}`` (fields in the layout of docs/fields.md), so the
same loop runs on the deformable solver or the rigid-body fast path and is testable with a
stand-in. The caller owns the files; this module only writes the worn meshes it is told to.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry.tags import SurfaceTag
from tkrwear_cli.wear.creep import creep_depth_mm
from tkrwear_cli.wear.frames import SurfaceFrames, surface_frames
from tkrwear_cli.wear.laws import cross_shear
from tkrwear_cli.wear.geometry_update import (
    depth_volume_mm3, read_tagged_msh, surface_normals, volume_lost_mm3, worn_mesh, write_stl, write_worn_msh,
)

SURFACE_TAGS = {"articular": (SurfaceTag.ARTICULAR_MEDIAL, SurfaceTag.ARTICULAR_LATERAL),
                "backside": (SurfaceTag.BACKSIDE,)}
MINUTES_PER_MC_AT_1HZ = 1e6 / 60.0


def wall_nodes(mesh) -> np.ndarray:
    """Nodes of the faces that do not wear (rim, lock faces, PCL cut-out): held in place by the
    geometry update, so that the volume lost is exactly the volume swept by the worn surfaces."""
    walls = [t for t in SurfaceTag if t not in (SurfaceTag.ARTICULAR_MEDIAL, SurfaceTag.ARTICULAR_LATERAL,
                                                 SurfaceTag.BACKSIDE) and t >= SurfaceTag.ARTICULAR_MEDIAL]
    return mesh.nodes(*walls)


def cross_shear_mean(frames: SurfaceFrames) -> float:
    """Frictional-work-weighted mean over nodes of the cross-shear ratio (seed eq. 3)."""
    w = frames.ps_mpa_mm().sum(axis=0) * frames.nodal_area_mm2
    return float(np.sum(w * cross_shear(frames)) / w.sum()) if w.sum() > 0 else 0.0


@dataclass
class UpdateRecord:
    """One geometry update: wear over [start_mc, end_mc] per surface."""

    start_mc: float
    end_mc: float
    surfaces: dict = field(default_factory=dict)
    worn_msh: Path | None = None

    def row(self, surface: str) -> dict:
        return {"start_mc": self.start_mc, "end_mc": self.end_mc, **{k: v for k, v in self.surfaces[surface].items()
                                                                     if not isinstance(v, np.ndarray)}}


def evolve(msh_path: Path, simulate: Callable[[Path], dict], make_law: Callable[[str], object],
           update_mc: float, total_mc: float, out_dir: Path, creep: bool = True,
           cycles_per_minute: float = 60.0, progress=None) -> list[UpdateRecord]:
    """Run the wear loop and write ``out_dir/worn_<k>.msh`` and ``.stl`` after each update.

    Parameters
    ----------
    msh_path : the unworn insert mesh (gmsh, tags of ``tkrwear_cli.geometry.tags``).
    simulate : contact fields per surface of a mesh file.
    make_law : surface name -> a wear law (``tkrwear_cli.wear.laws``) for that surface, with its
        run options (energy_mo's periodicity tolerance: ``tkrwear_cli.wear.factory.law_factory``).
    update_mc, total_mc : geometry update interval and duration (million cycles).
    creep : add seed eq. (18) creep (natural log) to the surface motion; it moves the
        geometry (dimensional change) but is not counted as wear volume (gravimetric).

    Returns
    -------
    One ``UpdateRecord`` per update, with per surface: ``wear_volume_depth_mm3`` (sum of
    nodal depth x nodal area), ``wear_volume_mesh_mm3`` (mesh volume lost by the wear
    displacement alone), ``creep_volume_mm3``, ``max_wear_depth_mm``, ``max_creep_mm``,
    ``mean_pressure_mpa``, ``mean_cross_shear``, ``sliding_distance_mm``.
    """
    n_updates = int(round(total_mc / update_mc))
    if n_updates < 1 or abs(n_updates * update_mc - total_mc) > 1e-9 * total_mc:
        raise TkrwearError(f"wear.total_mc = {total_mc} must be a whole multiple of wear.update_mc = {update_mc}")
    base = read_tagged_msh(msh_path)
    points = base.points.copy()
    tri_all = np.concatenate([base.triangles(*t) for t in SURFACE_TAGS.values()])
    surf_nodes = np.unique(tri_all)
    fixed = wall_nodes(base)
    creep_total = np.zeros(len(points))
    states: dict = {}
    laws: dict = {}
    records = []
    current = Path(msh_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    for k in range(n_updates):
        t0_mc, t1_mc = k * update_mc, (k + 1) * update_mc
        fields = simulate(current)
        rec = UpdateRecord(t0_mc, t1_mc)
        depth_wear = np.zeros(len(points))
        depth_creep = np.zeros(len(points))
        normals_all = surface_normals(points, tri_all, base.tets)
        for surface, f in fields.items():
            frames = surface_frames(f)
            ids = np.asarray(f["node_ids"])
            if surface not in laws:
                laws[surface] = make_law(surface)
                states[surface] = laws[surface].initial_state(frames)
            d, states[surface] = laws[surface].depth(frames, states[surface], update_mc * 1e6)
            depth_wear[ids] += d
            c = np.zeros(len(ids))
            if creep:
                p_mean = frames.pressure_mpa.mean(axis=0)
                h = np.maximum(np.abs(points[ids, 2]) if surface == "articular" else
                               np.full(len(ids), np.ptp(points[:, 2])), 1e-3)
                minutes = MINUTES_PER_MC_AT_1HZ * 60.0 / cycles_per_minute
                c = np.maximum(creep_depth_mm(t1_mc * minutes, p_mean, h) - creep_depth_mm(t0_mc * minutes, p_mean, h), 0)
                depth_creep[ids] += c
            on = frames.pressure_mpa.max(axis=0) > 0
            rec.surfaces[surface] = {
                "wear_volume_depth_mm3": depth_volume_mm3(d, frames.nodal_area_mm2),
                "creep_volume_mm3": depth_volume_mm3(c, frames.nodal_area_mm2),
                "max_wear_depth_mm": float(d.max(initial=0.0)), "max_creep_mm": float(c.max(initial=0.0)),
                "mean_pressure_mpa": float(np.average(frames.pressure_mpa[:, on].mean(axis=0),
                                                      weights=frames.nodal_area_mm2[on])) if on.any() else 0.0,
                "mean_cross_shear": cross_shear_mean(frames),
                "sliding_distance_mm": float(frames.slip_length_mm.sum(axis=0).max(initial=0.0)),
                "node_ids": ids, "wear_depth_mm": d, "creep_depth_mm": c,
            }
        n_s = normals_all[surf_nodes]
        wear_only = worn_mesh(points, base.tets, surf_nodes, depth_wear[surf_nodes], n_s, fixed)
        lost = volume_lost_mm3(points, wear_only, base.tets)
        total_depth = sum(r["wear_volume_depth_mm3"] for r in rec.surfaces.values())
        for surface, r in rec.surfaces.items():
            share = r["wear_volume_depth_mm3"] / total_depth if total_depth > 0 else 0.0
            r["wear_volume_mesh_mm3"] = lost * share
        new_points = worn_mesh(points, base.tets, surf_nodes, (depth_wear + depth_creep)[surf_nodes], n_s, fixed)
        creep_total += depth_creep
        current = write_worn_msh(msh_path, new_points, out_dir / f"worn_{k + 1:02d}.msh")
        write_stl(new_points, tri_all, out_dir / f"worn_{k + 1:02d}.stl")
        rec.worn_msh = current
        points = new_points
        records.append(rec)
        if progress:
            progress(rec)
    return records


def frozen_interval_volume_mm3(law, fields: dict, cycles: float) -> float:
    """Wear volume of ``cycles`` gait cycles on fixed fields (no geometry update), mm^3.

    .. math:: V = \\sum_i d_i A_i, \\quad d = \\text{law.depth}(\\text{frames}, \\text{initial state}, N)

    The volume the law gives one surface's contact fields (docs/fields.md) before the geometry
    moves; used to compare test conditions on the unworn insert.
    """
    frames = surface_frames(fields)
    d, _ = law.depth(frames, law.initial_state(frames), cycles)
    return float(np.dot(d, frames.nodal_area_mm2))


def interval_rows(records: list, per: int) -> list[dict]:
    """Group update records into intervals of ``per`` updates, per surface (the weighing intervals).

    Each row: ``surface``, ``interval_start_mc``, ``interval_end_mc``, ``predicted_mm3`` (sum of the
    nodal depth x area volumes), ``predicted_mesh_mm3``, ``creep_volume_mm3``, ``max_wear_depth_mm``
    and the mean ``mean_pressure_mpa``, ``mean_cross_shear`` and ``sliding_distance_mm`` of its updates.
    """
    rows = []
    for s in sorted(records[0].surfaces):
        for j in range(0, len(records), per):
            grp = records[j:j + per]
            r = [g.surfaces[s] for g in grp]
            rows.append({
                "surface": s, "interval_start_mc": grp[0].start_mc, "interval_end_mc": grp[-1].end_mc,
                "predicted_mm3": sum(x["wear_volume_depth_mm3"] for x in r),
                "predicted_mesh_mm3": sum(x["wear_volume_mesh_mm3"] for x in r),
                "creep_volume_mm3": sum(x["creep_volume_mm3"] for x in r),
                "max_wear_depth_mm": max(x["max_wear_depth_mm"] for x in r),
                "mean_pressure_mpa": float(np.mean([x["mean_pressure_mpa"] for x in r])),
                "mean_cross_shear": float(np.mean([x["mean_cross_shear"] for x in r])),
                "sliding_distance_mm": float(np.mean([x["sliding_distance_mm"] for x in r]))})
    return rows
