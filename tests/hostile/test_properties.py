"""Property-based tests (hypothesis) of the readers a user feeds: any value for any known config key,
any cell in a measured-data or waveform CSV gives either a valid result or a one-line TkrwearError,
never another exception. Bounded examples (a few seconds each)."""

import json
import math
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT
from tkrwear_cli.errors import TkrwearError

SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _keys(kind):
    from tkrwear_cli.config.describe import keys
    from tkrwear_cli.config.knee import KneeRunConfig
    from tkrwear_cli.config.schema import RunConfig

    return [r["key"] for r in keys(KneeRunConfig if kind == "knee" else RunConfig)]


KNEE_KEYS, BENCH_KEYS = _keys("knee"), _keys("benchmark")
BASES = {"knee": ROOT / "configs/designs/amk_dovetail.toml", "benchmark": ROOT / "configs/benchmarks/hertz_block.toml"}

scalars = st.one_of(
    st.booleans(), st.integers(min_value=-10**12, max_value=10**12),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1e-300, 1e300, 0.5, 2.5, 1e-3]),
    st.text(max_size=12), st.sampled_from(["low", "j2", "rigid_j2rb", "dovetail", "archard", "quarter", "cup"]),
)
values = st.one_of(scalars, st.lists(scalars, max_size=3), st.dictionaries(st.text(max_size=5), scalars, max_size=2))


def _toml(v) -> str:
    """A TOML literal of ``v`` (as a user would type it after --set key=)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (a lone surrogate: read back as text)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f'"{k}" = {_toml(x)}' for k, x in v.items()) + "}"


def _one_line(e: TkrwearError):
    msg = str(e)
    assert msg and "\n" not in msg, msg


@SETTINGS
@given(kind=st.sampled_from(["knee", "benchmark"]), data=st.data())
def test_any_value_for_a_known_key_is_a_config_or_one_line(kind, data):
    from tkrwear_cli.config.load import load_config
    from tkrwear_cli.geometry.size_estimate import check_mesh_size

    key = data.draw(st.sampled_from(KNEE_KEYS if kind == "knee" else BENCH_KEYS))
    value = data.draw(values)
    item = f"{key}={_toml(value)}"
    try:
        cfg = load_config(BASES[kind], [item])
    except TkrwearError as e:
        _one_line(e)
        return
    try:  # a valid config also gets a finite estimate (or the size guard's one line)
        assert math.isfinite(check_mesh_size(cfg, "cfg.toml"))
    except TkrwearError as e:
        _one_line(e)


@SETTINGS
@given(text=st.text(max_size=300))
def test_any_toml_text_is_a_config_or_one_line(text):
    from tkrwear_cli.config.load import load_config

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "cfg.toml"
        p.write_text(text, encoding="utf-8", errors="surrogatepass") if "\ud800" not in text else p.write_bytes(b"\xff")
        try:
            load_config(p)
        except TkrwearError as e:
            _one_line(e)


cells = st.one_of(st.sampled_from(["articular", "backside", "tibial", "", "1", "0", "-1", "nan", "inf", "0.5", "1e308",
                                   "x", "1,2", '"', "gravimetric", "dimensional"]),
                  st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6))
M_HEADER = ["surface", "implant", "interval_start_mc", "interval_end_mc", "volume_mm3", "condition", "measurement"]
M_ROW = ["articular", "1", "0.0", "0.5", "4.5", "default", "gravimetric"]


@SETTINGS
@given(n_rows=st.integers(1, 6), edits=st.lists(st.tuples(st.integers(0, 6), st.integers(0, 6), cells), max_size=5),
       drop_header=st.lists(st.integers(0, 6), max_size=2))
def test_any_measured_csv_is_data_or_one_line(n_rows, edits, drop_header):
    from tkrwear_cli.io.measured import read_measured

    header = [h for i, h in enumerate(M_HEADER) if i not in drop_header]
    rows = [[c for i, c in enumerate(M_ROW) if i not in drop_header] for _ in range(n_rows)]
    for k, r in enumerate(rows):
        if "interval_start_mc" in header:
            r[header.index("interval_start_mc")] = str(0.5 * k)
        if "interval_end_mc" in header:
            r[header.index("interval_end_mc")] = str(0.5 * k + 0.5)
    for r, c, v in edits:
        if r < len(rows) and c < len(rows[r]):
            rows[r][c] = v
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.csv"
        p.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n", encoding="utf-8",
                     errors="replace")
        try:
            m = read_measured(p)
            assert (m.volume_mm3 >= 0).all() and (m.interval_end_mc > m.interval_start_mc).all()
        except TkrwearError as e:
            _one_line(e)


@SETTINGS
@given(edits=st.lists(st.tuples(st.integers(0, 60), st.integers(0, 4), cells), max_size=4),
       drop=st.integers(0, 50), kind=st.sampled_from(["displacement", "force"]))
def test_any_waveform_csv_is_a_waveform_or_one_line(edits, drop, kind):
    from tkrwear_cli.loading.gait import iso14243_3, read_waveform_csv, write_waveform_csv

    with tempfile.TemporaryDirectory() as d:
        p = write_waveform_csv(iso14243_3(50), Path(d) / "g.csv")
        lines = p.read_text().splitlines()
        head = [i for i, ln in enumerate(lines) if not ln.startswith("#")][0]
        rows = [ln.split(",") for ln in lines[head + 1:]]
        for r, c, v in edits:
            if r < len(rows):
                rows[r][c] = v
        rows = rows[:len(rows) - drop] if drop < len(rows) else rows
        p.write_text("\n".join(lines[:head + 1] + [",".join(r) for r in rows]) + "\n", encoding="utf-8", errors="replace")
        try:
            w = read_waveform_csv(p, kind=kind)
            assert (w.channels["axial_force_n"] >= 0).all()
        except TkrwearError as e:
            _one_line(e)
