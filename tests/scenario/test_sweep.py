"""Design studies (issue 17): case expansion, LHS, response surface, progress (pure); ``sweep`` on a shared
LocalCluster against the stage functions run by hand, resume, a failing case, compare's differences, and
the refusal of a setting the fast path ignores. Fast path only (rigid_j2rb, 8 frames, coarse mesh)."""

import csv
import json
import math

import numpy as np
import pytest

from conftest import ROOT, quiet, tkrwear_cli_run

BASE = ROOT / "configs/designs/amk_dovetail.toml"
COMMON = ['mesh.level="low"', "mesh.size_contact_mm=2.4", 'material.name="rigid_j2rb"', "gait.n_frames=8",
          "wear.update_mc=0.5", "wear.total_mc=1.0"]


def study_toml(path, name, grid: str, extra="", base=BASE, common=COMMON):
    sets = ", ".join(json.dumps(s) for s in common)
    path.write_text(f'kind = "study"\nname = "{name}"\nbase = "{base}"\nstages = ["mesh", "simulate", "predict"]\n'
                    f"set = [{sets}]\n{extra}\n[grid]\n{grid}\n")
    return path


# ---- pure parts ---------------------------------------------------------------------------------------------

def test_cases_are_designs_times_grid_with_names_from_their_settings(tmp_path):
    from tkrwear_cli.config.study import load_study
    from tkrwear_cli.study.cases import expand_cases

    p = study_toml(tmp_path / "s.toml", "g", '"lock.interference_mm" = [0.0, 0.254]\ngait.ie_rotation_scale = [1, 2]',
                   extra='[[design]]\nname = "dove"\n[[design]]\nname = "pfc"\nbase = "%s"\nset = ["wear.creep=false"]\n'
                   % (ROOT / "configs/designs/pfc_lock.toml"))
    study, root = load_study(p)
    cases = expand_cases(study, root, extra_set=["wear.total_mc=2.0"])
    assert len(cases) == 2 * 2 * 2
    assert cases[0].name == "dove__interference_mm=0__ie_rotation_scale=1"
    assert cases[-1].name == "pfc__interference_mm=0.254__ie_rotation_scale=2"
    assert cases[-1].base.name == "pfc_lock.toml"
    assert list(cases[-1].overrides) == COMMON + ["wear.creep=false", "lock.interference_mm=0.254",
                                                  "gait.ie_rotation_scale=2", "wear.total_mc=2.0"]
    from tkrwear_cli.errors import TkrwearError

    with pytest.raises(TkrwearError, match="varies that key"):
        expand_cases(study, root, extra_set=["lock.interference_mm=0.1"])


def test_latin_hypercube_has_one_sample_per_stratum_and_is_seeded():
    from tkrwear_cli.study.cases import lhs_points

    n = 9
    pts = lhs_points({"a.x": (1.0, 2.0), "b.y": (-5.0, 5.0)}, n, seed=3)
    for key, (lo, hi) in (("a.x", (1.0, 2.0)), ("b.y", (-5.0, 5.0))):
        strata = sorted(int(math.floor((p[key] - lo) / (hi - lo) * n)) for p in pts)
        assert strata == list(range(n))
    assert pts == lhs_points({"a.x": (1.0, 2.0), "b.y": (-5.0, 5.0)}, n, seed=3)
    assert pts != lhs_points({"a.x": (1.0, 2.0), "b.y": (-5.0, 5.0)}, n, seed=4)


def test_quadratic_surface_finds_the_analytic_minimum():
    from tkrwear_cli.study.surface import fit_quadratic, optimum

    rng = np.random.default_rng(0)
    x = rng.uniform([0.0, -1.0], [2.0, 1.0], size=(12, 2))

    def f(x):
        return 4.0 + (x[:, 0] - 0.7) ** 2 + 2.0 * (x[:, 1] + 0.2) ** 2 + 0.5 * (x[:, 0] - 0.7) * (x[:, 1] + 0.2)

    o = optimum(fit_quadratic(x, f(x), ["a", "b"]), n_boot=20)
    assert o["settings"]["a"] == pytest.approx(0.7, abs=1e-5) and o["settings"]["b"] == pytest.approx(-0.2, abs=1e-5)
    assert o["predicted"] == pytest.approx(4.0, abs=1e-9) and o["on_boundary"] == []
    # with noise the SE and the SD of the minimiser are positive; a minimum beyond the range is on its edge
    y = (x[:, 0] - 3.0) ** 2 + x[:, 1] ** 2 + rng.normal(0, 0.05, len(x))
    o = optimum(fit_quadratic(x, y, ["a", "b"]), n_boot=20)
    assert o["on_boundary"] == ["a"] and o["settings"]["a"] == pytest.approx(x[:, 0].max())  # the sampled edge
    assert o["predicted_se"] > 0 and o["settings_sd"]["b"] > 0


