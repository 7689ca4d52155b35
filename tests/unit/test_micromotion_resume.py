"""The resume of ``benchmarks/knee_micromotion.py``: rows already in the law's CSV are read back, not rerun,
and the tables are written after every case (a run killed after a case keeps it).

``run_case`` (the knee gait, minutes per row) is replaced here by a recorder that returns a row of the
committed exact-stick table with the requested case key, so only the bookkeeping is under test.
"""

import csv
import sys

import pytest

from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import _common  # noqa: E402
import knee_micromotion as km  # noqa: E402


@pytest.fixture
def bench(tmp_path, monkeypatch):
    """``knee_micromotion`` writing into ``tmp_path``, with a recording ``run_case``: returns its state (the
    cases it was called with, the number of calls after which it raises, as a killed run would)."""
    template = km.read_rows("exact_stick")[0]  # read from the committed benchmarks/out before OUT moves
    monkeypatch.setattr(km, "OUT", tmp_path)
    monkeypatch.setattr(_common, "OUT", tmp_path)
    state = {"calls": [], "kill_after": len(km.CASES)}

    def run_case(material, finish, pin_c, rail_c, femur_ml="free", *, size_mm, law="regularised"):
        calls = state["calls"]
        calls.append(pin_c)
        if len(calls) > state["kill_after"]:
            raise KeyboardInterrupt  # a run killed during this case
        return {**template, "friction_law": law, "size_contact_mm": size_mm, "material": material, "tray": finish,
                "pin_clearance_mm": pin_c, "rail_clearance_mm": rail_c, "femur_ml": femur_ml,
                "newton_iterations": 100 + len(calls), "series_medial_um": [1.0, 2.0],
                "series_lateral_um": [0.5, 1.5], "percent": [0.0, 50.0]}

    monkeypatch.setattr(km, "run_case", run_case)
    return state


def _model_rows(path):
    with open(path) as f:
        return [r for r in csv.DictReader(ln for ln in f if not ln.startswith("#")) if r["source"] == "tkrwear"]


def test_resume_reads_back_the_rows_it_has_and_keeps_the_rows_of_a_killed_run(bench, tmp_path):
    law = "regularised"  # no law_change table (it compares against the committed regularised CSV)
    path = tmp_path / "knee_micromotion.csv"
    bench["kill_after"] = 2
    with pytest.raises(KeyboardInterrupt):
        km.main(2.5, law, km.select_cases("3,0-1"))
    assert bench["calls"] == [0.3, 0.0, 0.1]  # cases 3 and 0 finished, killed during case 1
    rows = _model_rows(path)
    # each row's newton_iterations is 100 + the number of the run_case call that made it
    assert [(r["pin_clearance_mm"], r["newton_iterations"]) for r in rows] == [("0.0", "102"), ("0.3", "101")]
    assert (tmp_path / "knee_micromotion.md").is_file() and (tmp_path / "knee_micromotion.png").is_file()
    assert not list(tmp_path.glob(".*tmp*"))  # the atomic writes left no temporary file

    bench["kill_after"] = len(km.CASES) + 10
    km.main(2.5, law, km.select_cases("0-3"))
    assert bench["calls"][3:] == [0.1, 0.2]  # 0 and 3 read back, not rerun
    rows = _model_rows(path)
    assert [float(r["pin_clearance_mm"]) for r in rows] == [0.0, 0.1, 0.2, 0.3]  # in the order of CASES
    assert [r["newton_iterations"] for r in rows] == ["102", "104", "105", "101"]  # the read-back rows kept
    assert all(r["percent"] == [0.0, 50.0] for r in km.read_rows(law))  # the series went through the sidecar

    km.main(2.5, law, [3], rerun=True)
    assert bench["calls"][5:] == [0.3]
    assert [r["newton_iterations"] for r in _model_rows(path)] == ["102", "104", "105", "106"]  # row 3 replaced
    with pytest.raises(SystemExit, match="size_contact_mm"):  # one mesh size per table
        km.main(1.5, law, [0])


def test_select_cases():
    assert km.select_cases("7,9-11") == [7, 9, 10, 11]
    assert km.select_cases(None) == list(range(len(km.CASES)))
    with pytest.raises(SystemExit, match="not in"):
        km.select_cases(f"0,{len(km.CASES)}")
