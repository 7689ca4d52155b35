"""ISO 14243-1 force control: the femur's AP / IE equilibrium as an outer secant Newton around the held solve."""

from __future__ import annotations

import numpy as np

from tkrwear_cli.fem.bordered import BorderedResult
from tkrwear_cli.fem.knee.kinematics import Kinematics
from tkrwear_cli.fem.knee.rigid_guide import GUIDE_BOUND, RigidGuide

FC_MAX_OUTER = 24  #: held solves (outer AP / IE evaluations) per (sub)step before it is cut back
FC_MAX_REJECTIONS = 6  #: consecutive rejected outer trials (each shrinks the step) before the (sub)step is cut back
#: largest outer step of the femur's AP translation (mm) and IE rotation (rad; 0.05 rad = 2.9 deg); measured on a
#: swing sequence (tests: 800 -> 372 -> 168 N, AP -2.1 -> +2.6 mm): 34 + 60 + 147 Newton iterations, against
#: 37 + 127 + 188 with (0.5, 0.02) and 34 + 165 + 197 with (4, 0.1) (with the exact-tangent outer Newton)
FC_MAX_STEP = np.array([2.0, 0.05])


def broyden_update(J: np.ndarray, dx: np.ndarray, dg: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Good Broyden update of the 2 x 2 outer Jacobian with the secant pair (dx, dg).

    J+ = J + (dg - J dx) (W dx)^T / (dx^T W dx), W = diag(scale^-2) (``scale`` the unknowns' units:
    mm and rad): J+ dx = dg exactly, and J+ v = J v for every v W-orthogonal to dx.
    """
    w = dx / scale**2
    den = float(dx @ w)
    if not den > 0.0:
        return J
    return J + np.outer(dg - J @ dx, w) / den


class ForceControlSearch:
    """The AP / IE equilibrium of ``KneeGaitModel`` under force control (a mixin; ``gait.waveform = "iso14243_1"``).

    Uses the model's ``solver`` (the femur's t_y and psi are its unknowns ``idx.index(3)``, ``idx.index(4)``) and
    ``_solve_held`` (the equilibrium of the other unknowns with some held, free ML included). ``fc_trace`` holds the
    last (sub)step's outer evaluations: (t_y mm, psi rad, G4 - g4 N, G5 - g5 N mm, Newton iterations, converged,
    accepted).
    """

    def _solve_force(self, kin: Kinematics, tols: dict, F: float) -> BorderedResult:
        """Equilibrium with the AP force and IE torque balanced (G4 = -F_AP, G5 = -T_IE, restraint included).

        Each outer evaluation solves the other equations with x = (t_y, psi) held (``_solve_held``: the
        displacement-controlled problem, robust) and gives the balance residual g(x) = (G4 - g4, G5 - g5).
        Start and bound: the rigid-body fast path's solution of the same (sub)step (``RigidGuide.solve``,
        ``fc_reference``) is the start, and every trial is kept within ``GUIDE_BOUND`` of it
        (:meth:`_guide_box`); a root beyond it stops the search (the (sub)step is cut back), so a coarse frame
        step cannot land on a far branch of the equilibrium. Without a guide solution: the predictor's start,
        unbounded. The outer iteration is a secant (Broyden) Newton with a trust region: J starts as the
        exact reduced derivative dG_h/dp_h along the equilibrium path at the first point
        (``BorderedNewton.reduced_sensitivity``: exact B, C, D and the restraint slope) and takes a Broyden
        update (:func:`broyden_update`) from every converged evaluation, accepted or not; a non-restoring J is
        replaced by :meth:`_restoring`; the step -J^-1 g is scaled to at most rho ``FC_MAX_STEP``. A trial is
        accepted when it decreases sum_h g_h^2 / tol_h^2; accepted steps move (u, free unknowns) by the
        tangent predictor (``add_sensitivity_step``) and double rho (at most 1); a rejected trial restores
        the last accepted point and halves rho below its step. Why: the regularised Coulomb friction makes g
        nearly piecewise linear with steep stick segments, and the exact tangent of a sliding state was 9-20
        times softer than the secant through the root (measured: J2 insert, 168 N swing frame at 83 % of the
        12-frame cycle, coarse AMK), so Newton steps on the exact tangent overshot and halving along them
        stalled ("halved 4 times without decrease" after 4 cut-backs); the secant learns the stick stiffness
        from the rejected trial.
        """
        sol = self.solver
        h = [self.idx.index(3), self.idx.index(4)]
        tol_h = np.asarray(tols["tol_g"], float)[h]
        total, r, good, step, J, rho, rejections = 0, None, None, None, None, 1.0, 0
        self.fc_trace = []
        box = self._guide_box(kin)
        if self.fc_reference is not None:  # the outer search starts at the fast path's solution
            for j, v in zip(h, RigidGuide.femur_unknowns(self.fc_reference)):
                sol.params[j].value = float(v)
        for _ in range(FC_MAX_OUTER):
            r = self._solve_held(kin, tols, F, h)
            total += r.iterations
            x = np.array([float(sol.params[j].value) for j in h])
            g_h = np.asarray(r.g_residuals, float)[h]
            merit = float(np.sum((g_h / tol_h) ** 2)) if r.converged else np.inf
            accepted = good is None or merit < (1.0 - 1e-4) * good[3]
            self.fc_trace.append((float(x[0]), float(x[1]), float(g_h[0]), float(g_h[1]), r.iterations,
                                  bool(r.converged), bool(accepted and r.converged)))
            if good is not None and r.converged:
                J = broyden_update(J, x - good[2], g_h - good[4], FC_MAX_STEP)
            if not accepted:
                rejections += 1
                if rejections > FC_MAX_REJECTIONS:
                    return BorderedResult(False, total, r.residual_norm, r.g_residuals,
                                          f"AP/IE trial rejected {FC_MAX_REJECTIONS} times in a row")
                rho = 0.5 * min(rho, float(np.max(np.abs(step) / FC_MAX_STEP)))
                self._restore_state(good)
                step = self._outer_step(self._restoring(J, F), good[4], rho, good[2], box)
                if isinstance(step, str):
                    return BorderedResult(False, total, r.residual_norm, r.g_residuals, step)
                for j, v in zip(h, good[2] + step):  # from the last accepted point: held values set directly
                    sol.params[j].value = float(v)
                continue
            if not r.converged:
                return BorderedResult(False, total, r.residual_norm, r.g_residuals, f"AP/IE held: {r.reason}")
            if np.all(np.abs(g_h) <= tol_h):
                return BorderedResult(True, total, r.residual_norm, r.g_residuals, "converged")
            if good is not None:
                rho = min(1.0, 2.0 * rho)
            rejections = 0
            sens = sol.reduced_sensitivity(h)
            if sens is None:  # converged at its start: form the tangent there
                total += sol.solve(self._targets(kin), **{**tols, "max_it": 1}, held=h, min_it=1).iterations
                sens = sol.reduced_sensitivity(h)
            if J is None:
                J = None if sens is None else np.array(sens[0], float)
            step = self._outer_step(self._restoring(J, F), g_h, rho, x, box)
            if isinstance(step, str):
                return BorderedResult(False, total, r.residual_norm, r.g_residuals, step)
            good = (self.u.x.array.copy(), [float(c.value) for c in self.c_par], x, merit, g_h)
            if not (sens is not None and sol.add_sensitivity_step(h, step)):
                for j, v in zip(h, x + step):
                    sol.params[j].value = float(v)
        return BorderedResult(False, total, r.residual_norm, r.g_residuals,
                              f"AP/IE balance not reached in {FC_MAX_OUTER} outer evaluations")

    def _restoring(self, J, F: float):
        """``J``, or its diagonal raised to the smallest restoring slopes when J is not restoring.

        A restoring J has dG4/dt_y > 0, dG5/dpsi > 0 and det J > 0 (a femur moved by +t_y meets a restoring
        contact and restraint); otherwise (a secant across a stick / slip switch, or a tangent near a fold)
        the diagonal with at least the restraint's stiffness, k_AP (N/mm) and k_IE (N mm/deg, x 180/pi per
        rad), each at least 1e-3 F per mm (AP) and 1e-3 F x tray width per deg (IE), the fast path's
        ``ForceControl.min_slope``.
        """
        if J is None:
            return None
        if J[0, 0] > 0.0 and J[1, 1] > 0.0 and np.linalg.det(J) > 0.0:
            return J
        r, width = self.restraint, float(self.cfg.tray.tray_ml_width_mm)
        k_min = np.array([max(r.ap_stiffness_n_per_mm, 1e-3 * F),
                          np.degrees(1.0) * max(r.ie_stiffness_nmm_per_deg, 1e-3 * F * width)])
        return np.diag(np.maximum(np.diag(J), k_min))

    def _guide_box(self, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """The bounds (lo, hi) of the outer trials in (t_y mm, psi rad).

        The fast path's solution of the (sub)step (``RigidGuide.solve`` from the committed pose: ``fc_reference``)
        plus and minus ``GUIDE_BOUND``; unbounded when there is no guide or its solve failed.
        """
        ref = None if self.guide is None else self.guide.solve(self.kin, kin, self.restraint)
        self.fc_reference = ref
        if ref is None:
            return np.full(2, -np.inf), np.full(2, np.inf)
        bound = np.array([GUIDE_BOUND[0], np.radians(GUIDE_BOUND[1])])
        x_ref = RigidGuide.femur_unknowns(ref)
        return x_ref - bound, x_ref + bound

    @staticmethod
    def _outer_step(J, g_h: np.ndarray, rho: float, x: np.ndarray, box):
        """The Newton step -J^-1 g_h from ``x``, scaled to at most rho ``FC_MAX_STEP`` and cut at the bounds
        ``box`` = (lo, hi) (:meth:`_guide_box`); a reason string when J is singular or missing or the bound stops
        the step."""
        if J is None:
            return "no AP/IE tangent"
        try:
            step = np.linalg.solve(J, -g_h)
        except np.linalg.LinAlgError:
            return "singular AP/IE secant"
        if not np.all(np.isfinite(step)):
            return "singular AP/IE secant"
        over = float(np.max(np.abs(step) / FC_MAX_STEP)) / rho
        step = step / over if over > 1.0 else step
        lo, hi = box
        clipped = np.clip(x + step, lo, hi) - x
        if np.all(np.abs(clipped) <= 1e-6 * np.abs(step)):
            return (f"AP/IE root beyond the rigid-body guide's bound ({GUIDE_BOUND[0]:g} mm, {GUIDE_BOUND[1]:g} deg "
                    f"from the fast path's solution)")
        return clipped

    def _restore_state(self, state):
        """Set (u, c_par) to a state saved by ``_solve_force``."""
        self.u.x.array[:] = state[0]
        for c, v in zip(self.c_par, state[1]):
            c.value = v