def test_progress_line_eta_is_the_mean_rate_so_far():
    from tkrwear_cli.study.executor import progress_line

    assert progress_line(10, 3, 2, 1, 80.0) == "3/10 done, 2 running, 1 failed, elapsed 1:20, ETA 2:00"
    assert progress_line(4, 0, 2, 0, 5.0).endswith("ETA ?")


# ---- the sweep on one shared LocalCluster -------------------------------------------------------------------

@pytest.fixture(scope="module")
def client():
    from tkrwear_cli.study.executor import dask_client

    with dask_client(workers=2, progress=quiet) as c:
        yield c


def test_workers_are_serial_mpi_worlds_that_solve_with_mumps(client):
    from tkrwear_cli.study.executor import check_workers

    reports = check_workers(client)
    assert len(reports) == 2 and len({r["pid"] for r in reports.values()}) == 2
    for r in reports.values():
        assert r["mpi_size"] == 1 and r["mumps_solution"] == pytest.approx([1 / 11, 7 / 11], abs=1e-14)


@pytest.fixture(scope="module")
def two(tmp_path_factory, client):
    tmp = tmp_path_factory.mktemp("sweep")
    study = study_toml(tmp / "two.toml", "two", '"insert.sagittal_conformity_ratio" = [1.3, 1.6]')
    from tkrwear_cli.stages.sweep import run_sweep

    lines = []
    s = run_sweep(study, tmp / "out", client=client, progress=lines.append)
    return tmp, study, s, lines


def _intervals(run):
    return [r["predicted_mm3"] for r in json.loads((run / "predict/summary.json").read_text())["intervals"]]


def test_sweep_gives_the_numbers_of_the_stages_run_by_hand(two):
    from tkrwear_cli.stages.mesh import run_mesh
    from tkrwear_cli.stages.predict import run_predict
    from tkrwear_cli.stages.simulate import run_simulate

    tmp, _, s, lines = two
    assert [c["status"] for c in s["cases"]] == ["complete", "complete"]
    assert [c["name"] for c in s["cases"]] == ["sagittal_conformity_ratio=1.3", "sagittal_conformity_ratio=1.6"]
    assert any(l.startswith("2/2 done, 0 running, 0 failed") for l in lines)
    vols = []
    for ratio, case in zip((1.3, 1.6), s["cases"]):
        run = tmp / f"hand_{ratio}"
        run_mesh(BASE, run, COMMON + [f"insert.sagittal_conformity_ratio={ratio}"], progress=quiet)
        run_simulate(run, [], progress=quiet)
        run_predict(run, None, [], progress=quiet)
        swept = tmp / "out" / case["name"]
        assert _intervals(swept) == _intervals(run)  # bit for bit: same code, same inputs, another process
        a, b = (np.load(r / "simulate/fields_articular.npz") for r in (swept, run))
        assert np.array_equal(a["pressure_mpa"], b["pressure_mpa"])
        vols.append(sum(_intervals(run)))
    assert vols[0] != vols[1]  # the conformity reaches the result


def test_compare_differences_recomputed_from_the_case_summaries(two):
    tmp, _, s, _ = two
    rows = list(csv.DictReader(open(tmp / "out/compare/compare.csv")))
    totals = [sum(_intervals(tmp / "out" / c["name"])) for c in s["cases"]]
    depth = [json.loads((tmp / "out" / c["name"] / "predict/summary.json").read_text())
             ["cumulative_max_wear_depth_mm"]["articular"] for c in s["cases"]]
    for r, t, d in zip(rows, totals, depth):
        assert float(r["articular_total_mm3"]) == pytest.approx(t, rel=1e-12)
        assert float(r["articular_diff_pct"]) == pytest.approx(100 * (t - totals[0]) / totals[0], rel=1e-9, abs=1e-12)
        assert float(r["articular_rate_mm3_per_mc"]) == pytest.approx(t / 1.0, rel=1e-12)
        assert float(r["articular_max_depth_mm"]) == pytest.approx(d, rel=1e-12)
        assert r["insert.sagittal_conformity_ratio"] in ("1.3", "1.6") and "backside_total_mm3" not in r
    # the same table from the command, with the second case as the reference
    res = tkrwear_cli_run("compare", tmp / "out", "--out", tmp / "cmp", "--reference", s["cases"][1]["name"])
    rows2 = list(csv.DictReader(open(tmp / "cmp/compare.csv")))
    assert float(rows2[0]["articular_diff_pct"]) == pytest.approx(100 * (totals[0] - totals[1]) / totals[1], rel=1e-9)
    assert (tmp / "cmp/wear_by_surface.png").is_file() and "compare: 2 cases" in res.stdout
    assert (tmp / "cmp/wear_depth_articular_maps.png").is_file()  # both cases on one colour scale
    # plain run directories: the varied settings are the config keys that differ between them
    from tkrwear_cli.stages.compare import run_compare

    dirs = [tmp / "out" / c["name"] for c in s["cases"]]
    plain = run_compare(dirs, tmp / "cmp_plain", progress=quiet)
    assert [c["settings"] for c in plain["cases"]] == [{"insert.sagittal_conformity_ratio": 1.3},
                                                       {"insert.sagittal_conformity_ratio": 1.6}]
    assert [r["articular_total_mm3"] for r in plain["rows"]] == pytest.approx(totals, rel=1e-12)


