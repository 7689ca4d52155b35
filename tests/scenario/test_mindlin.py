"""Mindlin partial slip on a coarse half block (h 0.6 mm, P1, nu 0.3): exact stick with the return map.

The benchmark (benchmarks/mindlin_partial_slip.py) has the mesh convergence; this checks, at the
coarse level, that stuck nodes do not slip (< 1 % of the sliding nodes' slip), that the stick
radius is Mindlin's within a tolerance set by the mesh, and that the regularised law fails the
same stick check (so the check can fail).
"""

import dolfinx_solver  # noqa: F401
import dolfinx.io.gmsh as dgmsh
import numpy as np
import pytest
from mpi4py import MPI

from conftest import quiet
from tkrwear_cli.config.load import load_config
from tkrwear_cli.fem.partial_slip import run_partial_slip
from tkrwear_cli.geometry.gmsh_session import gmsh_session
from tkrwear_cli.materials.registry import make_material
from tkrwear_cli.stages.mesh import run_mesh
from tkrwear_cli.stages.runconfig import MESH_FILE

H_MM = 0.6
CFG = """
[geometry]
kind = "block"
width_mm = 30.0
thickness_mm = 20.0
symmetry = "half"
[loading]
loads_n = [665.0]
[material]
name = "linear_elastic"
nu = 0.3
[contact]
friction_coefficient = 0.3
friction_law = "{law}"
{uzawa}
[mesh]
size_contact_mm = {h}
size_far_mm = 5.0
refine_radius_mm = 3.5
degree = 1
"""


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    d = tmp_path_factory.mktemp("mindlin")
    (d / "cfg.toml").write_text(CFG.format(law="return_map", uzawa="uzawa_iterations = 10", h=H_MM))
    run_mesh(d / "cfg.toml", d / "run", progress=quiet)
    return d


def _run(d, law, uzawa, ratios, back=()):
    p = d / f"{law}{uzawa}.toml"
    p.write_text(CFG.format(law=law, uzawa=f"uzawa_iterations = {uzawa}" if uzawa else "", h=H_MM))
    cfg = load_config(p)
    with gmsh_session("read") as gmsh:
        gmsh.open(str(d / "run/mesh" / MESH_FILE))
        md = dgmsh.model_to_mesh(gmsh.model, MPI.COMM_WORLD, 0, gdim=3)
    return run_partial_slip(md.mesh, md.facet_tags, cfg, make_material("linear_elastic", nu=cfg.material.nu), ratios, back,
                            load_steps=1)


def test_return_map_sticks_and_matches_mindlin_at_the_coarse_level(block):
    rows = _run(block, "return_map", 10, [0.5], [-0.5])
    load, back = rows
    assert load["q_over_mu_p"] == pytest.approx(0.5, abs=0.1)  # travel from Mindlin's compliance
    for r in rows:
        assert r["n_stuck"] > 5 and r["n_sliding"] > 5
        assert r["stuck_slip_max_mm"] < 0.01 * r["sliding_slip_max_mm"]
    # stick radius: the stuck nodes' area resolves c to about half an element on its rim,
    # 0.5 h / c = 13 % at h 0.6 mm, c 2.3 mm
    assert load["c_mm"] == pytest.approx(load["c_mindlin_mm"], rel=0.5 * H_MM / load["c_mindlin_mm"])
    # slip-zone traction follows Cattaneo's q = mu p within the coarse mesh's pressure error
    assert load["rms_slip"] < 0.25
    # reversal: Q changes sign and the travel follows Mindlin-Deresiewicz's branch, within the
    # block's extra compliance (finite depth; the loading branch shows the same excess)
    assert back["q_n"] < 0
    excess_load = load["travel_mm"] / load["travel_mindlin_mm"]
    excess_back = abs(back["travel_mm"] / back["travel_mindlin_mm"])
    assert excess_back == pytest.approx(excess_load, rel=0.15)


def test_regularised_law_lets_stuck_nodes_creep(block):
    """The same check on the regularised law fails: no node reaches mu p, inner nodes creep."""
    (r,) = _run(block, "regularised", 0, [0.5])
    f = r["fields"]
    p = f["pressure_mpa"]
    t = np.linalg.norm(f["shear_traction_mpa"], axis=1)
    s = np.linalg.norm(f["slip_mm"], axis=1)
    on = p > 0
    inner = on & (np.hypot(f["points_mm"][:, 0], f["points_mm"][:, 1]) < 0.5 * r["c_mindlin_mm"])
    assert np.all(t[on] < 0.3 * p[on])
    assert s[inner].max() > 0.03 * s[on].max()
