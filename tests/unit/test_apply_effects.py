"""Applying ``[wear.effects.*]`` fragments to predictions (tkrwear_cli.loop.apply).

The requirement: an effect that changes the prediction is written back as a config fragment,
so that applying it to the base prediction reproduces diagnose's ``error_after``. The data are
synthetic (``synthesize``) with a logistic run-in truth; the error is recomputed from the
corrected predictions joined to the measured rows, with the same ``error_summary`` diagnose uses.
"""

import numpy as np
import pytest

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.loop.apply import apply_effects, parse_effects_fragment
from tkrwear_cli.loop.diagnose import run_diagnose
from tkrwear_cli.loop.predictions import join
from tkrwear_cli.loop.stats import error_summary
from tkrwear_cli.loop.synthesize import synthesize, synthetic_base

INTERVALS = [(0.5 * i, 0.5 * i + 0.5) for i in range(6)]
VOLUMES = {"articular": 8.0, "backside": 2.0}
LOGISTIC = {"form": "logistic_cycles", "factor_start": 0.6, "factor_end": 1.1, "n_half_mc": 0.8, "width_mc": 0.2}


@pytest.fixture(scope="module")
def logistic_case():
    base = synthetic_base(INTERVALS, VOLUMES)
    measured = synthesize(base, LOGISTIC, seed=0, measurement="alternate")
    res = run_diagnose(measured, base, n_boot=20)
    assert [s["name"] for s in res["selected_effects"]] == ["wear_in"]  # the premise: an effect was accepted
    return base, measured, res


def _error_of(measured, predictions):
    rows = join(measured, predictions)
    return rows, error_summary(rows, rows.predicted_mm3)


def _after(res):
    return np.array([r["predicted_after_mm3"] for r in res["rows"]])


def _full_precision(res) -> dict:
    """The calibration and the accepted effects as a ``wear.effects`` mapping, values unrounded."""
    return {s["name"]: {**{k: v["value"] for k, v in s["params"].items()}, **s["references"]}
            for s in res["model_effects"]}