def test_an_interrupted_study_resumes_only_the_missing_case(two, client):
    from tkrwear_cli.stages.sweep import run_sweep

    tmp, study, s, _ = two
    a, b = (tmp / "out" / c["name"] for c in s["cases"])
    before = {p: p.read_bytes() for p in (a / "mesh/manifest.json", a / "predict/manifest.json",
                                          b / "mesh/manifest.json", b / "simulate/manifest.json")}
    (b / "predict/manifest.json").unlink()  # as if the study was stopped inside b's predict
    s2 = run_sweep(study, tmp / "out", client=client, progress=quiet)
    assert [(c["status"], c["ran"]) for c in s2["cases"]] == [("skipped", []), ("complete", ["predict"])]
    assert all(p.read_bytes() == v for p, v in before.items())
    assert (b / "predict/manifest.json").is_file()


def test_a_failing_case_is_reported_and_the_other_completes(tmp_path, client):
    from tkrwear_cli.stages.sweep import run_sweep

    # wear.update_mc = 0.3 passes validation but predict refuses it (it must divide the 0.5 Mc interval)
    study = study_toml(tmp_path / "f.toml", "f", "wear.update_mc = [0.5, 0.3]", common=COMMON[:-2] + ["wear.total_mc=0.5"])
    lines = []
    s = run_sweep(study, tmp_path / "out", client=client, progress=lines.append)
    ok, bad = s["cases"]
    assert ok["status"] == "complete" and (tmp_path / "out" / ok["name"] / "predict/manifest.json").is_file()
    assert bad["status"] == "failed" and bad["error"].startswith("predict: wear.update_mc = 0.3 must divide")
    assert any(l.startswith(f"failed: {bad['name']}: predict:") for l in lines)
    assert "Traceback" in (tmp_path / "out" / bad["name"] / "sweep.log").read_text()
    rows = list(csv.DictReader(open(tmp_path / "out/compare/compare.csv")))
    assert [r["case"] for r in rows] == [ok["name"]]


def test_a_study_varying_the_lock_on_the_fast_path_is_refused(tmp_path):
    study = study_toml(tmp_path / "lock.toml", "lock", '"lock.interference_mm" = [0.0, 0.254]')
    res = tkrwear_cli_run("sweep", study, "--out", tmp_path / "out", ok=False)
    err = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(err) == 1, res.stderr
    assert "varies lock.interference_mm" in err[0] and "rigid-body fast path (material.name = 'rigid_j2rb')" in err[0]
    assert not (tmp_path / "out").exists()


def test_refine_points_lie_near_the_optimum_inside_the_study_range(tmp_path):
    from tkrwear_cli.config.study import load_study
    from tkrwear_cli.study.refine import refine_points

    study, _ = load_study(study_toml(tmp_path / "r.toml", "r", '"insert.sagittal_conformity_ratio" = [1.3, 1.6, 2.0]'))
    k = "insert.sagittal_conformity_ratio"
    surf = {"optimum": {"settings": {k: 1.95}, "settings_sd": {k: 0.01}}}
    pts = refine_points(study, surf, 4)
    # box: 1.95 +- max(2 x 0.01, 10 % of 0.7) = 1.88 .. 2.02, clipped to the grid's 2.0
    assert len(pts) == 4 and all(1.88 - 1e-9 <= p[k] <= 2.0 for p in pts)
    from tkrwear_cli.errors import TkrwearError

    with pytest.raises(TkrwearError, match="nothing to refine around"):
        refine_points(study, {"skipped": "too few cases"}, 2)
