"""Tetrahedron count and gmsh memory of a mesh, estimated from its size field before gmsh runs.

A mesh whose size field is :math:`h(\\mathbf{x})` (mm) has about

.. math:: N_{tet} \\approx k \\int_V \\frac{dV}{v_{reg}\\,h(\\mathbf{x})^3}, \\qquad v_{reg} = \\frac{h^3}{6\\sqrt{2}}

tetrahedra (:math:`v_{reg}` is the volume of the regular tetrahedron of edge :math:`h`; the
factor :math:`k` absorbs how far gmsh's Delaunay elements are from regular). The integral is
taken over the part with the same size field the builders give gmsh (a ``Threshold`` on the
distance to the contact point for the benchmark parts, to the refined faces for the knee
insert). :math:`k` is fitted per builder on two small meshes (the geometric mean of
actual / integral: 0.64 for the block, 1.22 for the insert) and checked on larger ones:

=====================  ===============  ==========  ==============  ===================
part                   size (mm)        tetrahedra  peak RSS (MB)   role
=====================  ===============  ==========  ==============  ===================
Hertz block (quarter)  0.8 / 0.4        2526 / 7443      69 / 71     fit of ``k``
Hertz block (quarter)  0.15 / 0.1       79776 / 244540  108 / 190    check: estimate 1.15x / 1.18x
AMK insert             1.397 / 1.0      19645 / 39991   146 / 211    fit of ``k``
AMK insert             0.889 (medium)   51299             244        check: estimate 1.29x
=====================  ===============  ==========  ==============  ===================

(measured with gmsh 4 on this machine, one thread, ``resource.getrusage`` in a fresh process;
the import baseline is 58 MB). Memory: :data:`BASE_MB` plus :data:`KB_PER_TET` per tetrahedron,
the larger of the two measured slopes (knee 3.1 kB, block 0.5 kB per tetrahedron between the
two larger meshes of each). Assumption: the estimate is good to about a factor 2 (it ignores
the surface meshes' own grading and the curvature of the dishes), enough for a guard whose
default (``mesh.max_tetrahedra`` = 1,000,000: about 3.2 GB and a few minutes of gmsh by these
slopes) sits 7x above the largest shipped mesh (the knee at level high).
"""

from __future__ import annotations

import math

import numpy as np

#: gmsh's peak resident memory: import baseline (MB) and the measured slope (kB per tetrahedron)
BASE_MB = 60.0
KB_PER_TET = 3.2
#: the fitted Delaunay factors k (see the module docstring)
K_BENCHMARK = 0.64
K_KNEE = 1.22
V_REGULAR = 1.0 / (6.0 * math.sqrt(2.0))  # regular tetrahedron volume / edge^3


def memory_mb(n_tets: float) -> float:
    """gmsh's estimated peak memory (MB) for ``n_tets`` tetrahedra."""
    return BASE_MB + KB_PER_TET * n_tets / 1024.0


def _threshold(d, h_min, h_max, d_min, d_max):
    """gmsh's ``Threshold`` field: h_min below d_min, linear to h_max at d_max, h_max beyond."""
    t = np.clip((d - d_min) / max(d_max - d_min, 1e-300), 0.0, 1.0)
    return h_min + t * (h_max - h_min)


def _directions(n: int = 1500) -> np.ndarray:
    """``n`` unit vectors spread evenly over the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _inside_benchmark(geom, p: np.ndarray) -> np.ndarray:
    """Points ``p`` (n, 3) inside the benchmark part (block, disk, cup; symmetry cut)."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    L, h = geom.width_mm / 2, geom.thickness_mm
    top = 0.0
    if geom.kind == "cup":
        rc = geom.cup_radius_mm
        top = rc - math.sqrt(rc * rc - L * L)
    ok = (z >= -h) & (z <= top)
    if geom.kind == "block":
        ok &= (np.abs(x) <= L) & (np.abs(y) <= L)
    else:
        ok &= x * x + y * y <= L * L
    if geom.kind == "cup":
        ok &= x * x + y * y + (z - geom.cup_radius_mm) ** 2 >= geom.cup_radius_mm ** 2
    if geom.symmetry == "quarter":
        ok &= (x >= 0) & (y >= 0)
    elif geom.symmetry == "half":
        ok &= y >= 0
    return ok


