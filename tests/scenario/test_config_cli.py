"""Settings a user can discover: `tkrwear config keys|show`, `--params`, `--version`."""

import pytest

from conftest import ROOT, tkrwear_cli_run

from tkrwear_cli.config.describe import keys
from tkrwear_cli.config.knee import KneeRunConfig
from tkrwear_cli.config.load import params_overrides
from tkrwear_cli.config.schema import RunConfig

tk = tkrwear_cli_run
DESIGN = ROOT / "configs/designs/amk_dovetail.toml"


def _leaves(model, prefix=""):
    """Every leaf key of a schema, walked independently of config.describe."""
    from pydantic import BaseModel
    import typing

    out = set()
    for name, f in model.model_fields.items():
        subs = [a for a in (typing.get_args(f.annotation) or (f.annotation,))
                if isinstance(a, type) and issubclass(a, BaseModel)]
        if subs:
            for s in subs:
                out |= _leaves(s, f"{prefix}{name}.")
        else:
            out.add(prefix + name)
    return out


@pytest.mark.parametrize("model, kind", [(KneeRunConfig, "knee"), (RunConfig, "benchmark")])
def test_config_keys_lists_every_schema_key(model, kind):
    assert {r["key"] for r in keys(model)} == _leaves(model)
    res = tk("config", "keys", "--kind", kind)
    listed = {line.split()[0] for line in res.stdout.splitlines() if line.strip()}
    assert listed == _leaves(model)
    assert "wear.total_mc    (float, default 5.0, > 0, <= 50, unit Mc)" in res.stdout or kind == "benchmark"


def test_config_show_prints_the_effective_value_of_every_key():
    res = tk("config", "show", DESIGN, "--set", "wear.total_mc=3.0", "--set", 'material.name="rigid_j2rb"')
    lines = {line.split(" = ")[0].split(" [")[0]: line for line in res.stdout.splitlines() if " = " in line}
    assert set(lines) >= _leaves(KneeRunConfig) - {"cad.insert_step", "cad.femur_mesh", "cad.tray_mesh"}
    assert lines["wear.total_mc"].startswith("wear.total_mc = 3.0 ")
    assert lines["material.name"].startswith('material.name = "rigid_j2rb"')


def test_params_fragment_equals_the_set_list(tmp_path):
    frag = tmp_path / "params.toml"
    frag.write_text("# calibrate\n[wear.params.energy_mo]\nr_w_mm = 2.5e-06\nm_mc_n_per_mm = 50.0\n"
                    "[wear.effects.calibration]\nfactor_articular = 1.0\nfactor_backside = 3.5\n")
    items = params_overrides([frag])
    assert items == ["wear.params.energy_mo.r_w_mm=2.5e-06", "wear.params.energy_mo.m_mc_n_per_mm=50.0",
                     "wear.effects.calibration.factor_articular=1.0", "wear.effects.calibration.factor_backside=3.5"]
    a = tk("config", "show", DESIGN, "--params", frag).stdout
    b = tk("config", "show", DESIGN, *[x for i in items for x in ("--set", i)]).stdout
    assert a == b and "r_w_mm" in a
    bad = tmp_path / "bad.toml"
    bad.write_text("[material]\nname = \"j2\"\n")
    res = tk("config", "show", DESIGN, "--params", bad, ok=False)
    assert res.returncode == 2 and "only [wear.params" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_version_and_help_list_every_command():
    assert tk("--version").stdout.startswith("tkrwear ")
    text = tk("--help").stdout
    for cmd in ("mesh", "simulate", "identify-k", "predict", "diagnose", "synth", "calibrate", "config"):
        assert cmd in text


def test_design_files_show_every_key_with_its_default():
    """configs/designs/*.toml list every schema key: as a value, or commented with its default."""
    import tomllib

    from tkrwear_cli.config.describe import with_commented_defaults

    for f in sorted((ROOT / "configs/designs").glob("*.toml")):
        text = f.read_text()
        given = tomllib.loads(text)
        assert with_commented_defaults(text, KneeRunConfig) == text, f"{f.name}: run scripts/design_defaults.py"
        for r in keys(KneeRunConfig):
            leaf = r["key"].rpartition(".")[2]
            assert f"{leaf} =" in text, (f.name, r["key"])
        KneeRunConfig.model_validate(given)


@pytest.mark.parametrize("old,new,value", [("contact.penalty_factor", "contact.penalty_stiffness_factor", 40.0),
                                           ("gait.micromotion_tolerance", "gait.preconditioning_micromotion_rtol", 0.1),
                                           ("contact.articular_friction", "contact.friction_coefficient", 0.07)])
def test_renamed_keys_read_their_old_names_and_refuse_both(old, new, value):
    from tkrwear_cli.config.load import load_config
    from tkrwear_cli.errors import TkrwearError

    cfg = load_config(DESIGN, [f"{old}={value}"])
    sec, key = new.split(".")
    assert getattr(getattr(cfg, sec), key) == value
    with pytest.raises(TkrwearError, match=f"give '{key}' only"):
        load_config(DESIGN, [f"{old}={value}", f"{new}={value}"])
