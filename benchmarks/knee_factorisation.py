"""The numeric factorisation of the knee tangent by direct solver: is another one faster here? (issue 13)

Two thirds of a Newton iteration of the deformable knee at mesh level medium is the MUMPS numeric LU of the
tangent (docs/knee_gait.md, "Speed"). This benchmark takes one tangent of a real gait run and times its numeric
factorisation (the symbolic analysis done once before, as in the Newton) by:

- ``mumps_lu``: MUMPS LU of K, as the solver does (PETSc's default ordering choice);
- ``mumps_cholesky_sym``: MUMPS LDL^T of the symmetric part (K + K^T) / 2, marked SPD. K itself is not
  symmetric (the friction's tangent), so this is the cost of a symmetric preconditioner, not a solver of K;
- ``mumps_lu_solver_options``: MUMPS LU with the solver's options (``SOLVER_OPTIONS``), and with them two variants
  that keep the factors exact: no threshold pivoting (``CNTL(1) = 0``), and neither scaling nor column permutation
  (``ICNTL(8) = ICNTL(6) = 0``);
- ``pardiso_lu_1t`` / ``pardiso_lu_2t``: Intel MKL PARDISO LU of K (real nonsymmetric, ``mtype`` 11) on 1 and 2
  threads, through the ``pypardiso`` package. It is not a dependency of tkrwear: this part runs only with a
  Python that has ``pypardiso`` (``python -m venv pv && pv/bin/pip install pypardiso scipy``), and says so
  otherwise.

Each factorisation is repeated ``REPEATS`` times; the table has the fastest and the slowest, the solution's relative
difference to MUMPS LU's for the Newton's 1 + m right-hand sides and the relative residual. Serial; 2 cores, so the
2-thread rows use the whole machine. Nothing is asserted.

Usage:

- ``python knee_factorisation.py dump RUN [ITERATION]``: the tangent of the ``ITERATION``-th Newton iteration
  (default 6) of the first frames of ``RUN``'s mesh stage (``tkrwear mesh``'s run directory; the medium mesh of
  ``knee_predict_speed.py`` is ``runs/bench/knee_predict_medium_lu_2r``) -> ``benchmarks/out/tmp/knee_tangent.npz``
  (CSR arrays, the right-hand sides, MUMPS's solutions; not committed);
- ``python knee_factorisation.py time``: the MUMPS rows -> ``benchmarks/out/knee_factorisation.{csv,md}``;
- ``PV/bin/python knee_factorisation.py pardiso``: adds the PARDISO rows to that table (rows already there are
  kept, a row of the same name is replaced).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from _common import OUT, machine_note, read_typed_csv, refuse, write_tables

NPZ = OUT / "tmp" / "knee_tangent.npz"
NAME = "knee_factorisation"
REPEATS = 4
#: the solver's own MUMPS options (``fem/bordered.py``: null-pivot detection, workspace relaxation)
SOLVER_OPTIONS = {"mat_mumps_icntl_24": 1, "mat_mumps_icntl_14": 200}
#: MUMPS rows: name -> (factorise the symmetric part, PETSc PC type, extra options)
MUMPS_ROWS = {
    "mumps_lu": (False, "lu", {}),
    "mumps_cholesky_sym": (True, "cholesky", {}),
    "mumps_lu_solver_options": (False, "lu", SOLVER_OPTIONS),
    # CNTL(1) = 0: no threshold pivoting (the pivots stay in the analysis' order; default 0.01 for LU)
    "mumps_lu_no_pivoting": (False, "lu", {**SOLVER_OPTIONS, "mat_mumps_cntl_1": 0.0}),
    # ICNTL(8) = 0: no scaling; ICNTL(6) = 0: no column permutation (maximum transversal)
    "mumps_lu_no_scaling_no_permutation": (False, "lu", {**SOLVER_OPTIONS, "mat_mumps_icntl_8": 0,
                                                         "mat_mumps_icntl_6": 0}),
}


def dump(run: Path, at: int) -> None:
    """Write the ``at``-th tangent of ``run``'s gait (first 3 frames, serial) with its 1 + m rhs and solutions."""
    import dolfinx_solver  # noqa: F401

    import tkrwear_cli.fem.bordered as bordered
    from tkrwear_cli.config.knee import KneeRunConfig
    from tkrwear_cli.fem.knee.driver import gait_frames, run_knee_gait

    if not (run / "mesh" / "config.json").is_file():
        _refuse(f"{run / 'mesh' / 'config.json'}: missing (expected the run directory of `tkrwear mesh`)")
    cfg = KneeRunConfig.model_validate(json.loads((run / "mesh" / "config.json").read_text()))
    solve_all, calls = bordered.BorderedNewton._solve_all, [0]

    class Dumped(Exception):
        pass

    def patched(self, rhs, x):
        calls[0] += 1
        ok = solve_all(self, rhs, x)
        if calls[0] == at:
            indptr, indices, data = self.A.getValuesCSR()
            NPZ.parent.mkdir(parents=True, exist_ok=True)
            np.savez(NPZ, indptr=indptr, indices=indices, data=data,
                     rhs=np.array([r.getArray(readonly=True) for r in rhs]).T,
                     x=np.array([xk.getArray(readonly=True) for xk in x[:len(rhs)]]).T)
            raise Dumped
        return ok

    bordered.BorderedNewton._solve_all = patched
    try:
        run_knee_gait(cfg, run / "mesh" / "part.msh", cycles=1, frames=gait_frames(cfg, cfg.gait.n_frames)[:3])
    except Dumped:
        print(f"tangent of Newton iteration {at} -> {NPZ}")
        return
    _refuse(f"{run}: fewer than {at} Newton iterations in the first 3 frames")


