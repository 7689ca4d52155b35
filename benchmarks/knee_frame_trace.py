"""Where a slow frame's Newton iterations go: every bordered solve of chosen frames of a gait's first cycle.

Runs the deformable knee gait of a meshed run directory (its config; the seating and frames of its
``gait.n_frames`` cycle) for the first ``UPTO`` frames of cycle 1 and prints, for each frame of ``FRAMES``,
the predictor taken and every ``BorderedNewton.solve`` call: the unknowns held (2 = the femur's ML),
its iteration cap and field tolerance, the iterations it took, how it ended, |R| (N), G - g (N, N mm, N)
and the border unknowns after it (depths and ML in mm). With ``--iterations`` also every residual
evaluation inside those solves (|R|, G - g, the border unknowns) and every step taken (the step length
added, |du| and dp). Then the iterations of every frame. A diagnostic for issue 13's outlier frames
(docs/knee_gait.md, session 8); nothing is written or asserted.

Usage: ``python knee_frame_trace.py RUN UPTO FRAMES [--iterations]`` (``FRAMES`` like ``9,18,25``), serial or
under ``mpirun -n N`` (rank 0 prints).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def main(run: Path, upto: int, watch: set[int], iterations: bool = False) -> None:
    import dolfinx_solver  # noqa: F401
    from mpi4py import MPI

    import tkrwear_cli.fem.bordered as bordered
    import tkrwear_cli.fem.knee.driver as driver
    import tkrwear_cli.fem.knee.model as knee_model
    from tkrwear_cli.config.knee import KneeRunConfig

    cfg = KneeRunConfig.model_validate(json.loads((run / "mesh" / "config.json").read_text()))
    say = print if MPI.COMM_WORLD.rank == 0 else (lambda *a, **k: None)
    frame = [0]
    solve, advance, predict, frames = (bordered.BorderedNewton.solve, knee_model.KneeGaitModel.advance,
                                       knee_model.KneeGaitModel.predict, driver.gait_frames)
    residuals, apply_step = bordered.BorderedNewton.residuals, bordered.BorderedNewton._apply
    inside = [False]  # in a solve of a watched frame

    def traced_residuals(self, targets):
        rn, g = residuals(self, targets)
        if inside[0]:
            p = ", ".join(f"{float(c.value):.6f}" for c in self.params)
            say(f"      |R| {rn:.4g}, G-g [{', '.join(f'{x:.3g}' for x in g)}], p [{p}]", flush=True)
        return rn, g

    def traced_apply(self, alpha, dp):
        if inside[0]:
            steps = ", ".join(f"{x:.3g}" for x in dp)
            say(f"      step +{alpha:.4g}: |du| {self.du.norm():.3g}, dp [{steps}]", flush=True)
        return apply_step(self, alpha, dp)

    def traced_solve(self, targets, tol_r, tol_g, max_it=40, **kw):
        inside[0] = iterations and frame[0] in watch
        try:
            r = solve(self, targets, tol_r, tol_g, max_it=max_it, **kw)
        finally:
            inside[0] = False
        if frame[0] in watch:
            g = ", ".join(f"{x:.3g}" for x in r.g_residuals)
            p = ", ".join(f"{float(c.value):.5f}" for c in self.params)
            say(f"  frame {frame[0]} solve held={list(kw.get('held', ()))} max_it={max_it} tol_r={tol_r:.3g}: "
                f"{r.iterations} it, {r.reason}, |R| {r.residual_norm:.3g}, G-g [{g}], p [{p}]", flush=True)
        return r

    def traced_advance(self, target, ramp=None, before_commit=None):
        if before_commit is not None:  # a gait frame (the seating steps have none)
            frame[0] += 1
        out = advance(self, target, ramp, before_commit)
        if frame[0] in watch:
            say(f"frame {frame[0]} F {target.axial_force_n:.1f} N: converged {out[0]}, {out[1]} iterations, "
                f"{out[2]} sub-steps, {out[3]} cut-backs", flush=True)
        return out

    def traced_predict(self, kin, step_len):
        name = predict(self, kin, step_len)
        if frame[0] in watch:
            say(f"  frame {frame[0]} predictor {name} (step {step_len})", flush=True)
        return name

    bordered.BorderedNewton.solve = traced_solve
    bordered.BorderedNewton.residuals = traced_residuals
    bordered.BorderedNewton._apply = traced_apply
    knee_model.KneeGaitModel.advance = traced_advance
    knee_model.KneeGaitModel.predict = traced_predict
    driver.gait_frames = lambda c, n: frames(c, n)[:upto]  # the seating stays that of the whole cycle
    t0 = time.perf_counter()
    res = driver.run_knee_gait(cfg, run / "mesh" / "part.msh", n_frames=cfg.gait.n_frames, cycles=1)
    say(f"iterations per frame {[r.newton_iterations for r in res.records]}; {time.perf_counter() - t0:.0f} s; "
        f"error {res.error}")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--iterations"]
    if len(args) != 3:
        raise SystemExit("usage: python knee_frame_trace.py RUN UPTO FRAMES [--iterations] (e.g. runs/x 25 9,18,25)")
    main(Path(args[0]), int(args[1]), {int(x) for x in args[2].split(",")}, "--iterations" in sys.argv)
