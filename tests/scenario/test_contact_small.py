"""Friction, unloading, J2 and cut-back on a small block (coarse, a few seconds each)."""

import json

import dolfinx_solver  # noqa: F401
import numpy as np
import pytest

from conftest import quiet, small_block_toml
from tkrwear_cli.errors import ConvergenceError
from tkrwear_cli.stages.mesh import run_mesh
from tkrwear_cli.stages.simulate import run_simulate


def _run(tmp_path, overrides=None, **kw):
    cfg = small_block_toml(tmp_path, **kw)
    run = tmp_path / "run"
    run_mesh(cfg, run, progress=quiet)
    return run, run_simulate(run, overrides or [], progress=quiet)


def test_full_slip_friction_tangential_force_is_mu_times_normal(tmp_path):
    mu = 0.3
    run, s = _run(tmp_path, symmetry="half", slide=0.4, slide_steps=2, mu=mu)
    slides = [st for st in s["steps"] if st["kind"] == "slide"]
    assert len(slides) == 2
    for st in slides:
        assert st["tangential_force_n"] == pytest.approx(mu * st["reaction_force_n"], rel=0.01)
    f = np.load(run / "simulate/fields_contact.npz")
    p, t = f["pressure_mpa"][-1], f["shear_traction_mpa"][-1]
    on = p > 0.05 * p.max()
    # every node in contact slides: |t_T| = mu p nodewise
    assert np.allclose(np.linalg.norm(t[on], axis=1), mu * p[on], rtol=1e-3)


def test_unloading_to_zero_load_gives_zero_pressure(tmp_path):
    run, s = _run(tmp_path, unload="true")
    last = s["steps"][-1]
    assert last["kind"] == "unload" and last["load_n"] == 0.0
    assert last["max_pressure_mpa"] == 0.0
    assert last["contact_area_mm2"] == 0.0
    assert abs(last["support_reaction_n"]) < 1e-6
    # the field files of a benchmark part (docs/fields.md): time series in step numbers 1..F, single grid
    import meshio

    f = np.load(run / "simulate/fields_contact.npz")
    with meshio.xdmf.TimeSeriesReader(run / "simulate/fields_contact.xdmf") as r:
        r.read_points_cells()
        steps = [r.read_data(k) for k in range(r.num_steps)]
    assert [t for t, _, _ in steps] == [float(k + 1) for k in range(len(s["steps"]))]
    for k, (_, pd, _) in enumerate(steps):
        assert np.array_equal(pd["pressure_mpa"], f["pressure_mpa"][k])
    m = meshio.read(run / "simulate/fields_contact_cycle.xdmf")
    assert np.array_equal(m.point_data["max_pressure_mpa"], f["pressure_mpa"].max(axis=0))
    assert np.array_equal(m.point_data["nodal_area_mm2"], f["nodal_area_mm2"])
    with meshio.xdmf.TimeSeriesReader(run / "simulate/displacement.xdmf") as r:  # DOLFINx's own
        assert r.num_steps == len(s["steps"])


def test_j2_yields_and_keeps_equilibrium(tmp_path):
    _, s = _run(tmp_path, material="j2", loads="[665.0]")
    st = s["steps"][-1]
    assert s["material"] == "j2"
    assert st["max_plastic_strain"] > 1e-3  # Hertz p0 ~ 40 MPa exceeds the 12.1 MPa yield
    assert st["reaction_force_n"] == pytest.approx(665.0, rel=0.005)
    assert st["support_reaction_n"] == pytest.approx(665.0, rel=0.005)
    # plasticity flattens the pressure below the elastic Hertz p0 at the same load
    assert st["max_pressure_mpa"] < 40.0


def test_non_converging_step_is_cut_back_then_stops_naming_the_step(tmp_path):
    cfg = small_block_toml(tmp_path)
    run = tmp_path / "run"
    run_mesh(cfg, run, progress=quiet)
    with pytest.raises(ConvergenceError, match=r"step 0 .*did not converge after 1 cut-backs"):
        run_simulate(run, ["solver.max_newton_iterations=1", "solver.max_cutbacks=1"], progress=quiet)
    summary = json.loads((run / "simulate/summary.json").read_text())
    assert summary["status"] == "failed" and summary["steps"] == []
    assert not (run / "simulate/manifest.json").exists()


def test_viscoelastic_creeps_under_held_load(tmp_path):
    cfg = small_block_toml(tmp_path, material="viscoelastic", loads="[225.0, 225.0]")
    cfg.write_text(cfg.read_text().replace("ramp_steps = 1", "ramp_steps = 1\nstep_time_s = 10.0"))
    run = tmp_path / "run"
    run_mesh(cfg, run, progress=quiet)
    s = run_simulate(run, progress=quiet)
    first, held = s["steps"]
    for st in (first, held):
        assert st["reaction_force_n"] == pytest.approx(225.0, rel=0.005)
    # the relaxation modulus falls with time (seed eq. 7): the contact spreads at constant load
    assert held["contact_area_mm2"] > 1.03 * first["contact_area_mm2"]
    assert held["max_pressure_mpa"] < first["max_pressure_mpa"]
    assert held["indentation_mm"] > first["indentation_mm"]
