"""ISO 14243-1 force control: the femur's AP / IE equilibrium as an outer Newton around the held solve."""

from __future__ import annotations

import numpy as np

from tkrwear_cli.fem.bordered import BorderedResult
from tkrwear_cli.fem.knee.kinematics import Kinematics

FC_MAX_OUTER = 20  #: outer AP / IE Newton steps per (sub)step before it is cut back
FC_MAX_HALVINGS = 4  #: halvings of one outer step without decrease before the (sub)step is cut back
#: largest outer step of the femur's AP translation (mm) and IE rotation (rad; 0.05 rad = 2.9 deg); measured on a
#: swing sequence (tests: 800 -> 372 -> 168 N, AP -2.1 -> +2.6 mm): 34 + 60 + 147 Newton iterations, against
#: 37 + 127 + 188 with (0.5, 0.02) and 34 + 165 + 197 with (4, 0.1)
FC_MAX_STEP = np.array([2.0, 0.05])


class ForceControlSearch:
    """The AP / IE equilibrium of ``KneeGaitModel`` under force control (a mixin; ``gait.waveform = "iso14243_1"``).

    Uses the model's ``solver`` (the femur's t_y and psi are its unknowns ``idx.index(3)``, ``idx.index(4)``) and
    ``_solve_held`` (the equilibrium of the other unknowns with some held, free ML included).
    """

    def _solve_force(self, kin: Kinematics, tols: dict, F: float) -> BorderedResult:
        """Equilibrium with the AP force and IE torque balanced (G4 = -F_AP, G5 = -T_IE, restraint included).

        Each outer step solves the other equations with (t_y, psi) held (``_solve_held``: the
        displacement-controlled problem, robust), takes the reduced 2 x 2 derivative
        S_r = dG_h/dp_h of the AP / IE balance along that equilibrium path from the last tangent
        (``BorderedNewton.reduced_sensitivity``: exact B, C, D and the restraint slope) and moves
        (t_y, psi) by the Newton step -S_r^-1 (G_h - g_h), bounded by ``FC_MAX_STEP``, with the tangent
        predictor of u and the free unknowns (``add_sensitivity_step``). A step that does not decrease
        sum_h (G_h - g_h)^2 / tol_h^2 (or whose held solve fails) is halved from the last accepted point
        (held values set directly, no predictor), at most ``FC_MAX_HALVINGS`` times before the (sub)step is cut
        back. The balance softens as the
        articular contact goes from stick to slip (the regularised Coulomb law), so Newton steps from the
        stiffer stuck state undershoot and approach the root from one side. (Solving t_y and psi in the same
        Newton as u took 60-190 iterations and cut-backs per frame on the coarse AMK, and failed on an
        unloading frame: the joint steps jump between stick and slip.)
        """
        sol = self.solver
        h = [self.idx.index(3), self.idx.index(4)]
        tol_h = np.asarray(tols["tol_g"], float)[h]
        total, r, good, alpha, step = 0, None, None, 1.0, None
        for _ in range(FC_MAX_OUTER):
            r = self._solve_held(kin, tols, F, h)
            total += r.iterations
            g_h = np.asarray(r.g_residuals, float)[h]
            merit = float(np.sum((g_h / tol_h) ** 2)) if r.converged else np.inf
            if good is not None and not merit < (1.0 - 1e-4 * alpha) * good[3]:
                # no decrease: back to the last accepted point, half the step (held values set directly)
                if alpha <= 0.5 ** FC_MAX_HALVINGS:
                    return BorderedResult(False, total, r.residual_norm, r.g_residuals,
                                          f"AP/IE step halved {FC_MAX_HALVINGS} times without decrease")
                alpha *= 0.5
                self._restore_state(good)
                for j, v in zip(h, good[2] + alpha * step):
                    sol.params[j].value = float(v)
                continue
            if not r.converged:
                return BorderedResult(False, total, r.residual_norm, r.g_residuals, f"AP/IE held: {r.reason}")
            if np.all(np.abs(g_h) <= tol_h):
                return BorderedResult(True, total, r.residual_norm, r.g_residuals, "converged")
            sens = sol.reduced_sensitivity(h)
            if sens is None:  # converged at its start: form the tangent there
                total += sol.solve(self._targets(kin), **{**tols, "max_it": 1}, held=h, min_it=1).iterations
                sens = sol.reduced_sensitivity(h)
            try:
                step = np.linalg.solve(sens[0], -g_h)
            except (np.linalg.LinAlgError, TypeError):
                return BorderedResult(False, total, r.residual_norm, r.g_residuals, "singular AP/IE tangent")
            over = np.max(np.abs(step) / FC_MAX_STEP)
            if over > 1.0:
                step = step / over
            good = (self.u.x.array.copy(), [float(c.value) for c in self.c_par],
                    np.array([float(sol.params[j].value) for j in h]), merit)
            alpha = 1.0
            sol.add_sensitivity_step(h, step)
        return BorderedResult(False, total, r.residual_norm, r.g_residuals,
                              f"AP/IE balance not reached in {FC_MAX_OUTER} outer steps")

    def _restore_state(self, state):
        """Set (u, c_par) to a state saved by ``_solve_force``."""
        self.u.x.array[:] = state[0]
        for c, v in zip(self.c_par, state[1]):
            c.value = v
