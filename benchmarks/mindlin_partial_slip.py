"""Mindlin partial slip: stick radius, tractions, force-travel and hysteresis against the analytic solution.

Rigid sphere R 35 mm on a linear-elastic block (E 680 MPa, nu 0.3; 30 x 15 x 20 mm half model,
plane y = 0), P = 665 N applied without friction, then friction mu switched on and the sphere
moved along +x (travel-controlled, Q measured, P force-controlled) to the travels Mindlin's
compliance gives for Q/(mu P) = 0.3 and 0.6, then back to 0.2, -0.2 and -0.6 on the
Mindlin-Deresiewicz unloading branch. P1 tetrahedra, vertex quadrature, friction law
``return_map`` with the Uzawa loop (contact.uzawa_iterations = 10, tolerance 1e-5 mm), at
mu = 0.15 and 0.3 over the mesh levels ``SIZES_MM``; at the level ``MID`` also k_t doubled,
the plain return map (no Uzawa), both, and nu = 0.46. Each case is cached under
runs/bench/mindlin_cases, so the levels can run in separate invocations (each < 15 min here).

Writes benchmarks/out/mindlin_partial_slip.{csv,md} from every cached case. Run:
    cd benchmarks && PYTHONPATH=.. ../.venv/bin/python mindlin_partial_slip.py [h_mm ...]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import dolfinx_solver  # noqa: F401
import dolfinx.io.gmsh as dgmsh
import numpy as np
from mpi4py import MPI

from _common import RUNS, machine_note, write_tables
from tkrwear_cli.config.load import load_config
from tkrwear_cli.fem.partial_slip import elastic_tangential_compliance_um, run_partial_slip
from tkrwear_cli.geometry.gmsh_session import gmsh_session
from tkrwear_cli.materials.registry import make_material
from tkrwear_cli.stages.mesh import run_mesh
from tkrwear_cli.stages.runconfig import MESH_FILE

SIZES_MM = [0.45, 0.3]  #: 0.22 mm: one case did not finish within 15 min on the loaded 2-core machine
MID = 0.45  #: the level of the k_t, Uzawa and nu variants (cheap: about 1 min each here)
MUS = [0.15, 0.3]
FINEST_MUS = MUS  #: mu at the finest level (one mu only, e.g. [0.3], to add a costly finer level)
RATIOS, BACK = [0.3, 0.6], [0.2, -0.2, -0.6]
NU = 0.3  #: P1 tetrahedra lock at nu 0.46 (measured: the variant row); Mindlin's coupling error is second order
CASES = Path(RUNS) / "mindlin_cases"

CONFIG = """
[geometry]
kind = "block"
width_mm = 30.0
thickness_mm = 20.0
symmetry = "half"
[indenter]
radius_mm = 35.0
[loading]
loads_n = [665.0]
[material]
name = "linear_elastic"
nu = {nu}
[contact]
friction_coefficient = {mu}
friction_law = "return_map"
tangential_stiffness_factor = {ktf}
uzawa_iterations = {uzawa}
[mesh]
size_contact_mm = {h}
size_far_mm = 5.0
refine_radius_mm = 3.5
degree = 1
"""


def variants(sizes):
    """(h, mu, kt_factor, uzawa, nu) of every case of the table."""
    out = [(h, mu, 1.0, 10, NU) for h in sizes for mu in (FINEST_MUS if h == SIZES_MM[-1] else MUS)]
    if MID in sizes:
        out += [(MID, 0.3, 2.0, 10, NU), (MID, 0.3, 1.0, 0, NU), (MID, 0.3, 2.0, 0, NU), (MID, 0.3, 1.0, 10, 0.46)]
    return out


def case(h, mu, ktf=1.0, uzawa=10, nu=NU):
    """Rows of one case, cached in CASES (json rows + npz nodal slips) so that levels run separately."""
    key = f"h{h}_mu{mu}_kt{ktf}_uz{uzawa}_nu{nu}"
    js, nz = CASES / f"{key}.json", CASES / f"{key}.npz"
    if js.exists():
        rows = json.loads(js.read_text())
        slips = np.load(nz)
        for i, r in enumerate(rows):
            r["_slip"] = slips[f"s{i}"]
        return rows
    CASES.mkdir(parents=True, exist_ok=True)
    run = RUNS / f"mindlin_h{h}"
    toml = CASES / f"{key}.toml"
    toml.write_text(CONFIG.format(mu=mu, h=h, ktf=ktf, uzawa=uzawa, nu=nu))
    if not (run / "mesh" / MESH_FILE).exists():
        run_mesh(toml, run, progress=lambda *a, **k: None)
    cfg = load_config(toml)
    with gmsh_session("read") as gmsh:
        gmsh.open(str(run / "mesh" / MESH_FILE))
        md = dgmsh.model_to_mesh(gmsh.model, MPI.COMM_WORLD, 0, gdim=3)
    mat = make_material("linear_elastic", nu=nu)
    t0 = time.perf_counter()
    rows = run_partial_slip(md.mesh, md.facet_tags, cfg, mat, RATIOS, BACK)
    wall = time.perf_counter() - t0
    out, slips = [], {}
    for i, r in enumerate(rows):
        f = r.pop("fields")
        slide = r["kind"] == "slide"
        nan = float("nan")
        out.append({"size_contact_mm": h, "dofs": 3 * md.mesh.geometry.index_map().size_global, "mu": mu, "nu": nu,
                    "kt_factor": ktf, "uzawa": uzawa, "kind": r["kind"], "target_ratio": r["target_ratio"],
                    "travel_um": 1e3 * r["travel_mm"], "travel_mindlin_um": 1e3 * r["travel_mindlin_mm"],
                    "q_over_mu_p": r["q_over_mu_p"], "c_mm": r["c_mm"], "c_mindlin_mm": r["c_mindlin_mm"],
                    "err_c_pct": 100 * (r["c_mm"] / r["c_mindlin_mm"] - 1) if slide else nan,
                    "err_c_fe_a_pct": 100 * (r["c_mm"] / r["c_mindlin_fe_a_mm"] - 1) if slide else nan,
                    "a_fe_mm": r["a_fe_mm"], "a_hertz_mm": r["a_hertz_mm"],
                    "rms_q_stick": r.get("rms_stick", nan), "rms_q_slip": r.get("rms_slip", nan),
                    "stuck_slip_max_um": 1e3 * r["stuck_slip_max_mm"],
                    "sliding_slip_max_um": 1e3 * r["sliding_slip_max_mm"],
                    "sliding_slip_mean_um": 1e3 * r["sliding_slip_mean_mm"],
                    "stuck_over_sliding_pct": 100 * r["stuck_slip_max_mm"] / max(r["sliding_slip_max_mm"], 1e-30),
                    "newton_iterations": r["newton_iterations"], "case_wall_s": wall,
                    "compliance_um": elastic_tangential_compliance_um(cfg, mat)})
        slips[f"s{i}"] = np.linalg.norm(f["slip_mm"], axis=1)
    js.write_text(json.dumps(out))
    np.savez(nz, **slips)
    for r, i in zip(out, range(len(out))):
        r["_slip"] = slips[f"s{i}"]
    return out


def main(sizes=SIZES_MM):
    for v in variants(sizes):
        r = case(*v)
        print(v, [(x["kind"], round(x["err_c_pct"], 2), round(x["stuck_over_sliding_pct"], 3)) for x in r],
              flush=True)
    done = [v for v in variants(SIZES_MM) if (CASES / f"h{v[0]}_mu{v[1]}_kt{v[2]}_uz{v[3]}_nu{v[4]}.json").exists()]
    rows_by = {v: case(*v) for v in done}
    notes = []
    for (ktf, uz) in ((2.0, 10), (2.0, 0)):
        a, b = (MID, 0.3, ktf, uz, NU), (MID, 0.3, 1.0, uz, NU)
        if a in rows_by and b in rows_by:
            dmax = max(float(np.max(np.abs(x["_slip"] - y["_slip"]))) / float(np.max(y["_slip"]))
                       for x, y in zip(rows_by[a], rows_by[b]))
            notes.append(f"k_t doubled ({'Uzawa' if uz else 'plain return map'}, h {MID} mm, mu 0.3): largest "
                         f"nodal slip change {100 * dmax:.3f} % of the step's largest slip")
    rows = [{k: v for k, v in x.items() if k != "_slip"} for v in done for x in rows_by[v]]
    finest = max((v[0] for v in done), key=lambda h: -h)
    fine = [x for x in rows if x["size_contact_mm"] == finest and x["kind"] == "slide" and x["uzawa"]
            and x["kt_factor"] == 1.0 and x["nu"] == NU]
    plain = [x for x in rows if x["uzawa"] == 0 and x["kt_factor"] == 1.0]
    comments = [
        f"rigid sphere R 35 mm, P 665 N, E 680 MPa, nu {NU} (Dundurs beta {(1 - 2 * NU) / (2 * (1 - NU)):.3f}: "
        "the coupling Mindlin neglects; P applied frictionless so none is locked in), half model 30 x 15 x 20 mm, "
        "P1, vertex quadrature, friction_law return_map, Uzawa 10 updates / 1e-5 mm unless uzawa = 0",
        "travel-controlled: travel_um imposed (Mindlin's compliance for target_ratio), Q measured; "
        "c_mindlin = a_Hertz (1 - Q/(mu P))^(1/3) at the measured Q; err_c_fe_a uses the FE contact radius a_fe",
        "c_mm: radius of the circle with the stuck nodes' area (|t_T| < mu p (1 - 1e-6)); rms_q_*: RMS of "
        "(t_x - q_Cattaneo(r)) / (mu p0) over the nodes of each zone; slips are over the step, relative to the sphere",
        "travel_mindlin_um: Mindlin (slide) or Mindlin-Deresiewicz (back) at the measured Q on a half-space "
        "(the block's finite depth adds compliance)",
        "compliance_um: the plain return map's largest elastic stick motion mu p0 / k_t (k_t = factor k_n)",
        f"finest level {finest} mm: |err_c| max {max(abs(x['err_c_pct']) for x in fine):.2f} %, stuck/sliding "
        f"slip max {max(x['stuck_over_sliding_pct'] for x in fine):.3f} %"
        + (f"; plain return map (h {MID}): stuck/sliding max {max(x['stuck_over_sliding_pct'] for x in plain):.2f} %"
           if plain else ""),
        *notes, machine_note()]
    write_tables("mindlin_partial_slip", "Mindlin partial slip (return-map friction)", rows, comments)


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]] or SIZES_MM)