def estimate_benchmark_tets(geom, mesh) -> float:
    """Estimated tetrahedra of :func:`~tkrwear_cli.geometry.benchmarks.build_benchmark_part`.

    Radial quadrature about the contact point (the origin, where the size field's distance is
    measured): :math:`N = k \\int_0^{r_{max}} A_{in}(r)\\, dr / (v_{reg} h(r)^3)` with
    :math:`A_{in}(r) = 4\\pi r^2 f(r)`, :math:`f` the fraction of a sphere of radius r inside the
    part (1500 directions), on 600 radii (midpoint rule).
    """
    L, h = geom.width_mm / 2, geom.thickness_mm
    r_max = math.sqrt(2 * (L * 1.01) ** 2 + (h + L) ** 2)
    edges = np.linspace(0.0, r_max, 601)
    r = 0.5 * (edges[1:] + edges[:-1])
    dr = np.diff(edges)
    u = _directions()
    frac = _inside_benchmark(geom, r[:, None, None] * u[None, :, :]).mean(axis=1)
    size = _threshold(r, mesh.size_contact_mm, mesh.size_far_mm, mesh.refine_radius_mm,
                      mesh.refine_radius_mm + 3 * mesh.size_far_mm)
    n = float(np.sum(4 * math.pi * r * r * frac * dr / (V_REGULAR * size ** 3)))
    return K_BENCHMARK * n  # (geometry_order = 2 adds nodes, not tetrahedra)


def estimate_knee_tets(design) -> float:
    """Estimated tetrahedra of :func:`~tkrwear_cli.geometry.knee.build_insert`.

    The insert as a slab of plan area :math:`A` (rounded outline minus the PCL cut-out) and mean
    thickness :math:`T = V / A` (nominal thickness minus the dishes, taken as paraboloid caps
    :math:`\\pi a_c a_s d / 2`, and the lock rebates), refined on both faces (articular and
    backside): :math:`N = k\\, 2A \\int_0^{T/2} dd / (v_{reg} h(d)^3)` with the insert's
    ``Threshold`` (``size_contact_mm`` up to ``refine_band_mm``, linear to
    ``interior_size_factor`` x that over ``grading_distance_mm``).
    """
    ins, lock, m = design.insert, design.lock, design.mesh
    W, D, T, rc = ins.insert_ml_width_mm, ins.insert_ap_depth_mm, ins.nominal_thickness_mm, ins.outline_corner_radius_mm
    area = W * D - (4 - math.pi) * rc * rc - ins.pcl_cutout_width_mm * ins.pcl_cutout_depth_mm
    a_c, a_s = design.dish_half_widths_mm()
    vol = area * T - 2 * (math.pi * a_c * a_s * ins.dish_depth_mm / 2)
    if lock.kind == "dovetail":
        vol -= 2 * lock.rail_width_mm * lock.rail_height_mm * D + math.pi * (lock.pin_diameter_mm / 2) ** 2 * lock.pin_depth_mm
    else:
        vol -= lock.rim_width_mm * lock.rim_height_mm * 2 * (W + D)
    t_mean = max(vol / area, 1e-6)
    h = float(m.size_contact_mm)
    edges = np.linspace(0.0, t_mean / 2, 401)
    d = 0.5 * (edges[1:] + edges[:-1])
    size = _threshold(d, h, h * m.interior_size_factor, m.refine_band_mm, m.refine_band_mm + m.grading_distance_mm)
    return K_KNEE * float(np.sum(2 * area * np.diff(edges) / (V_REGULAR * size ** 3)))


def estimate_tets(cfg) -> float:
    """Estimated tetrahedra of the part a benchmark (``RunConfig``) or knee config meshes."""
    if cfg.kind == "benchmark":
        return estimate_benchmark_tets(cfg.geometry, cfg.mesh)
    return estimate_knee_tets(cfg)


def check_mesh_size(cfg, source: str, allow_large: bool = False) -> float:
    """Refuse, before gmsh runs, a mesh estimated above ``mesh.max_tetrahedra``; return the estimate.

    Raises
    ------
    TkrwearError
        One line naming the config file, the key, the estimate (tetrahedra and gmsh memory) and
        the limit, unless ``allow_large``.
    """
    from tkrwear_cli.errors import TkrwearError

    n = estimate_tets(cfg)
    limit = cfg.mesh.max_tetrahedra
    if n > limit and not allow_large:
        raise TkrwearError(
            f"{source}: mesh.size_contact_mm = {cfg.mesh.size_contact_mm:g} gives an estimated {n:.3g} tetrahedra "
            f"(about {memory_mb(n) / 1024:.3g} GB for gmsh), above mesh.max_tetrahedra = {limit}; coarsen the mesh, "
            f"raise mesh.max_tetrahedra, or pass `tkrwear mesh --allow-large`")
    return n