def _toml_full_precision(res) -> str:
    lines = []
    for name, table in _full_precision(res).items():
        lines.append(f"[wear.effects.{name}]")
        lines += [f"{k} = {float(v)!r}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def test_config_toml_reproduces_error_after_to_its_printed_precision(logistic_case):
    base, measured, res = logistic_case
    assert res["error_after"]["rms_pct"] < 0.5 * res["error_before"]["rms_pct"]
    corrected = apply_effects(parse_effects_fragment(res["config_toml"]), base)
    rows, err = _error_of(measured, corrected)
    # to_toml prints 6 significant digits (relative rounding <= 5e-6 per value), so the
    # reproduction is only as good as that: a few 1e-4 percentage points
    assert err["rms_pct"] == pytest.approx(res["error_after"]["rms_pct"], abs=1e-3)
    assert err["mean_pct"] == pytest.approx(res["error_after"]["mean_pct"], abs=1e-3)
    np.testing.assert_allclose(rows.predicted_mm3, _after(res), rtol=2e-5)
    assert not np.allclose(corrected.predicted_mm3, base.predicted_mm3)  # the effect changes the prediction


def test_config_toml_reproduces_error_after_to_1e6(logistic_case):
    base, measured, res = logistic_case
    _, err = _error_of(measured, apply_effects(res["config_toml"], base))
    assert abs(err["rms_pct"] - res["error_after"]["rms_pct"]) <= 1e-6
    assert abs(err["mean_pct"] - res["error_after"]["mean_pct"]) <= 1e-6


@pytest.mark.parametrize("form", ["mapping", "toml"])
def test_full_precision_fragment_reproduces_error_after_exactly(logistic_case, form):
    base, measured, res = logistic_case
    frag = _full_precision(res) if form == "mapping" else _toml_full_precision(res)
    rows, err = _error_of(measured, apply_effects(parse_effects_fragment(frag), base))
    assert abs(err["rms_pct"] - res["error_after"]["rms_pct"]) <= 1e-6
    assert abs(err["mean_pct"] - res["error_after"]["mean_pct"]) <= 1e-6
    for s, e in res["error_after"]["per_surface"].items():
        assert abs(err["per_surface"][s]["rms_pct"] - e["rms_pct"]) <= 1e-6
    np.testing.assert_allclose(rows.predicted_mm3, _after(res), rtol=1e-12)


def test_parse_accepts_text_document_and_mapping_alike(logistic_case):
    _, _, res = logistic_case
    from_text = parse_effects_fragment(res["config_toml"])
    assert list(from_text) == ["calibration", "wear_in"]  # the level first, then the effects
    assert set(from_text["wear_in"]) == set(res["selected_effects"][0]["params"])  # metadata dropped
    import tomllib

    doc = tomllib.loads("[wear]\nlaw = \"archard\"\n" + res["config_toml"])  # a run config with other keys
    assert parse_effects_fragment(doc) == from_text
    assert parse_effects_fragment(doc["wear"]["effects"]) == from_text
    assert parse_effects_fragment(doc["wear"]) == from_text
    assert parse_effects_fragment(from_text) == from_text  # idempotent


@pytest.mark.parametrize("empty", ["", "# no effect was justified by the data\n", {}, {"wear": {"effects": {}}},
                                   "[wear]\nlaw = \"archard\"\n"])
def test_empty_fragment_leaves_predictions_unchanged(empty):
    base = synthetic_base(INTERVALS, VOLUMES)
    assert parse_effects_fragment(empty) == {}
    out = apply_effects(empty, base)
    assert out is not base
    assert np.array_equal(out.predicted_mm3, base.predicted_mm3)
    assert out.comments == base.comments
    for f in ("surface", "implant", "condition", "interval_start_mc", "interval_end_mc"):
        assert np.array_equal(getattr(out, f), getattr(base, f))


@pytest.mark.parametrize("text, match", [
    ("[wear.effects.run_inn]\na = 0.5\n", r"\[wear\.effects\.run_inn\]: unknown effect 'run_inn'"),
    ("[wear.effects.wear_in]\nn0 = 0.5\n", r"\[wear\.effects\.wear_in\]: unknown key 'n0'.*n0_mc"),
    ("[wear.effects.wear_in]\na = \"big\"\n", r"\[wear\.effects\.wear_in\]: key 'a' is 'big'; expected a finite"),
    ("[wear.effects.wear_in]\na = 1.5\n", r"\[wear\.effects\.wear_in\]: key 'a' is 1.5; expected 0 <= a <= 0.99"),
    ("[wear.effects.wear_in]\nkind = \"additive\"\n", r"\[wear\.effects\.wear_in\]: key 'kind' is 'additive'"),
    ("[wear.effects.fluid_uptake]\nmean_pred_lateral_mm3 = 1.0\n",
     r"\[wear\.effects\.fluid_uptake\]: unknown key 'mean_pred_lateral_mm3'.*mean_pred_articular_mm3"),
    ("[wear.effects.pressure_power]\nmean_pressure_mpa_ref = 0.0\n",
     r"\[wear\.effects\.pressure_power\]: reference 'mean_pressure_mpa_ref' is 0"),
    ("[wear.effects.wear_in\n", r"not valid TOML"),
])
def test_bad_fragment_raises_one_line_error(text, match):
    base = synthetic_base(INTERVALS, VOLUMES)
    for call in (lambda: parse_effects_fragment(text), lambda: apply_effects(text, base)):
        with pytest.raises(TkrwearError, match=match) as exc:
            call()
        assert "\n" not in str(exc.value)


def test_bad_name_in_a_parsed_mapping_raises():
    with pytest.raises(TkrwearError, match=r"\[wear\.effects\.creep\]: unknown effect 'creep'"):
        parse_effects_fragment({"creep": {"c_rel": 0.1}})


def test_effects_stack_in_the_order_given():
    base = synthetic_base(INTERVALS, VOLUMES)
    mult = {"cycle_drift": {"f0": 1.2, "beta_per_mc": 0.1}}
    add = {"fluid_uptake": {"u_rel": 0.5, "tau_mc": 0.5, "mean_pred_articular_mm3": 8.0,
                            "mean_pred_backside_mm3": 2.0}}
    ab = apply_effects({**mult, **add}, base).predicted_mm3
    ba = apply_effects({**add, **mult}, base).predicted_mm3
    step = apply_effects(add, apply_effects(mult, base)).predicted_mm3
    np.testing.assert_array_equal(ab, step)
    assert not np.allclose(ab, ba)  # additive and multiplicative terms do not commute
    assert apply_effects({**mult, **add}, base).comments[-1].startswith("corrected by effects cycle_drift, fluid_uptake")


def test_measurement_kind_decides_which_bias_applies():
    base = synthetic_base(INTERVALS, VOLUMES)
    truth = {"form": "fluid_uptake_sqrt", "amplitude_mm3": {"articular": 4.0, "backside": 1.0}}
    measured = synthesize(base, truth, seed=1, measurement="alternate")
    res = run_diagnose(measured, base, n_boot=20)
    assert [s["name"] for s in res["selected_effects"]] == ["fluid_uptake"]
    frag = _full_precision(res)
    after = _after(res)
    for kind in ("gravimetric", "dimensional"):
        rows = join(measured, apply_effects(frag, base, measurement=kind))
        m = rows.measurement == kind
        np.testing.assert_allclose(rows.predicted_mm3[m], after[m], rtol=1e-12)
    dim = apply_effects(frag, base, measurement="dimensional").predicted_mm3
    no_uptake = {**frag, "fluid_uptake": {**frag["fluid_uptake"], "u_rel": 0.0}}
    np.testing.assert_array_equal(dim, apply_effects(no_uptake, base).predicted_mm3)  # uptake only biases weighing
    per_row = np.where(np.arange(base.n_rows) % 2 == 0, "gravimetric", "dimensional")
    mixed = apply_effects(frag, base, measurement=per_row).predicted_mm3
    grav = apply_effects(frag, base).predicted_mm3
    assert not np.allclose(grav, dim)
    np.testing.assert_array_equal(mixed, np.where(per_row == "gravimetric", grav, dim))
    with pytest.raises(TkrwearError, match="measurement 'weighed'"):
        apply_effects(frag, base, measurement="weighed")


def test_missing_covariate_or_reference_is_named():
    base = synthetic_base(INTERVALS, VOLUMES)  # no covariates written
    with pytest.raises(TkrwearError, match=r"pressure_power\].*covariate mean_pressure_mpa not given"):
        apply_effects({"pressure_power": {"b": -0.5, "mean_pressure_mpa_ref": 10.0}}, base)
    with pytest.raises(TkrwearError, match=r"pressure_power\]: reference 'mean_pressure_mpa_ref' missing"):
        apply_effects({"pressure_power": {"b": -0.5}}, base)
    with pytest.raises(TkrwearError, match=r"fluid_uptake\].*surface=backside.*mean_pred_backside_mm3 missing"):
        apply_effects({"fluid_uptake": {"u_rel": 0.5, "mean_pred_articular_mm3": 8.0}}, base)
    # a term that makes a volume <= 0 is refused (Predictions need volumes > 0)
    with pytest.raises(TkrwearError, match=r"fluid_uptake\].*expected > 0"):
        apply_effects({"fluid_uptake": {"u_rel": 5.0, "tau_mc": 0.05, "mean_pred_articular_mm3": 8.0,
                                        "mean_pred_backside_mm3": 2.0}}, base)
