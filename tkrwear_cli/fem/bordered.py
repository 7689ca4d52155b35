"""Bordered Newton: a displacement field plus a few scalar unknowns with their own equations.

The unknowns are ``u`` (a Function) and ``m`` scalars ``p_j`` (``fem.Constant`` values that
the forms read through ``ufl.variable``). The equations are the weak residual ``R(u, p) = 0``
and ``m`` scalar equations ``G_i(u, p) = g_i`` (assembled functionals minus targets).
One Newton step solves

    [ K  B ] [du]     [R]        K = dR/du,  B_j = dR/dp_j   (vectors)
    [ C  D ] [dp] = - [G - g]    C_i = dG_i/du (vectors), D_ij = dG_i/dp_j (scalars)

by block elimination: one LU factorisation of K (MUMPS), ``1 + m`` back-solves (together, one MatMatSolve)
``K z0 = -R``, ``K z_j = -B_j``, the m x m Schur system
``(D + C Z) dp = -(G - g) - C z0`` and ``du = z0 + Z dp``. All border terms are exact
(``ufl.diff`` with respect to the variables, ``ufl.derivative`` with respect to ``u``).

Globalisation: backtracking on the merit ``|R|^2 + sum_i (w_i (G_i - g_i))^2`` (at most
``max_backtracks`` halvings; the last trial is accepted), and a cap on the scalar steps
(``max_param_step``). The first ``free_steps`` iterations take the full Newton step unless
the merit grows by more than ``free_growth``: with stiff penalty contact the first steps
change the active set, the full step overshoots in force and the next one comes back on
the right active set (a primal-dual active-set iteration), whereas halving from the
overshoot creeps (measured on the knee gait: 15 -> 10 Newton iterations per frame).
``memory`` > 1 makes the Armijo test non-monotone (against the largest of the last merits).

Linear solver (``linear``): ``"lu"`` factorises the current K at every Newton iteration and
back-solves the 1 + m right-hand sides; ``"frozen_lu_gmres"`` keeps the MUMPS factors of an
earlier tangent (factorised at the first iteration of each ``solve``) as the preconditioner of
right-preconditioned GMRES on the current K (relative true residual ``KRYLOV_RTOL``); a solve
that needs more than ``KRYLOV_REFACTOR_IT`` iterations, or fails, refactorises (the failing solve
is repeated with the fresh factors). The sparsity never changes, so PETSc keeps MUMPS's symbolic
analysis across iterations and frames in both modes (only the numeric factorisation is redone;
benchmarks/knee_gait_speed.py counts both). ``blr_tolerance`` > 0 turns on MUMPS block low-rank
factors (ICNTL(35) = 2, CNTL(7) = the tolerance): an approximate factorisation, the Newton's own
residual test still decides convergence.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from dolfinx import fem
from dolfinx.fem import petsc as fpetsc
from mpi4py import MPI
from petsc4py import PETSc

#: the linear solvers of ``BorderedNewton`` (module docstring)
LINEAR_SOLVERS = ("lu", "frozen_lu_gmres")
#: frozen-LU GMRES: relative (unpreconditioned) residual of each linear solve
KRYLOV_RTOL = 1e-10
#: frozen-LU GMRES: a solve needing more iterations than this refactorises before the next one
KRYLOV_REFACTOR_IT = 8
#: frozen-LU GMRES: iteration cap of one solve (then: refactorise and repeat it)
KRYLOV_MAX_IT = 40


@dataclass(frozen=True)
class BorderedResult:
    converged: bool
    iterations: int
    residual_norm: float  #: |R| (N) at the end
    g_residuals: tuple  #: G_i - g_i at the end
    reason: str


class BorderedNewton:
    """Newton on (u, p) for ``R = 0`` and ``G_i = g_i`` (see the module docstring).

    Parameters
    ----------
    u : unknown displacement Function.
    R, K : residual (linear in the test function) and its Jacobian with respect to ``u``.
    params : the scalar unknowns as ``fem.Constant`` (shape ()), their values are updated.
    B : per parameter, the UFL vector form dR/dp_j.
    G : per equation, the UFL scalar functional G_i.
    C : per equation, the UFL vector form dG_i/du.
    D : D[i][j], the UFL scalar form dG_i/dp_j (``None`` for zero).
    tangent : optional assembler of K (``create_matrix()``, ``assemble(A)``, ``destroy()``; e.g.
        ``fem.split_tangent.SplitTangent``) used instead of the one-pass assembly of ``K`` (then None).
    prefix : PETSc options prefix of the LU solver.
    before_assembly : called after ``u`` changes and before any assembly (material update).
    linear : one of ``LINEAR_SOLVERS`` (module docstring).
    blr_tolerance : MUMPS BLR dropping tolerance (CNTL(7)); 0 = full-rank factors.
    scalar_terms : optional ``f(p) -> (s, dS)``: terms of the equations that depend on the scalar
        unknowns alone (no field integral; e.g. a spring on a parameter), ``s`` (m,) added to
        ``G`` and ``dS`` (m, m) to ``D``. None: no such terms.
    """

    def __init__(self, u: fem.Function, R, K, params: Sequence[fem.Constant], B, G, C, D, prefix: str, *,
                 before_assembly: Callable | None = None, weights: Sequence[float] | None = None,
                 max_param_step: float = 0.25, max_backtracks: int = 4, free_steps: int = 0,
                 free_growth: float = 1e6, memory: int = 1, linear: str = "lu", blr_tolerance: float = 0.0,
                 scalar_terms: Callable | None = None, tangent=None):
        if linear not in LINEAR_SOLVERS:
            raise ValueError(f"linear = {linear!r}: not one of {LINEAR_SOLVERS}")
        if not blr_tolerance >= 0.0:
            raise ValueError(f"blr_tolerance = {blr_tolerance!r}: must be >= 0")
        self.linear = linear
        self.u, self.params = u, list(params)
        self.scalar_terms = scalar_terms
        self.m = len(self.params)
        self.comm = u.function_space.mesh.comm
        if (K is None) == (tangent is None):
            raise ValueError("BorderedNewton: give the Jacobian K or a tangent assembler, not both")
        self.tangent = tangent
        self.R, self.K = fem.form(R), None if K is None else fem.form(K)
        self.B = [fem.form(b) for b in B]
        self.C = [fem.form(c) for c in C]
        self.G = [fem.form(g) for g in G]
        self.D = [[None if d is None else fem.form(d) for d in row] for row in D]
        self.A = fpetsc.create_matrix(self.K) if tangent is None else tangent.create_matrix()
        V = u.function_space
        self.b = fpetsc.create_vector(V)
        self.vB = [fpetsc.create_vector(V) for _ in range(self.m)]
        self.vC = [fpetsc.create_vector(V) for _ in range(self.m)]
        self.z = [fpetsc.create_vector(V) for _ in range(self.m + 1)]
        self.du = fpetsc.create_vector(V)
        # lu: the 1 + m right-hand sides solved together (one MatMatSolve: 0.034 s against 0.105 s for four
        # solves at mesh level medium, serial)
        n_loc, n_glob = self.b.getLocalSize(), self.b.getSize()
        self._rhs = PETSc.Mat().createDense(((n_loc, n_glob), (None, self.m + 1)), comm=self.comm)
        self._rhs.setUp()
        self._sol = self._rhs.duplicate()
        self.hook = before_assembly or (lambda: None)
        self.weights = np.ones(self.m) if weights is None else np.asarray(weights, float)
        self.max_param_step = np.broadcast_to(np.asarray(max_param_step, float), (self.m,)).copy()
        self.max_backtracks = max_backtracks
        self.free_steps, self.free_growth, self.memory = int(free_steps), float(free_growth), max(int(memory), 1)
        self.ksp = PETSc.KSP().create(self.comm)
        self.ksp.setOptionsPrefix(prefix)
        opts = PETSc.Options()
        o = {"pc_type": "lu", "pc_factor_mat_solver_type": "mumps", "mat_mumps_icntl_24": 1, "mat_mumps_icntl_14": 200}
        if linear == "lu":
            o["ksp_type"] = "preonly"
        else:
            o.update({"ksp_type": "gmres", "ksp_pc_side": "right", "ksp_norm_type": "unpreconditioned",
                      "ksp_rtol": KRYLOV_RTOL, "ksp_atol": 0.0, "ksp_max_it": KRYLOV_MAX_IT,
                      "ksp_gmres_restart": KRYLOV_MAX_IT, "ksp_error_if_not_converged": 0})
        if blr_tolerance > 0.0:
            o.update({"mat_mumps_icntl_35": 2, "mat_mumps_cntl_7": float(blr_tolerance)})
        for k, v in o.items():
            opts[f"{prefix}{k}"] = v
        self.ksp.setOperators(self.A)
        self.ksp.setFromOptions()
        self._stale = True  # the factors (if any) are not of a tangent of this solve
        #: cumulative wall time (s) by phase: residual (material update + vector assembly),
        #: tangent (matrix and border assembly), factor_solve (LU factorisation and the 1 + m
        #: solves); factorisation is the numeric-factorisation part of factor_solve
        self.timing = {"residual": 0.0, "tangent": 0.0, "factor_solve": 0.0, "factorisation": 0.0}
        #: cumulative counts: residual and tangent assemblies, numeric factorisations, linear
        #: solves (1 + m per iteration) and Krylov iterations (frozen_lu_gmres)
        self.counts = {"residuals": 0, "tangents": 0, "factorisations": 0, "linear_solves": 0, "krylov_iterations": 0}

    # ------------------------------------------------------------------ assembly helpers
    def _vec(self, vec, form):
        with vec.localForm() as bl:
            bl.set(0.0)
        fpetsc.assemble_vector(vec, form)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def scalar(self, form) -> float:
        """The assembled scalar ``form`` summed over all ranks."""
        return self.comm.allreduce(fem.assemble_scalar(form), MPI.SUM)

    def functionals(self) -> np.ndarray:
        """G_i at the current (u, p), the ``scalar_terms`` included (no ``before_assembly``)."""
        g = np.array([self.scalar(f) for f in self.G])
        if self.scalar_terms is not None:
            g = g + self.scalar_terms(np.array([float(c.value) for c in self.params]))[0]
        return g

    def border_matrix(self) -> np.ndarray:
        """D_ij = dG_i/dp_j at the current (u, p), the ``scalar_terms`` included."""
        D = np.array([[0.0 if f is None else self.scalar(f) for f in row] for row in self.D])
        if self.scalar_terms is not None:
            D = D + self.scalar_terms(np.array([float(c.value) for c in self.params]))[1]
        return D

    def residuals(self, targets) -> tuple[float, np.ndarray]:
        """(|R|, G - g) at the current (u, p); runs ``before_assembly`` first."""
        t0 = time.perf_counter()
        self.hook()
        self._vec(self.b, self.R)
        g = self.functionals() - np.asarray(targets, float)
        self.timing["residual"] += time.perf_counter() - t0
        self.counts["residuals"] += 1
        return self.b.norm(), g

    def merit(self, rn, g, mask=None) -> float:
        """The merit ``|R|^2 + sum_i (w_i (G_i - g_i))^2`` of residuals (|R|, G - g); ``mask`` drops equations."""
        w = self.weights if mask is None else self.weights * mask
        return rn**2 + float(np.sum((w * g) ** 2))

    def _apply(self, alpha, dp):
        self.u.x.petsc_vec.axpy(alpha, self.du)
        self.u.x.scatter_forward()
        for c, d in zip(self.params, dp):
            c.value = float(c.value) + alpha * d

    # ------------------------------------------------------------------ solve
    def solve(self, targets, tol_r: float, tol_g: Sequence[float], max_it: int = 40,
              on_singular: Callable | None = None, held: Sequence[int] = (), min_it: int = 0,
              on_iterate: Callable[[], bool] | None = None, iterate_factor: float = 100.0) -> BorderedResult:
        """Newton to ``|R| <= tol_r`` and ``|G_i - g_i| <= tol_g[i]``.

        ``on_singular(j)`` may be given to handle a parameter with a vanishing Schur pivot
        (a condyle out of contact): it returns the step for p_j to take instead.
        ``held``: parameters kept at their values; their equations are not solved (and
        not in the merit), but their Schur rows and columns are still formed, so that
        ``reduced_sensitivity`` can give dG_h/dp_h of the equilibrium reached.
        ``min_it``: Newton steps taken even if the start already meets the tolerances.
        ``on_iterate()``: called at every iterate within ``iterate_factor`` times the tolerances; it may
        change the problem (an augmented-Lagrangian multiplier update inside the Newton loop) and then
        returns True: the residuals are re-evaluated, the merit history restarts and the iterate does
        not count as converged. Convergence needs an iterate at which it returned False.
        """
        tol_g = np.asarray(tol_g, float)
        held = sorted(int(j) for j in held)
        mask = np.ones(self.m)
        mask[held] = 0.0
        act = np.flatnonzero(mask)
        self.last_tangent = None
        rn, g = self.residuals(targets)
        merits = [self.merit(rn, g, mask)]
        if not (np.isfinite(rn) and np.all(np.isfinite(g))):
            return BorderedResult(False, 0, rn, tuple(g), "non-finite residual at start")
        for it in range(1, max_it + 1):
            near = rn <= iterate_factor * tol_r and np.all(np.abs(g[act]) <= iterate_factor * tol_g[act])
            if on_iterate is not None and near and on_iterate():
                rn, g = self.residuals(targets)
                merits = [self.merit(rn, g, mask)]
            elif it > min_it and rn <= tol_r and np.all(np.abs(g[act]) <= tol_g[act]):
                return BorderedResult(True, it - 1, rn, tuple(g), "converged")
            # -- tangent blocks
            t0 = time.perf_counter()
            if self.tangent is None:
                self.A.zeroEntries()
                fpetsc.assemble_matrix(self.A, self.K)
                self.A.assemble()
            else:
                self.tangent.assemble(self.A)
            for v, f in zip(self.vB, self.B):
                self._vec(v, f)
            for v, f in zip(self.vC, self.C):
                self._vec(v, f)
            D = self.border_matrix()
            # -- one factorisation (or the frozen one), 1 + m solves
            t1 = time.perf_counter()
            self.timing["tangent"] += t1 - t0
            self.counts["tangents"] += 1
            if it == 1 or self.linear == "lu":
                self._stale = True  # lu: every iteration; frozen_lu_gmres: each solve's first
            ok = self._solve_all([self.b, *self.vB], self.z)
            self.timing["factor_solve"] += time.perf_counter() - t1
            if not ok:
                return BorderedResult(False, it, rn, tuple(g), f"LU failed ({self.ksp.getConvergedReason()})")
            # -- Schur complement S = D + C Z, rhs = -(G - g) - C z0
            S = D.copy()
            rhs = -g.copy()
            for i in range(self.m):
                rhs[i] -= self.vC[i].dot(self.z[0])
                for j in range(self.m):
                    S[i, j] += self.vC[i].dot(self.z[j + 1])
            self.last_tangent = S.copy()
            dp = np.zeros(self.m)
            live = _live_pivots(S)
            live[held] = False
            if not np.all(live[act]) and on_singular is None:
                return BorderedResult(False, it, rn, tuple(g), "singular border (parameter without effect)")
            idx = np.flatnonzero(live)
            if idx.size:
                try:
                    dp[idx] = np.linalg.solve(S[np.ix_(idx, idx)], rhs[idx])
                except np.linalg.LinAlgError:
                    return BorderedResult(False, it, rn, tuple(g), "singular Schur complement")
            for j in np.flatnonzero(~live[act]):
                dp[act[j]] = on_singular(act[j])
            over = np.abs(dp) / self.max_param_step
            if over.max(initial=0.0) > 1.0:
                dp /= over.max()
            # du = z0 + Z dp
            self.z[0].copy(self.du)
            for j in range(self.m):
                self.du.axpy(dp[j], self.z[j + 1])
            # -- backtracking on the merit function
            ref = max(merits[-self.memory:])
            free = it <= self.free_steps
            alpha, applied = 1.0, 0.0
            for k in range(self.max_backtracks + 1):
                self._apply(alpha - applied, dp)
                applied = alpha
                rn_t, g_t = self.residuals(targets)
                ok = np.isfinite(rn_t) and np.all(np.isfinite(g_t))
                m_t = self.merit(rn_t, g_t, mask) if ok else np.inf
                if ok and (m_t <= (1 - 1e-4 * alpha) * ref or (free and k == 0 and m_t <= self.free_growth * ref)):
                    break
                if k < self.max_backtracks:
                    alpha *= 0.5
            if not (np.isfinite(rn_t) and np.all(np.isfinite(g_t))):
                return BorderedResult(False, it, rn_t, tuple(g_t), "non-finite residual")
            rn, g = rn_t, g_t
            merits.append(m_t)
        ok = rn <= tol_r and np.all(np.abs(g[act]) <= tol_g[act])
        return BorderedResult(bool(ok), max_it, rn, tuple(g), "converged" if ok else "max iterations")

    def _factorise(self) -> None:
        """Numeric MUMPS factorisation of the current ``A`` (the symbolic analysis is kept)."""
        t = time.perf_counter()
        self.ksp.getPC().setReusePreconditioner(False)
        self.ksp.setOperators(self.A)
        self.ksp.setUp()
        self.ksp.getPC().setReusePreconditioner(self.linear != "lu")
        self.timing["factorisation"] += time.perf_counter() - t
        self.counts["factorisations"] += 1
        self._stale = False

    def _solve_all(self, rhs: list, x: list) -> bool:
        """x_k = -K^-1 rhs_k for all k (z0 from R, Z_j from B_j); False when a solve failed.

        lu: one MatMatSolve with the MUMPS factors of the current K; frozen_lu_gmres: one GMRES per rhs."""
        if self.linear != "lu":
            for r, xk in zip(rhs, x):
                r.scale(-1.0)
                ok = self._linear_solve(r, xk)
                r.scale(-1.0)
                if not ok:
                    return False
            return True
        if self._stale:
            self._factorise()
        if self.ksp.getPC().getFailedReason() != 0:
            return False
        B = self._rhs.getDenseArray(readonly=False)
        for k, r in enumerate(rhs):
            B[:, k] = -r.getArray(readonly=True)
        self.ksp.matSolve(self._rhs, self._sol)
        X = self._sol.getDenseArray(readonly=True)
        self.counts["linear_solves"] += len(rhs)
        if not np.all(np.isfinite(X)):
            return False
        for k, xk in enumerate(x[: len(rhs)]):
            xk.getArray()[:] = X[:, k]
        return True

    def _linear_solve(self, rhs, x) -> bool:
        """x = K^-1 rhs by frozen-LU GMRES; False on failure (lu: ``_solve_all`` solves all at once)."""
        if self._stale:
            self._factorise()
        for attempt in range(2):
            self.ksp.solve(rhs, x)
            self.counts["linear_solves"] += 1
            n = self.ksp.getIterationNumber()
            self.counts["krylov_iterations"] += n
            if self.ksp.getConvergedReason() > 0:
                if n > KRYLOV_REFACTOR_IT:
                    self._stale = True  # refactorise before the next solve
                return True
            if attempt == 0:
                self._factorise()  # the frozen factors no longer precondition K: refresh and repeat
        return False

    def reduced_sensitivity(self, held: Sequence[int]):
        """Derivatives of the held equations and of the free unknowns along the equilibrium path.

        With the Schur matrix S = D + C Z of the last tangent (unknowns a free, h held), the
        equilibrium (R = 0, G_a = g_a) moves with p_h as dp_a/dp_h = -S_aa^-1 S_ah and
        du/dp_h = Z_h + Z_a dp_a/dp_h, and the held equations change by
        dG_h/dp_h = S_hh - S_ha S_aa^-1 S_ah (the implicit-function derivative).

        Returns (dG_h/dp_h as an (h, h) array, dp_a/dp_h as an (a, h) array), or None when
        no tangent was formed in the last ``solve``. ``self.z[1 + j]`` holds Z_j until the
        next ``solve``.
        """
        S = getattr(self, "last_tangent", None)
        if S is None:
            return None
        h = sorted(int(j) for j in held)
        a = [j for j in range(self.m) if j not in h]
        dpa = np.zeros((len(a), len(h)))
        pivots = _live_pivots(S)
        live = [k for k, j in enumerate(a) if pivots[j]]
        if live:  # a free unknown without effect (a condyle out of contact) does not move
            al = [a[k] for k in live]
            try:
                dpa[live] = -np.linalg.solve(S[np.ix_(al, al)], S[np.ix_(al, h)])
            except np.linalg.LinAlgError:
                return None
        return S[np.ix_(h, h)] + S[np.ix_(h, a)] @ dpa, dpa

    def add_sensitivity_step(self, held: Sequence[int], dph: Sequence[float]) -> bool:
        """Move (u, p) along the equilibrium path of the last tangent by ``dph`` of the held unknowns.

        u += (Z_h + Z_a dp_a/dp_h) dp_h and p_a += dp_a/dp_h dp_h, p_h += dp_h (the tangent
        predictor of a continuation in p_h). Returns False (nothing changed) without a tangent.
        """
        sens = self.reduced_sensitivity(held)
        if sens is None:
            return False
        h = sorted(int(j) for j in held)
        a = [j for j in range(self.m) if j not in h]
        dph = np.asarray(dph, float)
        dpa = sens[1] @ dph
        self.du.set(0.0)
        for k, j in enumerate(h):
            self.du.axpy(dph[k], self.z[j + 1])
        for k, j in enumerate(a):
            self.du.axpy(dpa[k], self.z[j + 1])
        self.u.x.petsc_vec.axpy(1.0, self.du)
        self.u.x.scatter_forward()
        for k, j in enumerate(h):
            self.params[j].value = float(self.params[j].value) + dph[k]
        for k, j in enumerate(a):
            self.params[j].value = float(self.params[j].value) + dpa[k]
        return True

    def petsc_objects(self) -> list:
        """The PETSc objects this solver created: the KSP (its PC holds the MUMPS factors), the tangent
        matrix and the work vectors."""
        return [self.ksp, self.A, self.b, *self.vB, *self.vC, *self.z, self.du, self._rhs, self._sol]

    def destroy(self) -> None:
        """Free the PETSc objects of ``petsc_objects`` now (collective: every rank of the mesh calls it).

        Left to Python's collector, an object on a communicator of more than one rank is not freed:
        petsc4py hands it to PETSc's delayed-destroy garbage (``PetscObjectDelayedDestroy``), which only a
        collective ``PETSc.garbage_cleanup`` on that communicator empties. Each gait run's KSP with its
        MUMPS factors, tangent and vectors then stayed in memory to the end of the process (issue 13: +0.1 GiB
        per worn-geometry update of ``tkrwear predict`` at mesh level medium on 2 ranks). The solver is
        unusable afterwards; a second call does nothing.
        """
        for o in self.petsc_objects():
            o.destroy()
        if self.tangent is not None:
            self.tangent.destroy()


def _live_pivots(S: np.ndarray) -> np.ndarray:
    """Which unknowns of the Schur matrix S have an effect (a non-vanishing diagonal pivot)."""
    return np.abs(np.diag(S)) > 1e-12 * max(np.abs(S).max(initial=0.0), 1e-300)


def decreasing_root_step(x: float, f: float, dfdx: float | None, below, above, max_step: float) -> float:
    """Next iterate of a bracketed Newton for f(x) = 0 with f non-increasing in x.

    ``below`` is the largest evaluated x with f > 0 (the root lies to its right), ``above``
    the smallest with f < 0 (the root lies to its left), each as ``(x, f)`` or None. The
    Newton point x - f / f' is taken when f' < 0 and the point lies inside the bracket
    (or within ``max_step`` of x while one side is open). Otherwise: with both sides known,
    the regula-falsi point kept at least 10 % of the bracket away from either end (the
    bracket shrinks by at least 10 % per step); with one side open, a step of
    ``max_step`` towards the root.
    """
    toward = 1.0 if f > 0 else -1.0
    newton = x - f / dfdx if dfdx is not None and np.isfinite(dfdx) and dfdx < 0.0 else None
    if below is not None and above is not None:
        lo, hi = below[0], above[0]
        if newton is not None and lo < newton < hi:
            return float(newton)
        rf = lo - below[1] * (hi - lo) / (above[1] - below[1])
        return float(np.clip(rf, lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)))
    if newton is None:
        return float(x + toward * max_step)
    return float(x + np.clip(newton - x, -max_step, max_step))
