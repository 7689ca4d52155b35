"""The femur's free ML position: a bracketed Newton on the ML force G3(t_x) = 0 around the bordered Newton."""

from __future__ import annotations

import numpy as np

from tkrwear_cli.fem.bordered import BorderedResult, decreasing_root_step
from tkrwear_cli.fem.knee.kinematics import Kinematics

ML_TOL = 5e-6  #: |G3| <= ML_TOL x F: the femur's ML force equilibrium (free ML)
ML_MAX_EVALUATIONS = 25  #: equilibrium solves per (sub)step in the search for the ML position
ML_SEARCH_TOL = 1e-3  #: x F: equilibrium tolerance of the ML search's evaluations while |G3| > ML_NEAR x F
ML_NEAR = 1e-2  #: x F: below this |G3|, the joint Newton on all unknowns finishes the ML search
ML_SEARCH_MAX_IT = 15  #: Newton iterations of one ML search evaluation before it retreats
ML_MAX_RETREATS = 3  #: failed ML search evaluations (each retreats halfway) before the step is cut back
#: x F: a held evaluation stalled below this |R| (and near the ML root) goes to the joint Newton. Worn update,
#: J2, h 2.5 mm: stalled at 1.7e-3 F (frame 8) the joint Newton finished in 5; at 7e-3 F (frame 5) it failed
#: in 8 (docs/knee_gait.md, session 7)
ML_STALL_R = 3e-3
ML_FINISH_MAX_IT = 8  #: iterations of the joint Newton on (u, depths, t_x) that finishes the ML search
#: further ML_FINISH_MAX_IT of the joint Newton when it reached its cap converging: within the evaluations' loose
#: tolerances (ML_SEARCH_TOL x F) and with |R| below where that stretch began. Medium mesh, cycle 1: frames 18 and 25
#: stopped at |R| 0.52 and 0.09 N (tolerance 1.6 / 1.7e-3 N, the other equations met); the fallback to the nested
#: search then took 33 and 11 more iterations where 2 finished (docs/knee_gait.md, session 8)
ML_FINISH_EXTENSIONS = 2
#: largest ML move (mm) of one evaluation while the root is not bracketed. At the 167.6 N swing frames
#: the held evaluations' tangent dG3/dt_x (-30 ... -40 N/mm) is 3-5x softer than the secant slopes
#: (-90 ... -200 N/mm), so the first step overshot the root by up to 0.3 mm; J2 first cycle at
#: h 2.5 mm (docs/knee_gait.md, session 6): 0.5 mm 584 Newton iterations, 0.2: 542, 0.15: 535,
#: 0.1: 526, 0.075: 507, 0.05: 550 with a cut-back; the loaded frames' steps stay below 0.05 mm
ML_MAX_STEP_MM = 0.1


def _stalled_near_root(br: BorderedResult, F: float) -> bool:
    """Whether a held evaluation that did not converge ended with finite residuals, |G3| <= ML_NEAR x F and
    |R| <= ML_STALL_R x F: close enough for the joint Newton (``FreeMLSearch._solve_free_ml``). (Also at
    |G3| <= ML_SEARCH_TOL x F up to |R| 1e-2 F, tried in session 8: medium mesh, cycle 1, frame 9 stalled at
    |R| 3.7e-3 F with G3 -0.12 N; the joint Newton from there stalled too, at |R| 7.1 N: 59 against 51 iterations.)"""
    g3, rn = float(br.g_residuals[2]), float(br.residual_norm)
    return br.reason == "max iterations" and abs(g3) <= ML_NEAR * F and rn <= ML_STALL_R * F


