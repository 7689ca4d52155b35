"""Does ``tkrwear predict`` hold on to memory from one worn update to the next (issue 13)?

A J2 prediction at h = 2.5 mm (AMK dovetail, 24 frames, 0.25 Mc updates to 2 Mc, both surfaces, serial):
``tkrwear mesh`` and ``tkrwear simulate`` through the CLI, then the predict stage in this process
(``stages.predict.run_predict``) with a progress hook that, after every geometry update and a garbage
collection, records the process's resident set (``VmRSS``), the number and size of the NumPy arrays that
Python containers (lists, tuples, dicts: records, states, fields) still reach, and the number of objects the
garbage collector tracks. A leak of per-update state (a gait's per-frame states, fields, records) shows as
arrays or objects growing with the updates. Writes benchmarks/out/knee_predict_memory.{csv,md}; nothing is
asserted. The AMK dimensions are assumptions (docs/geometry.md); the ISO waveform beyond 14 % is approximate.

Usage: ``python knee_predict_memory.py``.
"""

from __future__ import annotations

import gc
import shutil

import numpy as np

from _common import ROOT, RUNS, machine_note, tkrwear, write_tables


def reachable_arrays() -> tuple[int, float]:
    """(count, MiB) of the NumPy base arrays held by the lists, tuples and dicts the collector tracks."""
    seen = {}
    for o in gc.get_objects():
        items = o.values() if isinstance(o, dict) else (o if isinstance(o, (list, tuple)) else ())
        for x in items:
            if isinstance(x, np.ndarray):
                b = x if x.base is None or not isinstance(x.base, np.ndarray) else x.base
                seen[id(b)] = b.nbytes
    return len(seen), sum(seen.values()) / 2**20


def rss_mib() -> float:
    with open("/proc/self/status") as fh:
        return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS")) / 1024.0


def main() -> None:
    import dolfinx_solver  # noqa: F401

    from tkrwear_cli.stages.predict import run_predict

    run = RUNS / "knee_predict_memory"
    shutil.rmtree(run, ignore_errors=True)
    tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run, "--set", "mesh.size_contact_mm=2.5",
            "--set", 'material.name="j2"', "--set", "gait.n_frames=24", "--set", "wear.update_mc=0.25",
            "--set", "wear.total_mc=2.0")
    tkrwear("simulate", "--run", run)
    rows = []

    def progress(msg: str) -> None:
        if msg.strip().startswith("update") and "Mc:" in msg:
            gc.collect()
            n, mib = reachable_arrays()
            rows.append({"update": len(rows) + 1, "interval": msg.split(":")[0].split("update")[1].strip(),
                         "rss_mib": rss_mib(), "arrays": n, "arrays_mib": mib, "gc_objects": len(gc.get_objects())})
            print(rows[-1], flush=True)

    run_predict(run, progress=progress)
    write_tables("knee_predict_memory", "Knee predict: memory after each worn update (h 2.5 mm, serial)", rows, [
        machine_note(), "J2, AMK dovetail, 24 frames, 0.25 Mc updates to 2 Mc, both surfaces, serial; the predict "
        "stage in the benchmark's process", "rss_mib = VmRSS after the update and a gc.collect(); arrays / "
        "arrays_mib = NumPy base arrays reachable from Python lists, tuples and dicts; gc_objects = objects the "
        "collector tracks",
        "assumptions: AMK dimensions (docs/geometry.md); ISO 14243-3 beyond 14 % approximate"])


if __name__ == "__main__":
    main()
