"""The package is layered one way: a folder imports only folders below it (lazy imports included)."""

import re
from pathlib import Path

from conftest import ROOT

PKG = ROOT / "tkrwear_cli"
#: lowest first; a folder may import its own layer's modules and anything below
LAYERS = [{"errors"}, {"io", "loading", "materials"}, {"config"}, {"geometry"}, {"wear"}, {"contact"}, {"fem"},
          {"loop"}, {"study"}, {"stages"}, {"cli"}]
LEVEL = {name: k for k, layer in enumerate(LAYERS) for name in layer}
MAX_LINES = 550


def _imports(path: Path) -> set[str]:
    return set(re.findall(r"^\s*(?:from|import) tkrwear_cli\.(\w+)", path.read_text(), re.M))


def test_every_folder_imports_only_folders_below_it():
    bad = []
    for p in sorted(PKG.rglob("*.py")):
        parts = p.relative_to(PKG).parts
        if len(parts) == 1:
            continue
        here = parts[0]
        assert here in LEVEL, f"{p}: folder {here!r} has no layer in LAYERS"
        bad += [f"{p.relative_to(ROOT)} ({here}) imports {dep}" for dep in _imports(p)
                if dep != here and LEVEL.get(dep, -1) >= LEVEL[here]]
    assert not bad, "\n".join(bad)


def test_no_module_is_above_the_size_limit():
    big = {str(p.relative_to(ROOT)): n for p in PKG.rglob("*.py") if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not big, big
