"""Tests of the gait inputs (tkrwear_cli/loading/)."""

from pathlib import Path

import numpy as np
import pytest

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.loading.gait import (
    CONTROL_POINTS_1,
    CONTROL_POINTS_3,
    DISPLACEMENT_CHANNELS,
    RESTRAINTS,
    WAVEFORMS,
    SoftTissueRestraint,
    iso14243_1,
    iso14243_3,
    plot_waveform,
    public_points_iso14243_3,
    read_waveform_csv,
    resample,
    restraint_force,
    write_waveform_csv,
)

HEADER = "percent_cycle,flexion_deg,axial_force_n,ap_displacement_mm,ie_rotation_deg"


def _cycle_rows(n=20, last=None):
    p = np.arange(n) * 100.0 / n
    rows = []
    for x in p:
        s = np.sin(2 * np.pi * x / 100.0)
        rows.append([x, 30 + 28 * s, 1400 + 1200 * s, -2.6 + 2.6 * s, -1.9 + 3.8 * s])
    return rows


def _write(tmp_path, rows, header=HEADER, name="waveform.csv", comments=("# test cycle",)):
    path = tmp_path / name
    lines = [*comments, header] + [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def iso3():
    return iso14243_3(100)


def test_public_points_reproduced_exactly(iso3):
    public = public_points_iso14243_3()
    assert np.array_equal(public["percent_cycle"], np.arange(15.0))
    for c in DISPLACEMENT_CHANNELS:
        assert np.max(np.abs(iso3.channels[c][:15] - public[c])) <= 1e-12
        assert np.max(np.abs(iso3.at(public["percent_cycle"])[c] - public[c])) <= 1e-12
    fine = iso14243_3(400)
    for c in DISPLACEMENT_CHANNELS:
        assert np.max(np.abs(fine.channels[c][0:57:4] - public[c])) <= 1e-12


def test_iso14243_1_shares_public_flexion_and_force():
    w1 = iso14243_1(100)
    public = public_points_iso14243_3()
    for c in ("flexion_deg", "axial_force_n"):
        assert np.max(np.abs(w1.channels[c][:15] - public[c])) <= 1e-12
    assert w1.control == "force"
    assert w1.approximate_from_percent == 0.0
    assert w1.approximate_channels["ap_force_n"] == 0.0
    assert w1.approximate_channels["flexion_deg"] == 14.0


@pytest.mark.parametrize("factory", [iso14243_3, iso14243_1])
def test_periodic_closure_value_and_slope(factory):
    w = factory(100)
    h = 1e-7
    left = w.at(100.0 - h)
    right = w.at(0.0)
    d_left = w.derivative_at(100.0 - h)
    d_right = w.derivative_at(0.0)
    for c in w.channels:
        span = np.ptp(w.channels[c])
        assert abs(left[c] - right[c]) <= 1e-5 * span
        assert abs(d_left[c] - d_right[c]) <= 1e-4 * max(1.0, abs(d_right[c]), span / 100.0)
        # a jump in slope anywhere in the cycle would show as a large one-sided difference
        p = np.linspace(0.0, 100.0, 2001)
        d_minus = np.asarray(w.derivative_at(p - 1e-9)[c])
        d_plus = np.asarray(w.derivative_at(p + 1e-9)[c])
        assert np.max(np.abs(d_minus - d_plus)) <= 1e-4 * max(1.0, span)


def test_extrema_within_published_ranges():
    for n in (100, 1000):
        w = iso14243_3(n)
        p = w.percent_cycle
        flex = w.channels["flexion_deg"]
        assert abs(flex.max() - 58.0) <= 0.5
        assert 65.0 <= p[np.argmax(flex)] <= 75.0
        assert flex.min() >= -1e-12
        force = w.channels["axial_force_n"]
        assert force.min() >= 167.6 - 1e-9
        assert abs(force.max() - 2600.0) <= 1e-9
        assert abs(w.channels["ap_displacement_mm"].min() + 5.2) <= 0.05
        assert w.channels["ap_displacement_mm"].max() <= 1e-12
        assert abs(w.channels["ie_rotation_deg"].max() - 1.9) <= 0.05
        assert abs(w.channels["ie_rotation_deg"].min() + 5.7) <= 0.05
    dense = iso14243_3(100).at(np.linspace(0, 100, 20001))
    assert dense["axial_force_n"].max() <= 2600.0 + 1e-9
    assert dense["axial_force_n"].min() >= 167.6 - 1e-9


def test_two_stance_force_peaks(iso3):
    f = iso3.channels["axial_force_n"]
    p = iso3.percent_cycle
    is_peak = (f > np.roll(f, 1)) & (f >= np.roll(f, -1))
    major = p[is_peak & (f >= 0.8 * f.max())]
    assert major.size == 2
    assert np.all(major < 60.0)  # both in stance
    assert major[1] - major[0] >= 20.0


def test_approximate_label_and_control_points(iso3):
    assert iso3.approximate_from_percent == 14.0
    assert iso3.is_approximate
    assert "approximate" in iso3.describe()
    assert all(cp.percent > 14.0 for cp in CONTROL_POINTS_3)
    assert all(cp.basis for cp in CONTROL_POINTS_3 + CONTROL_POINTS_1)
    assert iso3.channels["flexion_deg"][70] == 58.0


def test_resampling_round_trip(iso3):
    up = resample(iso3, 400)
    back = resample(up, 100)
    for c in iso3.channels:
        assert np.array_equal(up.channels[c][::4], iso3.channels[c])
        assert np.max(np.abs(back.channels[c] - iso3.channels[c])) <= 1e-12
    assert np.allclose(up.percent_cycle[:3], [0.0, 0.25, 0.5])
    odd = iso3.frames(37)
    assert odd.n_frames == 37 and odd.percent_cycle[-1] == pytest.approx(100.0 * 36 / 37)
    for c in iso3.channels:
        span = np.ptp(iso3.channels[c])
        assert np.max(np.abs(odd.channels[c] - np.asarray(iso3.at(odd.percent_cycle)[c]))) <= 1e-12 * span
    assert odd.approximate_from_percent == 14.0
    with pytest.raises(TkrwearError, match="n_frames"):
        resample(iso3, 2)


def test_csv_write_read_round_trip(tmp_path, iso3):
    path = write_waveform_csv(iso3, tmp_path / "iso3.csv")
    text = path.read_text()
    assert "APPROXIMATE" in text and "beyond 14 %" in text
    back = read_waveform_csv(path)
    assert back.kind == "csv" and back.control == "displacement"
    for c in iso3.channels:
        assert np.array_equal(back.channels[c], iso3.channels[c])
    w1 = iso14243_1(50)
    back1 = read_waveform_csv(write_waveform_csv(w1, tmp_path / "iso1.csv"), kind="force")
    assert np.array_equal(back1.channels["ie_torque_nmm"], w1.channels["ie_torque_nmm"])


def test_csv_accepts_closing_100_row_and_comments(tmp_path):
    rows = _cycle_rows(20)
    rows.append([100.0, *rows[0][1:]])
    w = read_waveform_csv(_write(tmp_path, rows, comments=("# one", "  # two")))
    assert w.n_frames == 20 and w.percent_cycle[-1] == 95.0
    assert w.approximate_from_percent is None
    assert abs(w.at(5.0)["flexion_deg"] - rows[1][1]) <= 1e-12


def _error(tmp_path, rows, header=HEADER, kind="displacement"):
    with pytest.raises(TkrwearError) as info:
        read_waveform_csv(_write(tmp_path, rows, header=header), kind=kind)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("waveform.csv: ")
    assert "expected" in msg
    return msg


def test_csv_missing_column(tmp_path):
    rows = [r[:4] for r in _cycle_rows()]
    msg = _error(tmp_path, rows, header="percent_cycle,flexion_deg,axial_force_n,ap_displacement_mm")
    assert "missing column 'ie_rotation_deg'" in msg
    msg = _error(tmp_path, _cycle_rows(), kind="force")
    assert "missing column 'ap_force_n'" in msg


def test_csv_nan(tmp_path):
    rows = _cycle_rows()
    rows[6][2] = float("nan")
    msg = _error(tmp_path, rows)
    assert "column 'axial_force_n' has NaN at row 7" in msg
    rows[6][2] = float("inf")
    assert "column 'axial_force_n' has an infinite value at row 7" in _error(tmp_path, rows)
    rows[6][2] = "abc"
    assert "column 'axial_force_n' has non-numeric value 'abc'" in _error(tmp_path, rows)


def test_csv_non_increasing_percent(tmp_path):
    rows = _cycle_rows()
    rows[4][0] = rows[3][0]
    msg = _error(tmp_path, rows)
    assert "column 'percent_cycle' is not strictly increasing at row 5" in msg


def test_csv_coverage_gap(tmp_path):
    rows = _cycle_rows(20)[:18]  # ends at 85 %
    msg = _error(tmp_path, rows)
    assert "column 'percent_cycle' ends at 85" in msg and "coverage gap" in msg
    rows = [r for r in _cycle_rows(20) if not 40.0 < r[0] < 60.0]
    msg = _error(tmp_path, rows)
    assert "column 'percent_cycle' has a coverage gap from 40 to 60" in msg
    rows = _cycle_rows(20)[1:]
    assert "column 'percent_cycle' starts at 5" in _error(tmp_path, rows)


def test_csv_non_periodic(tmp_path):
    rows = _cycle_rows(20)
    for r in rows:
        r[1] = r[0] * 0.58  # flexion ramps 0 -> 55 deg and never returns
    msg = _error(tmp_path, rows)
    assert "column 'flexion_deg' jumps by" in msg and "periodic" in msg
    rows = _cycle_rows(20)
    rows.append([100.0, rows[0][1] + 5.0, *rows[0][2:]])
    msg = _error(tmp_path, rows)
    assert "column 'flexion_deg' is" in msg and "100 % row to repeat the 0 % row" in msg


def test_restraint_force():
    r = SoftTissueRestraint(ap_stiffness_n_per_mm=20.0, ie_stiffness_nmm_per_deg=300.0)
    f, t = restraint_force(2.0, -3.0, r)
    assert f == -40.0 and t == 900.0
    fa, ta = restraint_force(np.array([-1.0, 0.0, 1.0]), np.array([1.0, 0.0, -1.0]), r)
    assert np.array_equal(fa, [20.0, 0.0, -20.0]) and np.array_equal(ta, [-300.0, 0.0, 300.0])
    gap = SoftTissueRestraint(20.0, 300.0, ap_free_mm=2.5, ie_free_deg=6.0)
    assert restraint_force(2.0, 5.0, gap) == (0.0, 0.0)
    assert restraint_force(3.5, -8.0, gap) == (-20.0, 600.0)
    assert set(RESTRAINTS) == {"iso14243_1_2009", "iso14243_1_2009_gaps", "iso14243_1_2002"}
    assert all("assumption" in x.source for x in RESTRAINTS.values())
    with pytest.raises(TkrwearError, match="ap_stiffness_n_per_mm"):
        SoftTissueRestraint(-1.0, 300.0)


def test_registry_and_plot(tmp_path):
    assert set(WAVEFORMS) == {"iso14243_3", "iso14243_1"}
    for name, factory in WAVEFORMS.items():
        w = factory(50)
        assert w.kind == name and w.n_frames == 50
        png = plot_waveform(w, tmp_path / f"{name}.png", public_points=public_points_iso14243_3())
        data = Path(png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20000
    with pytest.raises(TkrwearError, match="n_frames"):
        iso14243_3(3)