def _refuse(message: str) -> None:
    refuse("knee_factorisation", message)


def _load():
    import scipy.sparse as sp

    if not NPZ.is_file():
        _refuse(f"{NPZ}: no tangent; run `python knee_factorisation.py dump RUN` first")
    d = np.load(NPZ)
    return sp.csr_matrix((d["data"], d["indices"], d["indptr"])), d["rhs"], d["x"]


def _row(name, times, X, X_ref, A, rhs, **extra) -> dict:
    """x solves -A x = rhs (the Newton's sign), as in ``BorderedNewton._solve_all``."""
    return {"solver": name, "dofs": A.shape[0], "nnz": A.nnz, "numeric_min_s": min(times), "numeric_max_s": max(times),
            "solution_rel_diff": float(np.abs(X - X_ref).max() / np.abs(X_ref).max()),
            "relative_residual": float(np.linalg.norm(A @ X + rhs) / np.linalg.norm(rhs)), **extra}


def time_mumps() -> list[dict]:
    import dolfinx_solver  # noqa: F401
    from petsc4py import PETSc

    A, rhs, X_ref = _load()
    S = ((A + A.T) * 0.5).tocsr()
    S.sort_indices()
    rows = []
    for name, (sym, pc, extra) in MUMPS_ROWS.items():
        M = S if sym else A
        csr = (M.indptr.astype(PETSc.IntType), M.indices.astype(PETSc.IntType), M.data)
        P = PETSc.Mat().createAIJ(size=M.shape, csr=csr, comm=PETSc.COMM_SELF)
        if pc == "cholesky":
            P.setOption(PETSc.Mat.Option.SYMMETRIC, True)
            P.setOption(PETSc.Mat.Option.SPD, True)
        opts, pre = PETSc.Options(), f"kf_{name}_"
        for k, v in {"ksp_type": "preonly", "pc_type": pc, "pc_factor_mat_solver_type": "mumps", **extra}.items():
            opts[pre + k] = v
        ksp = PETSc.KSP().create(PETSc.COMM_SELF)
        ksp.setOptionsPrefix(pre)
        ksp.setOperators(P)
        ksp.setFromOptions()
        ksp.setUp()  # symbolic analysis and a first numeric factorisation
        times = []
        for _ in range(REPEATS):
            P.zeroEntries()
            P.setValuesCSR(*csr)
            P.assemble()  # a new matrix state: setUp refactorises, as in the Newton
            ksp.setOperators(P)
            t0 = time.perf_counter()
            ksp.setUp()
            times.append(time.perf_counter() - t0)
        flops = ksp.getPC().getFactorMatrix().getMumpsRinfog(3)
        b, x = P.createVecRight(), P.createVecLeft()
        X = np.empty_like(rhs)
        for k in range(rhs.shape[1]):
            b.getArray()[:] = -rhs[:, k]
            ksp.solve(b, x)
            X[:, k] = x.getArray(readonly=True)
        rows.append(_row(name, times, X, X_ref, A, rhs, gflop=flops / 1e9, threads=1,
                         options=" ".join(f"{k}={v}" for k, v in extra.items()) or "-"))
        ksp.destroy()
        P.destroy()
    return rows


