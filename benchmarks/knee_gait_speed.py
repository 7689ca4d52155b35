"""Knee gait speed: Newton work, seconds and memory per ISO 14243-3 cycle, J2, by solver configuration.

The deformable knee gait (docs/knee_gait.md) on the AMK dovetail at ``mesh.level`` low and/or
medium, two cycles each (the first is the preconditioning cycle from the seated insert; the
second starts every frame from the previous cycle's increment), 50 frames per cycle, for each
solver configuration of ``DEFAULT_CONFIGS`` (``--configs``: any of ``CONFIGS``; the shipped default
first: "before" and "after" rows come from the same run and the same machine state), plus the rigid-body
fast path through ``tkrwear simulate``. Per cycle: Newton iterations, factorisations and residual assemblies per
frame (load-independent), s per iteration and per cycle, the phase shares (residual = J2 update
+ vector assembly, tangent = matrix and border assembly, factor_solve = MUMPS factorisation +
the 1 + m solves, factorisation = its numeric-factorisation part), peak RSS (max over ranks),
MUMPS symbolic analyses against numeric factorisations of the whole run (PETSc log events) and
the headline results (AP micromotion, cumulative backside micromotion). ``load_1min`` is the
1-minute load average at the end of the configuration's run (the other engineers' jobs share the cores). Writes
benchmarks/out/knee_gait_speed.{csv,md}; nothing is asserted. The ISO 14243-3 waveform beyond
14 % of the cycle is an approximation (docs/loading.md), and the AMK dimensions are assumptions
(docs/geometry.md).

Usage: ``python knee_gait_speed.py [--ranks 1,2] [--configs lu,frozen_lu_gmres] [--name TABLE] [low medium h2.5 ...]``
(``hX``: ``mesh.size_contact_mm = X``, e.g. h2.5 the tests' coarse mesh; ``--name``: write
benchmarks/out/TABLE.{csv,md} instead of knee_gait_speed);
``--worker LEVEL CONFIG OUT.json`` is the MPI-parallel part that the main process starts.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from _common import BIN, ROOT, RUNS, machine_note, option, summary, tkrwear, write_tables

CYCLES = 2
FRAMES = 50
#: solver configurations (``--set`` items on top of the run's config); the first is the shipped default
CONFIGS = {
    "lu": [],
    "frozen_lu_gmres": ['solver.linear="frozen_lu_gmres"'],
    "lu_blr_1e-8": ["solver.mumps_blr_tolerance=1e-8"],
    "lu_full_tangent": ['solver.tangent_assembly="full"'],
    # not solver settings: the friction law's regularisation slip (default 1e-4 mm), to show what it costs
    "slip_reg_1e-3": ["contact.slip_regularisation_mm=1e-3"],
    "slip_reg_1e-2": ["contact.slip_regularisation_mm=1e-2"],
}
#: the configurations of a run without ``--configs`` (the slip_reg_* rows only on request)
DEFAULT_CONFIGS = ("lu", "frozen_lu_gmres", "lu_blr_1e-8", "lu_full_tangent")


def worker(level: str, config: str, out: str) -> None:
    import resource

    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI
    from petsc4py import PETSc

    from tkrwear_cli.config.knee import KneeRunConfig
    from tkrwear_cli.config.load import apply_overrides
    from tkrwear_cli.fem.knee import run_knee_gait

    PETSc.Log.begin()
    run = RUNS / f"knee_speed_{level}"
    data = apply_overrides(json.loads((run / "mesh" / "config.json").read_text()), CONFIGS[config])
    cfg = KneeRunConfig.model_validate(data)
    t0 = time.perf_counter()
    res = run_knee_gait(cfg, run / "mesh" / "part.msh", n_frames=FRAMES, cycles=CYCLES)
    total = time.perf_counter() - t0
    comm = MPI.COMM_WORLD
    rss = comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, MPI.MAX) / 1024.0
    ev = {e: PETSc.Log.Event(e).getPerfInfo() for e in ("MatLUFactorSym", "MatLUFactorNum", "MatSolve")}
    if comm.rank == 0:
        from pathlib import Path

        Path(out).write_text(json.dumps({
            "error": None if res.error is None else str(res.error), "dofs": res.dofs, "total_s": total,
            "seating_s": sum(s["wall_s"] for s in res.seating), "peak_rss_mib": rss, "ranks": comm.size,
            "load_1min": os.getloadavg()[0],
            "events": {k: {"count": v["count"], "time": v["time"]} for k, v in ev.items()},
            "cycles": [c.__dict__ for c in res.cycles],
            "frames": [{"cycle": f.cycle, "frame": f.frame, "percent": f.percent, "force_n": f.axial_force_n,
                        "newton_iterations": f.newton_iterations, "cutbacks": f.cutbacks, "predictor": f.predictor}
                       for f in res.records]}))


def _rows(level: str, config: str, r: dict) -> list[dict]:
    rows = []
    ev = r["events"]
    for c in r["cycles"]:
        split, n = c["time_split_s"], c["solver_counts"]
        it = max(c["newton_iterations"], 1)
        rows.append({
            "config": config, "level": level, "dofs": r["dofs"], "ranks": r["ranks"], "cycle": c["cycle"],
            "frames": FRAMES, "newton_it_per_frame": c["newton_iterations"] / FRAMES,
            "factorisations_per_frame": n["factorisations"] / FRAMES, "residuals_per_frame": n["residuals"] / FRAMES,
            "krylov_it_per_solve": n["krylov_iterations"] / max(n["linear_solves"], 1),
            "s_per_newton_it": c["wall_s"] / it, "s_per_cycle": c["wall_s"],
            "peak_rss_mib": r["peak_rss_mib"],
            "share_factor_solve": split["factor_solve"] / c["wall_s"],
            "share_factorisation": split["factorisation"] / c["wall_s"],
            "share_tangent": split["tangent"] / c["wall_s"], "share_residual": split["residual"] / c["wall_s"],
            "symbolic_analyses_run": ev["MatLUFactorSym"]["count"], "s_symbolic_run": ev["MatLUFactorSym"]["time"],
            "numeric_factorisations_run": ev["MatLUFactorNum"]["count"],
            "s_numeric_run": ev["MatLUFactorNum"]["time"],
            "ap_max_medial_um": c["ap_max_medial_um"], "ap_max_lateral_um": c["ap_max_lateral_um"],
            "cumulative_peak_um": c["peak_cumulative_um"], "seating_s": r["seating_s"],
            "load_1min": r["load_1min"], "error": r["error"] or ""})
    return rows


def main(levels, ranks_list, configs, name="knee_gait_speed"):
    rows = []
    env = dict(os.environ, PATH=f"{BIN}:{os.environ.get('PATH', '')}", OMP_NUM_THREADS="1")
    for level in levels:
        run = RUNS / f"knee_speed_{level}"
        if not (run / "mesh" / "manifest.json").is_file():
            size = [f"mesh.size_contact_mm={level[1:]}"] if level.startswith("h") else [f'mesh.level="{level}"']
            tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run, "--set", size[0],
                    "--set", f"gait.n_frames={FRAMES}")
        for ranks in ranks_list:
            for config in configs:
                out = RUNS / f"knee_speed_{level}_{config}_n{ranks}.json"
                cmd = [str(BIN / "python"), __file__, "--worker", level, config, str(out)]
                if ranks > 1:
                    cmd = [str(BIN / "mpirun"), "-n", str(ranks), *cmd]
                print(f"knee_gait_speed: {level} {config} ranks {ranks} (load {os.getloadavg()[0]:.2f})", flush=True)
                subprocess.run(cmd, check=True, env=env, cwd=ROOT / "benchmarks")
                rows += _rows(level, config, json.loads(out.read_text()))
    # the rigid-body fast path (articular only) through the CLI
    run = RUNS / "knee_speed_rigid"
    tkrwear("mesh", ROOT / "configs/designs/amk_dovetail.toml", "--run", run, "--set", 'mesh.level="low"',
            "--set", 'material.name="rigid_j2rb"', "--set", f"gait.n_frames={FRAMES}")
    tkrwear("simulate", "--run", run)
    s = summary(run)
    rows.append({**{k: float("nan") if isinstance(v, (int, float)) else v for k, v in rows[0].items()},
                 "config": "rigid_j2rb fast path (articular only)", "level": "low", "dofs": 0, "ranks": 1, "cycle": 1,
                 "frames": FRAMES, "s_per_cycle": s["wall_s"], "load_1min": os.getloadavg()[0], "error": ""})
    comments = [machine_note(),
                "AMK dovetail, J2 (seed Table 3), CoCr tray mu 0.04, ISO 14243-3 (approximate beyond 14 %), "
                f"{FRAMES} frames per cycle; cycle 1 = preconditioning (seated start, force-matching / secant "
                "predictors), cycle 2 = every frame predicted from cycle 1's increment",
                "configs: lu = the shipped default (MUMPS LU of every tangent, the 1 + m solves in one MatMatSolve, "
                "solver.tangent_assembly 'split'); frozen_lu_gmres = solver.linear "
                "'frozen_lu_gmres'; lu_blr_1e-8 = solver.mumps_blr_tolerance = 1e-8; lu_full_tangent = "
                "solver.tangent_assembly 'full' (the whole Jacobian form every iteration: the code before the split "
                "tangent); slip_reg_X (on request) = contact.slip_regularisation_mm = X (a model change, default "
                "1e-4 mm)",
                "shares: wall time of the cycle in MUMPS factorisation + solves (of it: the numeric factorisation), "
                "matrix assembly, residual (J2 update + vector assembly); the rest is predictors, sampling and output",
                "symbolic_analyses_run / numeric_factorisations_run: PETSc MatLUFactorSym / MatLUFactorNum events "
                "over the whole run (seating + cycles)",
                "issue 13 goals (2 ranks, medium): first cycle <= 150 s, later cycles <= 50 s"]
    write_tables(name, "Knee gait speed", rows, comments)


if __name__ == "__main__":
    args = sys.argv[1:]
    if args and args[0] == "--worker":
        worker(*args[1:4])
    else:
        ranks = [int(x) for x in option(args, "--ranks", "1,2").split(",")]
        configs = option(args, "--configs", ",".join(DEFAULT_CONFIGS)).split(",")
        name = option(args, "--name", "knee_gait_speed")
        main(args or ["medium", "low"], ranks, configs, name)
