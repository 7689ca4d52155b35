"""Hertz: rigid sphere R 35 mm on a thick linear-elastic block at 225 and 665 N (coarse P2 mesh)."""

import math

import dolfinx_solver  # noqa: F401
import pytest

from conftest import ROOT, quiet
from tkrwear_cli.stages.mesh import run_mesh
from tkrwear_cli.stages.simulate import run_simulate


def hertz(load_n, radius_mm=35.0, e_mpa=680.0, nu=0.46):
    """p0 = 3F/(2 pi a^2), a = (3 F R / (4 E*))^(1/3), E* = E/(1-nu^2) for a rigid indenter."""
    e_star = e_mpa / (1 - nu**2)
    a = (3 * load_n * radius_mm / (4 * e_star)) ** (1 / 3)
    return 3 * load_n / (2 * math.pi * a * a), a


@pytest.fixture(scope="module")
def hertz_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("hertz")
    run_mesh(ROOT / "configs/benchmarks/hertz_block.toml", run, progress=quiet)
    return run_simulate(run, progress=quiet)


def test_hertz_formula_reference_values():
    p0, a = hertz(665.0)
    assert p0 == pytest.approx(42.75, abs=0.01)
    assert a == pytest.approx(2.725, abs=0.001)


@pytest.mark.parametrize("i", [0, 1])
def test_hertz_pressure_and_radius_within_5_percent(hertz_run, i):
    step = hertz_run["steps"][i]
    p0, a = hertz(step["load_n"])
    assert step["max_pressure_mpa"] == pytest.approx(p0, rel=0.05)
    assert step["contact_radius_mm"] == pytest.approx(a, rel=0.05)


@pytest.mark.parametrize("i", [0, 1])
def test_equilibrium_reaction_equals_load(hertz_run, i):
    step = hertz_run["steps"][i]
    assert step["reaction_force_n"] == pytest.approx(step["load_n"], rel=0.005)
    # independent: the fixed base carries the same load (residual at the base's dofs)
    assert step["support_reaction_n"] == pytest.approx(step["load_n"], rel=0.005)


def test_summary_has_required_keys(hertz_run):
    need = {"load_n", "reaction_force_n", "max_pressure_mpa", "mean_pressure_mpa", "contact_area_mm2",
            "contact_radius_mm", "newton_iterations", "wall_s"}
    assert all(need <= set(s) for s in hertz_run["steps"])
    assert hertz_run["material"] == "linear_elastic" and hertz_run["contact_model"]