def time_pardiso(threads: int) -> dict:
    """One PARDISO row; MKL reads its thread count at load, so the caller sets it in a fresh process."""
    import pypardiso

    A, rhs, X_ref = _load()
    solver = pypardiso.PyPardisoSolver(mtype=11)
    solver.factorize(A)  # analysis and a first numeric factorisation
    times = []
    for _ in range(REPEATS):
        solver.set_phase(22)
        t0 = time.perf_counter()
        solver._call_pardiso(A, np.zeros((A.shape[0], 1)))
        times.append(time.perf_counter() - t0)
    X = solver.solve(A, -rhs)
    return _row(f"pardiso_lu_{threads}t", times, X, X_ref, A, rhs, gflop=float("nan"), threads=threads,
                options="-")


def write(rows: list[dict]) -> None:
    old = [{**r, "options": r.get("options") or "-"}
           for r in read_typed_csv(OUT / f"{NAME}.csv", ("solver", "options"), ("dofs", "nnz", "threads"))
           if r["solver"] not in {n["solver"] for n in rows}]
    write_tables(NAME, "Knee tangent: numeric factorisation by direct solver", old + rows, [
        machine_note(), f"one tangent of a gait run ({NPZ.name}: `knee_factorisation.py dump RUN`), serial process",
        f"numeric factorisation only (analysis before), {REPEATS} repeats; solution_rel_diff against MUMPS LU's "
        "solutions in the run, for the Newton's 1 + m right-hand sides",
        "mumps_cholesky_sym factorises (K + K^T)/2, not K (K is not symmetric): the cost of a symmetric "
        "preconditioner; its solution columns are of that matrix",
        "pardiso rows: Intel MKL PARDISO through pypardiso (not a tkrwear dependency), run with "
        "`PV/bin/python knee_factorisation.py pardiso`"])


def main(argv: list[str]) -> None:
    verb = argv[0] if argv else "time"
    if verb == "dump":
        dump(Path(argv[1]), int(argv[2]) if len(argv) > 2 else 6)
    elif verb == "time":
        write(time_mumps())
    elif verb == "pardiso":
        try:
            import pypardiso  # noqa: F401
        except ImportError:
            _refuse("pardiso needs a Python with pypardiso (see the module docstring)")
        rows = []
        for t in (1, 2):
            env = {**os.environ, "MKL_NUM_THREADS": str(t), "OMP_NUM_THREADS": str(t)}
            out = subprocess.run([sys.executable, __file__, "_pardiso_row", str(t)], env=env, check=True,
                                 capture_output=True, text=True).stdout
            rows.append(json.loads(out.strip().splitlines()[-1]))
        write(rows)
    elif verb == "_pardiso_row":
        print(json.dumps(time_pardiso(int(argv[1]))))
    else:
        _refuse(f"unknown verb {verb!r} (expected dump, time or pardiso)")


if __name__ == "__main__":
    main(sys.argv[1:])
