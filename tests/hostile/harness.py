"""Run ``tkrwear`` in-process and judge a refusal: exit status 2, one ``error:`` line, no traceback, no debris.

In-process (``tkrwear_cli.cli.app.main`` with a patched ``sys.argv``): the hostile cases would cost
2-3 s of interpreter start each as subprocesses; ``test_entry_point.py`` checks that the console
script behaves the same on a few of them.
"""

from __future__ import annotations

import contextlib
import io
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path


@dataclass
class Result:
    code: int | None
    stdout: str
    stderr: str
    traceback: str = ""

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]


def run_inprocess(*args) -> Result:
    """``tkrwear ARGS`` through the CLI's ``main`` in this process; an escaped exception is recorded."""
    from tkrwear_cli.cli.app import main

    out, err = io.StringIO(), io.StringIO()
    argv, code, tb = sys.argv, None, ""
    sys.argv = ["tkrwear", *map(str, args)]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
                code = 0
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException:  # noqa: BLE001 (what the user would see as a traceback)
        tb = traceback.format_exc()
    finally:
        sys.argv = argv
    return Result(code, out.getvalue(), err.getvalue(), tb)


def debris(*roots) -> list[str]:
    """Half-written leftovers under ``roots``: ``*.tmp`` files or folders, ``.<stage>.old`` folders."""
    found = []
    for root in roots:
        root = Path(root)
        if root.is_dir():
            found += [str(p) for p in root.rglob("*") if p.name.endswith(".tmp") or p.name.endswith(".old")
                      or ".tmp" in p.suffixes]
    return found


def assert_refused(res: Result, fragments=(), roots=()) -> str:
    """Exit status 2, exactly one ``error:`` line holding every fragment, no traceback, no debris."""
    assert not res.traceback, res.traceback
    assert "Traceback" not in res.stderr + res.stdout, res.stderr
    assert res.code == 2, f"exit {res.code}; stderr: {res.stderr}; stdout tail: {res.stdout[-500:]}"
    assert len(res.lines) == 1, res.stderr
    line = res.lines[0]
    assert line.startswith("error: "), line
    for frag in fragments:
        assert frag in line, f"{frag!r} not in {line!r}"
    left = debris(*roots)
    assert not left, left
    return line
