"""Bad input: one clear line on stderr, exit status 2, no traceback, nothing half-written."""

import subprocess

import pytest

from conftest import TKRWEAR, env_for_subprocess, small_block_toml


def tkrwear(*args, cwd=None):
    return subprocess.run([TKRWEAR, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          env=env_for_subprocess(), timeout=300)


def _assert_clean_error(res, *fragments):
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: ")
    assert "Traceback" not in res.stderr
    for frag in fragments:
        assert frag in lines[0], lines[0]


CASES = {
    "unknown_key": ('[contact]\nfriction_coefficient = 0.0', '[contact]\nfriction_coefficient = 0.0\nfrictoin = 1',
                    ["cfg.toml", "contact.frictoin", "unknown key"]),
    "negative_load": ("loads_n = [225.0]", "loads_n = [-5.0]", ["cfg.toml", "loading.loads_n", "> 0"]),
    "zero_load": ("loads_n = [225.0]", "loads_n = [0.0]", ["cfg.toml", "loading.loads_n"]),
    "mesh_too_large": ("size_contact_mm = 0.8", "size_contact_mm = 50.0",
                       ["cfg.toml", "mesh.size_contact_mm", "larger than the part"]),
    "nan": ("radius_mm = 35.0", "radius_mm = nan", ["cfg.toml", "indenter.radius_mm", "finite"]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_config_is_one_line_and_writes_nothing(tmp_path, case):
    old, new, fragments = CASES[case]
    cfg = small_block_toml(tmp_path)
    text = cfg.read_text()
    assert old in text
    cfg.write_text(text.replace(old, new))
    run = tmp_path / "run"
    res = tkrwear("mesh", cfg, "--run", run)
    _assert_clean_error(res, *fragments)
    assert not (run / "mesh").exists()


def test_missing_config_file(tmp_path):
    res = tkrwear("mesh", tmp_path / "nope.toml", "--run", tmp_path / "run")
    _assert_clean_error(res, "nope.toml", "not found")


def test_simulate_without_mesh_stage(tmp_path):
    res = tkrwear("simulate", "--run", tmp_path / "run")
    _assert_clean_error(res, "manifest.json", "tkrwear mesh")


def test_tampered_mesh_is_refused(tmp_path):
    cfg = small_block_toml(tmp_path)
    run = tmp_path / "run"
    assert tkrwear("mesh", cfg, "--run", run).returncode == 0
    with open(run / "mesh/part.msh", "a") as f:
        f.write("\n")
    res = tkrwear("simulate", "--run", run)
    _assert_clean_error(res, "part.msh", "hash does not match")
    assert not (run / "simulate").exists()


def test_mesh_override_at_simulate_is_refused(tmp_path):
    cfg = small_block_toml(tmp_path)
    run = tmp_path / "run"
    assert tkrwear("mesh", cfg, "--run", run).returncode == 0
    res = tkrwear("simulate", "--run", run, "--set", "mesh.size_contact_mm=0.3")
    _assert_clean_error(res, "mesh.size_contact_mm", "rerun `tkrwear mesh`")


def test_help_explains_every_command():
    res = tkrwear("--help")
    assert res.returncode == 0
    for cmd in ("mesh", "simulate"):
        assert cmd in res.stdout
        sub = tkrwear(cmd, "--help")
        assert sub.returncode == 0 and "--run" in sub.stdout and "--set" in sub.stdout
