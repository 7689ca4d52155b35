"""Newton starts of a (sub)step of the knee gait model: geometric, force, secant and cycle predictors."""

from __future__ import annotations

import numpy as np

from tkrwear_cli.fem.knee.kinematics import Kinematics


class Predictors:
    """The predictors of ``KneeGaitModel`` (a mixin): set (u, depths, ML position) before a Newton.

    They read the committed state (``u_old``, ``par``, ``kin``, ``u_prev``, ``par_prev``, ``hint``)
    and write the start into ``u`` and ``c_par``; ``predict`` chooses among them.
    """

    def predict_depths(self, kin: Kinematics, min_pen: float = 2e-3):
        """Depths for the new pose keeping each condyle's deepest penetration (geometric predictor)."""
        un = self._sample(self.s_art, self.u)
        new = None
        if self.comm.rank == 0:
            X = self.s_art.points_mm + un
            new = []
            for j, cond in enumerate(self.condyles):
                side = (X[:, 0] > 0) if j == 0 else (X[:, 0] <= 0)
                g_old = cond.gap_np(X[side], *self.pose(self.kin, j))[0].min()
                g_new = cond.gap_np(X[side], *self.pose(kin, j))[0].min()
                pen = max(-g_old, min_pen)
                new.append(self.par[j] + g_new + pen)
        new = self.comm.bcast(new, root=0)
        for c, d in zip(self.c_depth, new):
            c.value = d

    def match_force_depths(self, kin: Kinematics, max_it: int = 25) -> bool:
        """Depths (and, with free ML, the ML position) that meet the border equations with u held.

        Newton on the border unknowns alone with D = dG/dp (surface functionals only, no
        cell work): G1 = F, G2 = 0, with free ML G3 = 0 and under force control the AP / IE balance. The penalty force at the held
        deformed surface then carries the new load over a realistic patch, so the first full
        Newton step is not a point-load step. Starts from the geometric predictor; a condyle
        without force is lowered to its first contact. Returns whether the equations were
        met to 1e-3 F (G2: 2e-2 F).
        """
        sol = self.solver
        m = sol.m
        tgt = np.asarray(self._targets(kin))
        F = max(kin.axial_force_n, 100.0)
        tol = np.array([[1e-3, 2e-2, 1e-3, 1e-3, 2e-2][i] for i in self.idx]) * F
        cap = np.array([[0.05, 0.05, 0.1, 0.1, 0.005][i] for i in self.idx])
        for _ in range(max_it):
            g = sol.functionals() - tgt
            if np.all(np.abs(g) <= tol):
                return True
            D = sol.border_matrix()
            live = np.abs(np.diag(D)) > 1e-9 * max(np.abs(D).max(initial=0.0), 1e-300)
            dp = np.zeros(m)
            if live.all():
                try:
                    dp = np.linalg.solve(D, -g)
                except np.linalg.LinAlgError:
                    return False
            else:
                for j in range(2):
                    dp[j] = -g[0] / D[0, j] / 2 if live[j] else 0.005
            dp = np.clip(dp, -cap, cap)
            for c, d in zip(sol.params, dp):
                c.value = float(c.value) + float(d)
        return False

    def extrapolate(self, step_len: float) -> bool:
        """Secant predictor: u and depths continued along the last committed step.

        u* = u_n + r (u_n - u_(n-1)), d* = d_n + r (d_n - d_(n-1)), r = min(step_len / last, 1).
        Returns False (and changes nothing) when there is no last step to continue.
        """
        if self._step_len is None or self.par_prev is None:
            return False
        r = min(step_len / self._step_len, 1.0)
        self.u.x.array[:] = self.u_old.x.array + r * (self.u_old.x.array - self.u_prev.x.array)
        for c, d, d0 in zip(self.c_par, self.par, self.par_prev):
            c.value = d + r * (d - d0)
        return True

    def apply_hint(self, step_len: float) -> bool:
        """Cycle predictor: the same frame's increment of the previous cycle, ``self.hint``.

        u* = u_n + r du_prev, d* = d_n + r dd_prev with r the fraction of the frame.
        """
        if self.hint is None:
            return False
        du, dd = self.hint
        self.u.x.array[:] = self.u_old.x.array + step_len * du
        for c, d, inc in zip(self.c_par, self.par, dd):
            c.value = d + step_len * inc
        return True

    def predict(self, kin: Kinematics, step_len: float | None) -> str:
        """Start the Newton from the best of the predictors (smallest merit of the residuals).

        Candidates: ``geometric`` (each condyle keeps its deepest penetration, u unchanged),
        ``secant`` (the last step continued) and ``cycle`` (the previous cycle's increment
        of this frame). Returns the name of the one taken. With free ML and a ``cycle`` candidate
        from this geometry's previous cycle (``hint_preferred``; not a warm start's first cycle)
        that one is taken without evaluating the others when its residuals are finite: it is the
        only one that knows the frame's deformation increment (with ML held it cost more
        iterations: docs/knee_gait.md). ``self.start_residuals`` keeps the taken start's
        (|R|, G - g) when known.
        """
        self.start_residuals = None
        if (self.cfg.solver.prefer_cycle_predictor and self.ml_free and self.hint_preferred
                and step_len is not None and self.apply_hint(step_len)):
            rn, g = self.solver.residuals(self._targets(kin))
            if np.isfinite(self.solver.merit(rn, g)):
                self.start_residuals = (rn, g)
                return "cycle"
        cands = {}
        for name, setter in (("secant", self.extrapolate), ("cycle", self.apply_hint)):
            if step_len is not None and setter(step_len):
                cands[name] = (self.u.x.array.copy(), [float(c.value) for c in self.c_par])
        self.u.x.array[:] = self.u_old.x.array
        # the geometric and force starts keep the ML position of the last candidate set above: the cycle
        # predictor's (a warm start's first cycle: the previous geometry's ML increment of this frame), else the
        # secant's extrapolation. Resetting it to the committed one cost 16.2 against 12.0 Newton iterations per
        # frame in a J2 first cycle at h 2.5 mm; the secant's instead of the cycle's cost 591 against 552 in the
        # first cycles of two worn updates (24 frames; docs/knee_gait.md)
        self.predict_depths(kin)
        cands["geometric"] = (self.u.x.array.copy(), [float(c.value) for c in self.c_par])
        if self.match_force_depths(kin):
            cands["force"] = (self.u.x.array.copy(), [float(c.value) for c in self.c_par])
        if len(cands) == 1:
            return "geometric"
        best, best_m = None, np.inf
        for name, (ua, dd) in cands.items():
            self.u.x.array[:] = ua
            for c, d in zip(self.c_par, dd):
                c.value = d
            rn, g = self.solver.residuals(self._targets(kin))
            m = self.solver.merit(rn, g)
            if np.isfinite(m) and m < best_m:
                best, best_m = name, m
        ua, dd = cands[best or "geometric"]
        self.u.x.array[:] = ua
        for c, d in zip(self.c_par, dd):
            c.value = d
        return best or "geometric"
