"""Knee gait speed: seconds per frame and per ISO 14243-3 cycle, J2, serial and mpirun -n 2.

The deformable knee gait (docs/knee_gait.md) on the AMK dovetail at ``mesh.level`` low and
medium, two cycles each (the first is the preconditioning cycle; the second starts every
frame from the previous cycle's increment), 50 frames per cycle, plus the rigid-body fast
path through ``tkrwear simulate``. Where the time goes: the solver's phase split
(residual = material update + vector assembly, tangent = matrix assembly, factor_solve =
MUMPS LU + 3 back-solves). Writes benchmarks/out/knee_gait_speed.{csv,md}; nothing is
asserted. The ISO 14243-3 waveform beyond 14 % of the cycle is an approximation
(docs/loading.md), and the AMK dimensions are assumptions (docs/geometry.md).

Usage: ``python knee_gait_speed.py [low medium ...]``; ``--worker LEVEL OUT.json`` is the
MPI-parallel part that the main process starts (serial or under mpirun).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from _common import BIN, ROOT, RUNS, machine_note, summary, tkrwear, write_tables

CYCLES = 2
FRAMES = 50


def worker(level: str, out: str) -> None:
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    from tkrwear_cli.config.knee import KneeRunConfig
    from tkrwear_cli.fem.knee import run_knee_gait

    run = RUNS / f"knee_speed_{level}"
    cfg = KneeRunConfig.model_validate(json.loads((run / "mesh" / "config.json").read_text()))
    t0 = time.perf_counter()
    res = run_knee_gait(cfg, run / "mesh" / "part.msh", n_frames=FRAMES, cycles=CYCLES)
    total = time.perf_counter() - t0
    if MPI.COMM_WORLD.rank == 0:
        from pathlib import Path

        Path(out).write_text(json.dumps({
            "error": None if res.error is None else str(res.error), "dofs": res.dofs, "total_s": total,
            "seating_s": sum(s["wall_s"] for s in res.seating),
            "cycles": [c.__dict__ for c in res.cycles]}))


def main(levels):
    rows = []
    env = dict(os.environ, PATH=f"{BIN}:{os.environ.get('PATH', '')}", OMP_NUM_THREADS="1")
    for level in levels:
        run = RUNS / f"knee_speed_{level}"
        if not (run / "mesh" / "manifest.json").is_file():
            tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run, "--set", f'mesh.level="{level}"',
                    "--set", f"gait.n_frames={FRAMES}")
        for ranks in (1, 2):
            out = RUNS / f"knee_speed_{level}_n{ranks}.json"
            cmd = [str(BIN / "python"), __file__, "--worker", level, str(out)]
            if ranks > 1:
                cmd = [str(BIN / "mpirun"), "-n", str(ranks), *cmd]
            subprocess.run(cmd, check=True, env=env, cwd=ROOT / "benchmarks")
            r = json.loads(out.read_text())
            for c in r["cycles"]:
                split = c["time_split_s"]
                rows.append({
                    "solver": "J2 FE (P1, bordered Newton)", "level": level, "dofs": r["dofs"], "ranks": ranks,
                    "cycle": c["cycle"], "frames": FRAMES, "newton_it_per_frame": c["newton_iterations"] / FRAMES,
                    "s_per_frame": c["wall_s"] / FRAMES, "s_per_cycle": c["wall_s"],
                    "s_per_newton_it": c["wall_s"] / max(c["newton_iterations"], 1),
                    "share_factor_solve": split.get("factor_solve", 0.0) / c["wall_s"],
                    "share_tangent": split.get("tangent", 0.0) / c["wall_s"],
                    "share_residual": split.get("residual", 0.0) / c["wall_s"],
                    "ap_max_medial_um": c["ap_max_medial_um"], "ap_max_lateral_um": c["ap_max_lateral_um"],
                    "cumulative_peak_um": c["peak_cumulative_um"], "seating_s": r["seating_s"]})
    # the rigid-body fast path (articular surface only) through the CLI
    run = RUNS / "knee_speed_rigid"
    tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run, "--set", 'mesh.level="low"',
            "--set", 'material.name="rigid_j2rb"', "--set", f"gait.n_frames={FRAMES}")
    tkrwear("simulate", "--run", run)
    s = summary(run)
    rows.append({"solver": "rigid_j2rb fast path (articular only)", "level": "low", "dofs": 0, "ranks": 1, "cycle": 1,
                 "frames": FRAMES, "newton_it_per_frame": 0.0, "s_per_frame": s["wall_s"] / FRAMES,
                 "s_per_cycle": s["wall_s"], "s_per_newton_it": 0.0, "share_factor_solve": 0.0, "share_tangent": 0.0,
                 "share_residual": 0.0, "ap_max_medial_um": float("nan"), "ap_max_lateral_um": float("nan"),
                 "cumulative_peak_um": float("nan"), "seating_s": 0.0})
    comments = [machine_note(),
                "AMK dovetail, J2 (seed Table 3), CoCr tray mu 0.04, ISO 14243-3 (approximate beyond 14 %), "
                f"{FRAMES} frames per cycle; cycle 1 = preconditioning (seated start, force-matching / secant "
                "predictors), cycle 2 = every frame predicted from cycle 1's increment",
                "shares: wall time of the cycle in MUMPS LU + back-solves, matrix assembly, residual "
                "(J2 update + vector assembly); the rest is predictors, sampling and output",
                "goal (issue 4): a J2 cycle of >= 50 frames in < 180 s on 2 cores at level medium"]
    write_tables("knee_gait_speed", "Knee gait speed", rows, comments)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        worker(sys.argv[2], sys.argv[3])
    else:
        main(sys.argv[1:] or ["medium", "low"])
