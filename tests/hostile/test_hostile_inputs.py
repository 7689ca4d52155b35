"""The hostile-input table (cases.py), in-process: each case exits 2 with one `error:` line naming what
was wrong, no traceback, and leaves no `*.tmp` or half-written stage folder (a refused mesh writes no
mesh folder)."""

import time

import pytest

from hostile.cases import CASES, Ctx
from hostile.harness import assert_refused, run_inprocess


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_hostile_input_is_one_line_and_leaves_nothing(case, runs, tmp_path):
    name, build, fragments = case
    ctx = Ctx(tmp_path, runs)
    args = build(ctx)
    t0 = time.perf_counter()
    res = run_inprocess(*args)
    wall = time.perf_counter() - t0
    assert_refused(res, fragments, roots=[tmp_path, *runs.values()])
    if args[0] == "mesh":  # refused before or while meshing: no mesh result
        assert not (ctx.new_run / "mesh" / "manifest.json").exists()
    for run in runs.values():  # the shared runs keep their results
        for stage in ("mesh", "simulate", "predict"):
            if (run / stage).is_dir():
                assert (run / stage / "manifest.json").is_file() or (run / stage / "summary.json").is_file()
    if name.startswith("cfg_size_guard"):
        assert wall < 1.0, f"the size guard took {wall:.2f} s"
