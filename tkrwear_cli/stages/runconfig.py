"""The effective run configuration the stages work with, and the run directory's file names.

``effective_config`` is the mesh stage's snapshot with ``--set`` overrides (the mesh-defining
sections refused); ``upstream_config`` is an upstream stage's snapshot (simulate's for the wear
stages) with overrides that may not contradict what that stage solved with; ``with_overrides``
applies a test condition's items to a config.
"""

from __future__ import annotations

import json
from pathlib import Path

from tkrwear_cli.config.load import apply_overrides, config_to_dict, validate
from tkrwear_cli.config.schema import MESH_SECTIONS
from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.stages.common import check_external_files

MESH_FILE = "part.msh"
CONFIG_FILE = "config.json"


def effective_config(run_dir: Path, overrides: list[str]):
    """The mesh stage's configuration snapshot with simulate-time overrides applied."""
    check_external_files(run_dir)
    snap = json.loads((run_dir / "mesh" / CONFIG_FILE).read_text())
    from tkrwear_cli.config.knee import KNEE_MESH_SECTIONS

    from tkrwear_cli.config.load import config_kind

    guarded = MESH_SECTIONS if config_kind(snap) == "benchmark" else KNEE_MESH_SECTIONS
    for item in overrides or []:
        section = item.split("=", 1)[0].split(".")[0].strip()
        if section in guarded:
            raise TkrwearError(f"--set {item!r}: section '{section}' defines the mesh; "
                               f"change it in the config and rerun `tkrwear mesh`")
    return validate(apply_overrides(snap, overrides), f"{run_dir / 'mesh' / CONFIG_FILE} (with --set)")


#: sections the simulate stage solved with: the wear stages inherit them from simulate's manifest
SOLVED_SECTIONS = ("material", "gait", "contact", "solver")


def upstream_config(run_dir: Path, overrides: list[str], stage: str = "simulate"):
    """The effective config of an upstream ``stage`` (its manifest's snapshot) with ``overrides``.

    The wear stages (identify-k, predict, calibrate) run with the material, gait, contact and
    solver settings simulate solved with, including simulate's own ``--set``. A ``--set`` that
    gives one of those keys a different value is refused with one line naming the key, the value
    simulate used and the manifest; other sections (``wear``, ``conditions``) are free.
    """
    from tkrwear_cli.config.load import parse_override

    check_external_files(run_dir)
    path = Path(run_dir) / stage / "manifest.json"
    snap = dict(json.loads(path.read_text()).get("config", {}))
    snap.pop("overrides", None)
    for item in overrides or []:
        keys, value = parse_override(item)
        if keys[0] not in SOLVED_SECTIONS:
            continue
        node = snap
        for k in keys[:-1]:
            node = node.get(k, {}) if isinstance(node, dict) else {}
        old = node.get(keys[-1], "<unset>") if isinstance(node, dict) else "<unset>"
        if old != value:
            raise TkrwearError(f"--set {item!r}: {stage} solved with {'.'.join(keys)} = {old!r} ({path}); rerun "
                               f"`tkrwear {stage}` with that setting, or drop the --set")
    return validate(apply_overrides(snap, [o for o in overrides or [] if parse_override(o)[0][0] not in
                                           SOLVED_SECTIONS]), f"{path} config (with --set)")


def with_overrides(cfg, items: list[str], source: str):
    """``cfg`` with config overrides applied (a test condition's ``section.key=value`` list)."""
    return validate(apply_overrides(config_to_dict(cfg), items), source)
