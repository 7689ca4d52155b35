"""Measured-data reader/writer and the predictions interface."""

from pathlib import Path

import numpy as np
import pytest

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.io.measured import read_measured, write_measured
from tkrwear_cli.loop.predictions import join, read_predictions, steady_predictions, surface_coupling, write_predictions

AMK = Path(__file__).resolve().parents[2] / "data" / "knee_simulator_amk_interval_wear.csv"
HEADER = "surface,implant,interval_start_mc,interval_end_mc,volume_mm3\n"


def test_reads_the_shipped_amk_file():
    m = read_measured(AMK)
    assert m.n_rows == 72
    assert set(m.surface) == {"articular", "backside"}
    assert set(m.condition) == {"default"} and set(m.measurement) == {"gravimetric"}
    assert any("Brandt" in c for c in m.comments)
    art = m.surface == "articular"
    # Table 6 average row: 5.764 at 0-0.5 Mc and 8.700 overall
    first = art & (m.interval_start_mc == 0.0)
    assert np.mean(m.volume_mm3[first]) == pytest.approx(5.764, abs=5e-4)
    assert np.mean(m.volume_mm3[art]) == pytest.approx(8.700, abs=5e-4)
    np.testing.assert_allclose(m.length_mc, 0.5)


def test_amk_backside_is_a_quarter_of_articular_by_construction():
    coupled, ratio = surface_coupling(read_measured(AMK))
    assert coupled and ratio == pytest.approx(0.25, abs=1e-3)


def test_write_read_round_trip(tmp_path):
    m = read_measured(AMK)
    write_measured(m, tmp_path / "m.csv")
    m2 = read_measured(tmp_path / "m.csv")
    np.testing.assert_array_equal(m2.surface, m.surface)
    np.testing.assert_allclose(m2.volume_mm3, m.volume_mm3)
    assert m2.comments == m.comments


def _write(tmp_path, text):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "body, fragment",
    [
        ("femoral,1,0,0.5,4\n", "field 'surface' is 'femoral'"),
        ("articular,1,0,0.5,abc\n", "field 'volume_mm3' is 'abc'; expected a number"),
        ("articular,1,0,0.5,nan\n", "expected a finite number"),
        ("articular,1,0,0.5,-1\n", "expected a volume >= 0"),
        ("articular,1,0.5,0.5,1\n", "expected > interval_start_mc"),
        ("articular,1,-0.5,0.5,1\n", "expected >= 0 Mc"),
        ("articular,1,0,0.5,1\narticular,1,0.4,1.0,1\n", "overlaps line 3"),
        ("articular,1,0,0.5\n", "4 fields; expected 5"),
    ],
)
def test_bad_rows_raise_one_line_errors_naming_file_and_line(tmp_path, body, fragment):
    p = _write(tmp_path, "# a source line\n" + HEADER + body)
    with pytest.raises(TkrwearError) as e:
        read_measured(p)
    msg = str(e.value)
    assert fragment in msg and str(p) in msg and "\n" not in msg


def test_missing_column_and_bad_measurement(tmp_path):
    p = _write(tmp_path, "surface,implant,interval_start_mc,volume_mm3\narticular,1,0,4\n")
    with pytest.raises(TkrwearError, match="missing column.*interval_end_mc"):
        read_measured(p)
    p = _write(tmp_path, HEADER.strip() + ",measurement\narticular,1,0,0.5,4,laser\n")
    with pytest.raises(TkrwearError, match="field 'measurement' is 'laser'"):
        read_measured(p)


def test_same_interval_in_two_conditions_is_not_an_overlap(tmp_path):
    p = _write(tmp_path, HEADER.strip() + ",condition\narticular,1,0,0.5,4,a\narticular,1,0,0.5,5,b\n")
    m = read_measured(p)
    assert list(m.condition) == ["a", "b"]


def test_predictions_broadcast_and_join(tmp_path):
    m = read_measured(AMK)
    pred = steady_predictions(m)
    write_predictions(pred, tmp_path / "intervals.csv")
    p2 = read_predictions(tmp_path / "intervals.csv")
    assert set(p2.implant) == {"all"}
    rows = join(m, p2)
    assert rows.n_rows == 72
    np.testing.assert_allclose(rows.predicted_mm3[rows.surface == "articular"], 8.700, atol=5e-4)
    np.testing.assert_allclose(rows.weight, 0.5)  # coupled surfaces: each number counted once


def test_implant_specific_prediction_wins_over_broadcast(tmp_path):
    p = tmp_path / "intervals.csv"
    p.write_text("surface,implant,interval_start_mc,interval_end_mc,predicted_mm3,mean_cross_shear\n"
                 "articular,all,0,0.5,5.0,0.05\narticular,2,0,0.5,7.0,0.06\n")
    m = tmp_path / "m.csv"
    m.write_text(HEADER + "articular,1,0,0.5,4\narticular,2,0,0.5,6\n")
    rows = join(read_measured(m), read_predictions(p))
    assert list(rows.predicted_mm3) == [5.0, 7.0]
    assert list(rows.mean_cross_shear) == [0.05, 0.06]


def test_missing_prediction_and_bad_covariate(tmp_path):
    p = tmp_path / "intervals.csv"
    p.write_text("surface,implant,interval_start_mc,interval_end_mc,predicted_mm3\narticular,all,0,0.5,5.0\n")
    m = tmp_path / "m.csv"
    m.write_text(HEADER + "articular,1,0.5,1.0,4\n")
    with pytest.raises(TkrwearError, match="no prediction for measured row 1"):
        join(read_measured(m), read_predictions(p))
    p.write_text("surface,implant,interval_start_mc,interval_end_mc,predicted_mm3,mean_cross_shear\n"
                 "articular,all,0,0.5,5.0,1.5\n")
    with pytest.raises(TkrwearError, match="line 2: field 'mean_cross_shear' is 1.5; expected a ratio in 0..1"):
        read_predictions(p)
