"""Helpers for the benchmark scripts: run the CLI, read summaries, write tables."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"
BIN = Path(sys.executable).parent
RUNS = ROOT / "runs" / "bench"


def tkrwear(*args, mpi: int = 1) -> None:
    cmd = [str(BIN / "tkrwear"), *map(str, args)]
    if mpi > 1:
        cmd = [str(BIN / "mpirun"), "-n", str(mpi), *cmd]
    env = dict(os.environ, PATH=f"{BIN}:{os.environ.get('PATH', '')}", OMP_NUM_THREADS="1")
    subprocess.run(cmd, check=True, env=env)


def summary(run: Path, stage: str = "simulate") -> dict:
    return json.loads((run / stage / "summary.json").read_text())


def mesh_and_simulate(config: Path, run: Path, mesh_set=(), sim_set=(), mpi: int = 1) -> dict:
    args = ["mesh", config, "--run", run]
    for s in mesh_set:
        args += ["--set", s]
    tkrwear(*args)
    args = ["simulate", "--run", run]
    for s in sim_set:
        args += ["--set", s]
    tkrwear(*args, mpi=mpi)
    return summary(run)


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename (a killed run
    leaves either the old file or the new one, never half of one)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_csv(path: Path, rows: list[dict], comments: list[str] = ()) -> None:
    """``rows`` as CSV with ``comments`` as leading ``#`` lines, written atomically."""
    buf = io.StringIO(newline="")
    for c in comments:
        buf.write(f"# {c}\n")
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def typed_value(key: str, value: str, text=(), integer=()):
    """A CSV cell as :func:`write_csv` wrote it: ``key`` in ``text`` or an empty cell as the string, in
    ``integer`` as int, any other as float."""
    if key in text or value == "":
        return value
    return int(float(value)) if key in integer else float(value)


def read_typed_csv(path: Path, text=(), integer=()) -> list[dict]:
    """The rows of a CSV of :func:`write_csv` (``[]`` if there is none; ``#`` lines skipped), each cell by
    :func:`typed_value`."""
    path = Path(path)
    if not path.is_file():
        return []
    with open(path) as fh:
        rows = list(csv.DictReader(ln for ln in fh if not ln.startswith("#")))
    return [{k: typed_value(k, v, text, integer) for k, v in r.items()} for r in rows]


def markdown_table(rows: list[dict], fmt: dict | None = None) -> str:
    fmt = fmt or {}
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = []
        for k in keys:
            v = r[k]
            cells.append(format(v, fmt.get(k, ".4g")) if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_tables(name: str, title: str, rows: list[dict], comments: list[str], fmt: dict | None = None) -> str:
    """``OUT/<name>.csv`` (comments as ``#`` lines) and ``OUT/<name>.md`` (title, bullets, table); print the md."""
    write_csv(OUT / f"{name}.csv", rows, comments)
    md = f"# {title}\n\n" + "\n".join(f"- {c}" for c in comments) + "\n\n" + markdown_table(rows, fmt)
    atomic_write_text(OUT / f"{name}.md", md)
    print(md)
    return md


def without_changes(row: dict, suffix: str = "_change_pct") -> dict:
    """``row`` without its ``*<suffix>`` columns (a row read back before :func:`add_changes` recomputes them)."""
    return {k: v for k, v in row.items() if not k.endswith(suffix)}


def add_changes(rows: list[dict], reference: str, keys, key: str = "case", suffix: str = "_change_pct") -> None:
    """Set ``<k><suffix> = 100 (row[k] / ref[k] - 1)`` on every row for ``k`` in ``keys``, ``ref`` the row whose
    ``key`` is ``reference`` (NaN while it is not among ``rows``)."""
    ref = next((r for r in rows if r[key] == reference), None)
    for r in rows:
        for k in keys:
            r[f"{k}{suffix}"] = 100.0 * (r[k] / ref[k] - 1.0) if ref else float("nan")


def refuse(script: str, message: str) -> None:
    """Bad input of a benchmark script: one line ``<script>: <message>`` on stderr, exit status 2."""
    print(f"{script}: {message}", file=sys.stderr)
    sys.exit(2)


def machine_note() -> str:
    return f"{os.cpu_count()} cores; timings are wall-clock on a shared machine (not asserted)"


def load_toml(path: Path) -> dict:
    return tomllib.loads(Path(path).read_text())


def option(argv: list, name: str, default: str) -> str:
    """The value after ``name`` in ``argv`` (both removed from it), or ``default``."""
    if name in argv:
        i = argv.index(name)
        val = argv[i + 1]
        del argv[i:i + 2]
        return val
    return default