class FreeMLSearch:
    """The free-ML equilibrium of ``KneeGaitModel`` (a mixin; ``gait.femur_ml = "free"``).

    Uses the model's ``solver`` (t_x = ``c_par[2]`` is its third unknown), the committed ``par``,
    the start of ``predict`` (``last_predictor``, ``start_residuals``) and keeps the last slope
    dG3/dt_x in ``_k_ml``.
    """

    def _solve_free_ml(self, kin: Kinematics, tols: dict, F: float, extra_held=()):
        """Equilibrium with the femur's ML position t_x found by a bracketed Newton on G3(t_x) = 0.

        Each evaluation is the bordered Newton on (u, d_m, d_l) with t_x held; its last
        tangent gives dG3/dt_x along the equilibrium path (``reduced_sensitivity``) and the
        tangent predictor of the next evaluation (``add_sensitivity_step``). G3 does not increase
        with t_x (the dish and friction push a displaced femur back), so each evaluation's sign
        bounds the root on one side (``decreasing_root_step``).
        ``tols["max_it"]`` bounds the Newton iterations of all evaluations together. The search's
        evaluations are solved to ``ML_SEARCH_TOL`` x F until |G3| <= ML_NEAR x F;
        from there one Newton on all unknowns (t_x free) finishes to the full tolerances, or, if
        it fails within ``ML_FINISH_MAX_IT`` iterations (extended by as many, up to
        ``ML_FINISH_EXTENSIONS`` times, while it is within the loose tolerances and its |R| falls), the
        search goes on with evaluations to the full tolerances. An evaluation that fails retreats halfway
        to the last equilibrium found; one that stalls (``max iterations``) near the root
        (``_stalled_near_root``) goes to the joint Newton first (once per (sub)step; if that fails, it retreats). A start from the cycle
        predictor (a preconditioned cycle) whose ML force is already
        within ML_NEAR x F goes to the joint Newton directly. (Solving t_x in the same Newton as u
        oscillated at the 168-372 N swing frames: docs/knee_gait.md.)
        ``extra_held``: further solver unknowns held throughout (force control: the femur's AP / IE,
        :mod:`~tkrwear_cli.fem.knee.force_search`); their equations are not solved here.
        """
        sol, held, tgt = self.solver, sorted([2, *extra_held]), self._targets(kin)
        keep = list(extra_held)  # held by the caller also in the joint Newton (force control: AP / IE)
        tol, budget = tols["tol_g"][2], tols["max_it"]
        loose = {**tols, "tol_r": ML_SEARCH_TOL * F, "tol_g": [ML_SEARCH_TOL * F] * sol.m}
        total = 0

        def newton(opts, cap=None, **kw):  # one bordered Newton within the (sub)step's iteration budget
            nonlocal total
            left = budget - total
            if left <= 0:
                return BorderedResult(False, 0, float("nan"), (float("nan"),) * sol.m, "iteration budget spent")
            r = sol.solve(tgt, **{**opts, "max_it": min(cap or left, left)}, **kw)
            total += r.iterations
            return r

        def restore(state):
            self.u.x.array[:] = state[0]
            for c, v in zip(self.c_par, state[1]):
                c.value = v

        def done(r):
            return BorderedResult(True, total, r.residual_norm, r.g_residuals, "converged")

        free = [i for i in range(sol.m) if i not in keep]

        def finish():  # the joint Newton; on at its cap while converging (ML_FINISH_EXTENSIONS)
            fin = newton(tols, ML_FINISH_MAX_IT, held=keep)
            start_rn = np.inf
            for _ in range(ML_FINISH_EXTENSIONS):
                rn, g = float(fin.residual_norm), np.abs(np.asarray(fin.g_residuals, float)[free])
                if fin.converged or fin.reason != "max iterations" or not (
                        rn <= ML_SEARCH_TOL * F and np.all(g <= ML_SEARCH_TOL * F) and rn < start_rn):
                    break
                start_rn = rn
                fin = newton(tols, ML_FINISH_MAX_IT, held=keep)
            return fin

        good = (self.u.x.array.copy(), [float(c.value) for c in self.c_par], float(self.par[2]))
        g0 = self.start_residuals[1] if self.start_residuals is not None else sol.residuals(tgt)[1]
        if self.last_predictor == "cycle" and abs(g0[2]) <= ML_NEAR * F:
            # a preconditioned cycle's start is close already: the joint Newton alone
            fin = finish()
            if fin.converged:
                return done(fin)
            restore(good)
        near, below, above, retreats, stall_tried = False, None, None, 0, False
        br = newton(loose, ML_SEARCH_MAX_IT, held=held, min_it=1 if self._k_ml is None else 0)
        for _ in range(ML_MAX_EVALUATIONS):
            x = float(self.c_par[2].value)
            if not (br.converged or near or stall_tried) and total < budget and _stalled_near_root(br, F):
                # a held evaluation that stalls with the ML force already near the root: the field creeps (the
                # held femur pressed on the dish flank), the joint Newton on all unknowns finishes from there;
                # if it fails, the evaluation retreats as below
                stall_tried = True
                fin = finish()
                if fin.converged:
                    return done(fin)
            if not br.converged:
                if near or retreats >= ML_MAX_RETREATS or total >= budget:
                    break
                # retreat: halfway back to the last equilibrium found (or the committed ML position)
                retreats += 1
                restore(good)
                self.c_par[2].value = 0.5 * (x + good[2])
                br = newton(loose, ML_SEARCH_MAX_IT, held=held)
                continue
            f = float(br.g_residuals[2])
            good = (self.u.x.array.copy(), [float(c.value) for c in self.c_par], x)
            sens = sol.reduced_sensitivity(held)
            if sens is not None:
                self._k_ml = float(sens[0][0, 0])  # held[0] = 2: t_x
            if not near and abs(f) <= ML_NEAR * F:
                near = True
                # close to the root the ML response is smooth: one Newton on all unknowns finishes
                fin = finish()
                if fin.converged:
                    return done(fin)
                restore(good)
                br = newton(tols, held=held)  # else: the nested search, to the full tolerances
                continue
            if near and abs(f) <= tol:
                return done(br)
            if f > 0 and (below is None or x > below[0]):
                below = (x, f)
            if f < 0 and (above is None or x < above[0]):
                above = (x, f)
            x_new = decreasing_root_step(x, f, self._k_ml, below, above, ML_MAX_STEP_MM)
            if not (sens is not None and sol.add_sensitivity_step(held, [x_new - x] + [0.0] * len(keep))):
                self.c_par[2].value = x_new
            br = newton(tols, held=held) if near else newton(loose, ML_SEARCH_MAX_IT, held=held)
        else:
            return BorderedResult(False, total, br.residual_norm, br.g_residuals, "ML position not found")
        return BorderedResult(False, total, br.residual_norm, br.g_residuals, br.reason)
