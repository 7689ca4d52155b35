"""The tetrahedron estimate before gmsh runs (geometry/size_estimate.py): its quadrature against exact
volumes, against gmsh's own count on a small mesh, and the guard's refusal and --allow-large."""

import pytest

from conftest import ROOT, small_block_toml
from tkrwear_cli.config.load import load_config
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.geometry import size_estimate as se


def test_uniform_size_field_integrates_to_the_part_volume(tmp_path):
    """h constant: N / k = V / (v_reg h^3) exactly; the radial quadrature gets V within 1 %."""
    h = 2.0
    cfg = load_config(small_block_toml(tmp_path), ["mesh.size_contact_mm=2.0", "mesh.size_far_mm=2.0"])
    n = se.estimate_benchmark_tets(cfg.geometry, cfg.mesh) / se.K_BENCHMARK
    assert n * se.V_REGULAR * h ** 3 == pytest.approx(12.0 * 12.0 * 12.0, rel=0.01)  # quarter of 24 x 24 x 12
    cfg = load_config(small_block_toml(tmp_path), ["geometry.kind='disk'", "geometry.symmetry='full'",
                                                   "mesh.size_contact_mm=2.0", "mesh.size_far_mm=2.0"])
    n = se.estimate_benchmark_tets(cfg.geometry, cfg.mesh) / se.K_BENCHMARK
    assert n * se.V_REGULAR * h ** 3 == pytest.approx(3.14159265 * 12.0 ** 2 * 12.0, rel=0.01)


def test_estimate_is_within_a_factor_1_5_of_gmsh(tmp_path):
    from tkrwear_cli.geometry.benchmarks import build_benchmark_part

    cfg = load_config(small_block_toml(tmp_path))
    actual = build_benchmark_part(cfg.geometry, cfg.mesh, tmp_path / "b.msh")["tetrahedra"]
    est = se.estimate_benchmark_tets(cfg.geometry, cfg.mesh)
    assert 1 / 1.5 < est / actual < 1.5, (est, actual)


def test_the_guard_refuses_above_the_limit_unless_allowed():
    cfg = load_config(ROOT / "configs/benchmarks/hertz_block.toml", ["mesh.size_contact_mm=1e-3"])
    with pytest.raises(TkrwearError, match=r"hertz\.toml|mesh\.max_tetrahedra = 1000000") as e:
        se.check_mesh_size(cfg, "hertz.toml")
    assert "estimated" in str(e.value) and "GB" in str(e.value) and "\n" not in str(e.value)
    assert se.check_mesh_size(cfg, "hertz.toml", allow_large=True) > 1e9
    # every shipped config passes with room to spare
    for c in ("configs/benchmarks/hertz_block.toml", "configs/benchmarks/ball_in_cup.toml",
              "configs/benchmarks/ball_on_flat.toml", "configs/designs/amk_dovetail.toml", "configs/designs/pfc_lock.toml"):
        for sets in ([], ['mesh.level="high"'] if "designs" in c else []):
            assert se.check_mesh_size(load_config(ROOT / c, sets), c) < 2e5
