"""ISO 14243-1 force control on the rigid-body fast path: AP and IE found by equilibrium; the fast
path's per-frame output rows (:func:`frame_row`, :func:`balance_row`, :func:`control_meta`).

Under displacement control (ISO 14243-3) the tray's AP displacement ``a`` (mm) and IE rotation
``psi`` (deg) are prescribed per frame. Under force control (ISO 14243-1, ``gait.waveform =
"iso14243_1"``) they are unknowns: the tray (and the insert locked to it) is loaded by the
waveform's AP force :math:`F_{AP}(t)` (N, along the world AP axis +y) and IE torque
:math:`T_{IE}(t)` (N mm, about the tray's stem axis +z), by the soft-tissue restraint
(:func:`tkrwear_cli.loading.iso14243.restraint_force`: springs with free zones) and by the femur
through the articular contact, friction included. Per frame, ``(a, psi)`` solve

.. math::

    R_{AP} = F_{AP} + F_r(a) + e_y \\cdot Q(\\psi) \\sum_i A_i(-p_i n_i + \\tau_i) = 0

    R_{IE} = T_{IE} + T_r(\\psi) + e_z \\cdot \\sum_i x_i \\times A_i(-p_i n_i + \\tau_i) = 0

in the insert frame (docs/knee_rigid.md): :math:`p_i` the node pressure, :math:`n_i` the
insert's outward node normal, :math:`A_i` the nodal area, :math:`\\tau_i` the friction traction
on the insert (:func:`~tkrwear_cli.contact.rigid_pose.shear_traction` of the slip from the
previous frame's pose to this one, so friction opposes the insert's motion relative to the
femur), :math:`Q(\\psi) = R_z(\\psi)` (:mod:`tkrwear_cli.geometry.rotations`). The IE moment is
taken about the stem axis (the z axis of the insert frame), where the applied torque and the
restraint act; the applied AP force and the restraint are assumed to act through that axis (no
IE moment of their own). For each trial ``(a, psi)`` the femur's vertical offset and
varus-valgus tilt follow from its own equilibrium (``KneeRigidModel.solve_frame``: ``F_z = W``,
``M_y = 0``, normal pressure only, as under displacement control), always started from the previous
frame's (its equilibrium on a coarse J2-RB contact is not unique; a start that followed the iterates
would make the residual depend on the path). The 2 x 2 system is solved by chord iterations with a
wide finite-difference Jacobian, then Gauss-Seidel sweeps of bracketed 1-D solves
(:func:`~tkrwear_cli.contact.roots.regula_falsi`) with local Newton steps (:meth:`ForceControl.solve_frame`).
Tolerance as motion: ``|R_AP| <= 0.005 mm k_AP``, ``|R_IE| <= 0.01 deg k_IE`` (``KINEMATIC_TOL``; ``k``
the frame's chord stiffness of contact and restraint, bounded by :meth:`ForceControl.stiffness`). Where
the femur's own equilibrium jumps between two branches (a node stepping onto the J2-RB first-contact
riser) the residual jumps across zero; such a frame keeps its best point when that is worth at most
``FOLD_KINEMATIC_TOL`` = 0.1 mm and 0.25 deg of motion, flagged ``equilibrium = "fold"``.

The friction of a frame depends on the previous frame's pose, and frame 0 follows the last frame
(periodic cycle). The first pass starts frame 0 from the neutral pose at the last frame's flexion;
each further pass re-solves frames from frame 0 with the previous pass's last pose, starting each frame
from its old solution, which is kept when it is still within tolerance (then every later frame repeats
too: ``PERIODIC_TOL``), at most ``MAX_PASSES`` passes.

Sign convention: a positive ``ap_force_n`` pushes the tray towards positive
``ap_displacement_mm`` (+y), a positive ``ie_torque_nmm`` turns it towards positive
``ie_rotation_deg`` (+z): the ISO 14243-3 channel convention of docs/loading.md (an assumption:
the standard's own figure was not available).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from tkrwear_cli.contact.roots import regula_falsi
from tkrwear_cli.contact.rigid_pose import FemurPose, shear_traction, slip_increment
from tkrwear_cli.errors import ConvergenceError
from tkrwear_cli.geometry.rotations import rz
from tkrwear_cli.loading.iso14243 import SoftTissueRestraint, restraint_force

#: equilibrium tolerance as motion: |R_AP| <= KINEMATIC_TOL[0] k_AP, |R_IE| <= KINEMATIC_TOL[1] k_IE with
#: (k_AP, k_IE) the frame's chord stiffness of contact + restraint (mm, deg)
KINEMATIC_TOL = np.array([0.005, 0.01])
#: upper bound of that stiffness beyond the restraint's, per N of axial load (N/mm/N, N mm/deg/N): about
#: 2-4 times the largest chord stiffness measured on the AMK (0.07 N/mm and 1 N mm/deg per N at 2000 N)
STIFFNESS_CAP = np.array([0.2, 2.0])
#: a re-solved frame that moves less than this (mm, deg, mm, rad) repeats the previous pass
PERIODIC_TOL = 1e-4
MAX_PASSES = 6
#: finite-difference steps of the chord Jacobian (mm, deg), the largest chord step, iteration limits
FD_STEP = np.array([0.05, 0.1])
MAX_STEP = np.array([2.0, 4.0])
MAX_CHORD = 8
#: finite-difference step (mm, deg) of the local Newton steps, inside a first-contact riser (1e-5 mm)
LOCAL_FD_STEP = 1e-7
#: a frame on a fold of the femur's equilibrium is accepted when its residual is worth at most this AP (mm)
#: and IE (deg) motion at the chord stiffness (assumption: well below what a simulator resolves or controls)
FOLD_KINEMATIC_TOL = np.array([0.1, 0.25])
MAX_SWEEPS = 6
#: restarts of a frame from its best point when it ends on a fold beyond FOLD_KINEMATIC_TOL
RETRIES = 2


@dataclass(frozen=True)
class TrayLoads:
    """Loads the femur exerts on the tray + insert through the articular contact (one frame).

    ``ap_force_n`` along the world AP axis (+y), ``ie_torque_nmm`` about the stem axis (+z);
    ``friction_*`` the friction parts of each (included in the totals).
    """

    ap_force_n: float
    ie_torque_nmm: float
    friction_ap_force_n: float
    friction_ie_torque_nmm: float


def tray_loads(points_mm, normals, nodal_area_mm2, ie_deg: float, pressure_mpa, shear_mpa) -> TrayLoads:
    """AP force and IE torque of the contact on the insert (see the module docstring).

    ``f_i = A_i (-p_i n_i + tau_i)`` in the insert frame; the AP force is
    ``e_y . R_z(psi) sum f_i``, the IE torque ``sum (x_i f_iy - y_i f_ix)``.
    """
    x = np.asarray(points_mm, float)
    A = np.asarray(nodal_area_mm2, float)[:, None]
    f_n = -A * np.asarray(pressure_mpa, float)[:, None] * np.asarray(normals, float)
    f_t = A * np.asarray(shear_mpa, float)
    Q = rz(math.radians(ie_deg))

    def ap(f):
        return float((Q @ f.sum(axis=0))[1])

    def ie(f):
        return float(np.sum(x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0]))

    return TrayLoads(ap(f_n) + ap(f_t), ie(f_n) + ie(f_t), ap(f_t), ie(f_t))


def frame_loads(surface, poses, pressure, shear) -> list[TrayLoads]:
    """:func:`tray_loads` of every frame of a solved cycle (``poses`` give the IE angles)."""
    return [tray_loads(surface.points_mm, surface.normals, surface.nodal_area_mm2, pose.ie_deg, p, t)
            for pose, p, t in zip(poses, pressure, shear)]


def balance_row(loads: TrayLoads, pose: FemurPose, applied_ap_n: float | None, applied_ie_nmm: float | None,
                restraint: SoftTissueRestraint | None) -> dict:
    """Row keys of one frame's AP / IE balance (docs/knee_rigid.md, docs/fields.md).

    Always the contact loads on the tray; under force control also the applied loads, the
    restraint's and the residuals ``R_AP``, ``R_IE`` of the module docstring.
    """
    row = {"tray_contact_ap_force_n": loads.ap_force_n, "tray_friction_ap_force_n": loads.friction_ap_force_n,
           "tray_contact_ie_torque_nmm": loads.ie_torque_nmm,
           "tray_friction_ie_torque_nmm": loads.friction_ie_torque_nmm}
    if restraint is None:
        return row
    f_r, t_r = restraint_force(pose.ap_mm, pose.ie_deg, restraint)
    row.update({"applied_ap_force_n": float(applied_ap_n), "applied_ie_torque_nmm": float(applied_ie_nmm),
                "restraint_ap_force_n": f_r, "restraint_ie_torque_nmm": t_r,
                "ap_force_residual_n": float(applied_ap_n) + f_r + loads.ap_force_n,
                "ie_torque_residual_nmm": float(applied_ie_nmm) + t_r + loads.ie_torque_nmm})
    return row


class ForceControl:
    """Per-frame AP / IE equilibrium of the tray under an ISO 14243-1 force-controlled cycle.

    Parameters
    ----------
    model : :class:`~tkrwear_cli.contact.knee_rigid.KneeRigidModel`
    waveform : a force-control :class:`~tkrwear_cli.loading.waveform.Waveform`
    restraint : :class:`~tkrwear_cli.loading.iso14243.SoftTissueRestraint`
    mu : articular friction coefficient; eps_slip_mm : slip regularisation (mm)
    """

    def __init__(self, model, waveform, restraint: SoftTissueRestraint, mu: float, eps_slip_mm: float):
        self.model, self.restraint = model, restraint
        ch = waveform.channels
        self.flex, self.load = ch["flexion_deg"], ch["axial_force_n"]
        self.f_ap, self.t_ie = ch["ap_force_n"], ch["ie_torque_nmm"]
        self.mu, self.eps = float(mu), float(eps_slip_mm)
        self.width = float(model.design.tray.tray_ml_width_mm)
        self.n_solves = 0
        self._jacobian = None  # the last frame's chord Jacobian, the next frame's first guess
        self.info: dict[int, dict] = {}  # per frame: converged or fold, equivalent errors, tolerances

    def tolerances(self, f: int, J: np.ndarray | None) -> np.ndarray:
        """(AP tolerance in N, IE tolerance in N mm) of frame ``f``: ``KINEMATIC_TOL`` times the stiffness
        ``-diag(J)`` (``J`` None: the smallest stiffness of :meth:`min_slope`)."""
        return KINEMATIC_TOL * self.stiffness(f, J)

    def stiffness(self, f: int, J: np.ndarray | None) -> np.ndarray:
        """(AP N/mm, IE N mm/deg) stiffness of frame ``f`` for the tolerances: ``-diag(J)`` bounded below by
        :meth:`min_slope` and above by the restraint plus ``STIFFNESS_CAP`` per N of axial load (a chord over
        a first-contact riser can be far steeper than the contact)."""
        lo = np.array(self.min_slope(f))
        hi = np.array([self.restraint.ap_stiffness_n_per_mm, self.restraint.ie_stiffness_nmm_per_deg]) \
            + STIFFNESS_CAP * max(float(self.load[f]), 0.0)
        return lo if J is None else np.clip(-np.diag(J), lo, np.maximum(hi, lo))

    def residual(self, f: int, prev: FemurPose, pose: FemurPose, st) -> np.ndarray:
        """``(R_AP, R_IE)`` of frame ``f`` at the solved ``pose`` (state ``st``) after ``prev``."""
        s = self.model.surface
        slip = slip_increment(prev, pose, s.points_mm, s.normals, self.model.axis)
        tau = shear_traction(st.pressure_mpa, slip, self.mu, self.eps)
        loads = tray_loads(s.points_mm, s.normals, s.nodal_area_mm2, pose.ie_deg, st.pressure_mpa, tau)
        f_r, t_r = restraint_force(pose.ap_mm, pose.ie_deg, self.restraint)
        return np.array([float(self.f_ap[f]) + f_r + loads.ap_force_n,
                         float(self.t_ie[f]) + t_r + loads.ie_torque_nmm])

    def solve_frame(self, f: int, prev: FemurPose, guess: FemurPose):
        """(pose, state, inner solves) of frame ``f`` with AP and IE in equilibrium (:meth:`_solve_once`).

        An attempt that ends on a fold too large to accept is repeated from its best point (the femur's
        ``(dz, vv)`` then start from there, which changes which of its equilibria the trials land on), at
        most ``RETRIES`` times.
        """
        n0 = self.n_solves
        for attempt in range(RETRIES + 1):
            try:
                pose, st, _ = self._solve_once(f, prev, guess)
                return pose, st, self.n_solves - n0
            except ConvergenceError as err:
                best = getattr(err, "best_pose", None)
                if best is None or attempt == RETRIES:
                    raise
                guess = best
        raise AssertionError("unreachable")

    def _solve_once(self, f: int, prev: FemurPose, guess: FemurPose):
        """One attempt at frame ``f`` from ``guess``.

        Chord iterations ``x <- x - J^{-1} R(x)`` with ``J`` the finite-difference Jacobian over
        ``FD_STEP`` (wide enough to step over the nodes entering contact); if they stop
        contracting, Gauss-Seidel sweeps of bracketed 1-D solves (``R_AP`` decreases with ``a``,
        ``R_IE`` with ``psi``; :func:`~tkrwear_cli.contact.roots.regula_falsi`), which land on
        a first-contact riser when the root is there.

        Raises
        ------
        ConvergenceError
            No point within the tolerances after ``MAX_SWEEPS`` sweeps.
        """
        W, flex = float(self.load[f]), float(self.flex[f])
        J = self._jacobian
        tol = self.tolerances(f, J)
        n0 = self.n_solves
        seen: dict = {}

        def R(x):
            # the femur's (dz, vv) always start from the guess: on a grainy contact (a few nodes on
            # first-contact risers) its equilibrium need not be unique, and a start that followed the
            # iterates would make R depend on the path
            key = (float(x[0]), float(x[1]))
            if key not in seen:
                self.n_solves += 1
                try:
                    pose, st = self.model.solve_frame(FemurPose(flex, key[0], key[1], guess.dz_mm, guess.vv_rad), W)
                except ConvergenceError:  # a trial pose the femur cannot balance (e.g. beyond 15 deg of tilt)
                    return np.full(2, np.nan)
                seen[key] = (self.residual(f, prev, pose, st), pose, st)
            return seen[key][0]

        def done(x):
            return bool(np.all(np.abs(R(x)) <= tol))

        def result(x, fold=False):
            r, pose, st = seen[(float(x[0]), float(x[1]))]
            k = self.stiffness(f, J)
            self.info[f] = {"equilibrium": "fold" if fold else "converged", "ap_stiffness_n_per_mm": float(k[0]),
                            "ie_stiffness_nmm_per_deg": float(k[1]), "ap_equivalent_error_mm": float(r[0] / k[0]),
                            "ie_equivalent_error_deg": float(r[1] / k[1]), "ap_force_tolerance_n": float(tol[0]),
                            "ie_torque_tolerance_nmm": float(tol[1])}
            return pose, st, self.n_solves - n0

        x = np.array([guess.ap_mm, guess.ie_deg], float)
        if done(x):
            return result(x)
        r = R(x)
        fresh = self._jacobian is None
        J = self._fd_jacobian(R, x, r, f) if fresh else self._jacobian
        self._jacobian, tol = J, self.tolerances(f, J)
        for _ in range(2 * MAX_CHORD):
            step = np.clip(np.linalg.solve(J, -r), -MAX_STEP, MAX_STEP)
            for _half in range(6):  # a trial the femur cannot balance: a shorter step
                x_new = x + step
                if np.all(np.isfinite(R(x_new))):
                    break
                step = 0.5 * step
            if done(x_new):
                self._jacobian = J
                return result(x_new)
            r_new = R(x_new)
            if not np.all(np.isfinite(r_new)) or np.max(np.abs(r_new) / tol) >= 0.5 * np.max(np.abs(r) / tol):
                if fresh:
                    break
                J, fresh = self._fd_jacobian(R, x, r, f), True  # the last frame's chord no longer fits
                self._jacobian, tol = J, self.tolerances(f, J)
                continue
            x, r = x_new, r_new
        self._jacobian = J
        for _ in range(MAX_SWEEPS):
            x_old = x.copy()
            for j in range(2):
                x = self._solve_1d(R, x, j, J[j, j], tol[j])
            if done(x):
                return result(x)
            if np.all(np.abs(x - x_old) <= 1e-12):
                break
            for _newton in range(3):  # on a riser the roots of R_AP and R_IE run along one steep wall
                r = R(x)
                Jl = np.empty((2, 2))
                for j in range(2):
                    xj = x.copy()
                    xj[j] += LOCAL_FD_STEP
                    Jl[:, j] = (R(xj) - r) / LOCAL_FD_STEP
                if not np.all(np.isfinite(Jl)):
                    break
                try:
                    x_new = x + np.clip(np.linalg.solve(Jl, -r), -MAX_STEP, MAX_STEP)
                except np.linalg.LinAlgError:
                    break
                if done(x_new):
                    return result(x_new)
                r_new = R(x_new)
                if not np.all(np.isfinite(r_new)) or np.max(np.abs(r_new) / tol) >= np.max(np.abs(r) / tol):
                    break
                x = x_new
        x_nested = self._solve_nested(R, x, J, tol)
        if x_nested is not None and done(x_nested):
            return result(x_nested)
        # a fold of the femur's equilibrium (R jumps across zero): the best point, if its residual is
        # worth at most FOLD_KINEMATIC_TOL of AP and IE motion at the chord stiffness
        best = min(seen, key=lambda k: float(np.max(np.abs(seen[k][0]) / tol)))  # seen holds finite residuals only
        r = seen[best][0]
        if np.all(np.abs(r) <= FOLD_KINEMATIC_TOL * self.stiffness(f, J)):
            return result(np.array(best), fold=True)
        err = ConvergenceError(
            f"knee rigid, force control: frame {f} not in AP/IE equilibrium after {MAX_SWEEPS} sweeps and "
            f"{RETRIES} restarts (residual {r[0]:.3g} N, {r[1]:.3g} N mm); expected <= {tol[0]:.2g} N, "
            f"{tol[1]:.2g} N mm, or on a fold of the femur's equilibrium worth <= {FOLD_KINEMATIC_TOL[0]} mm / "
            f"{FOLD_KINEMATIC_TOL[1]} deg")
        err.best_pose = seen[best][1]
        raise err

    def _solve_nested(self, R, x: np.ndarray, J: np.ndarray, tol: np.ndarray) -> np.ndarray | None:
        """``(a, psi)`` of nested bracketed 1-D solves, or None where a bracket is not found.

        Inner: ``psi*(a)`` with ``R_IE(a, psi*) = 0`` (:meth:`_solve_1d`); outer: ``a`` with
        ``h(a) = R_AP(a, psi*(a)) = 0``, bracketed the same way. For a worn insert whose AP and IE
        equilibria are strongly coupled (the condyle in its wear scar: ``R_AP`` changes by about
        300 N per degree of IE) the chord and Gauss-Seidel iterations zig-zag along the ridge; the
        roots of ``R_IE`` trace a curve on which ``h`` is continuous and decreasing (measured on the
        AMK worn to 2.0 Mc under ISO 14243-1, frame 8). Tried only after the sweeps fail, so it
        changes no frame they solve.
        """
        inner: dict = {}
        last_psi = [float(x[1])]

        def on_curve(a: float) -> np.ndarray:
            if a not in inner:  # each inner solve starts from the last one's psi
                inner[a] = self._solve_1d(R, np.array([a, last_psi[0]]), 1, J[1, 1], tol[1])
                last_psi[0] = float(inner[a][1])
            return inner[a]

        def h(y):
            xa = on_curve(float(y[0]))
            return np.array([R(xa)[0], 0.0])

        try:
            a = self._solve_1d(h, x.copy(), 0, J[0, 0], tol[0])[0]
            return on_curve(float(a))
        except ConvergenceError:
            return None

    def _fd_jacobian(self, R, x: np.ndarray, r: np.ndarray, f: int) -> np.ndarray:
        """Chord Jacobian of ``R`` at ``x`` over ``FD_STEP``, with restoring diagonal and positive determinant
        (otherwise the diagonal of :meth:`min_slope`)."""
        J = np.empty((2, 2))
        for j in range(2):
            xj = x.copy()
            xj[j] += FD_STEP[j]
            J[:, j] = (R(xj) - r) / FD_STEP[j]
        if not (J[0, 0] < 0.0 and J[1, 1] < 0.0 and np.linalg.det(J) > 0.0):
            J = np.diag(np.minimum(np.diag(J), -np.array(self.min_slope(f))))
        return J

    def min_slope(self, f: int) -> tuple[float, float]:
        """Smallest restoring slopes (N/mm, N mm/deg) assumed when the finite differences are not usable."""
        scale = max(float(self.load[f]), 1.0)
        return (max(self.restraint.ap_stiffness_n_per_mm, 1e-3 * scale),
                max(self.restraint.ie_stiffness_nmm_per_deg, 1e-3 * scale * self.width))

    @staticmethod
    def _solve_1d(R, x: np.ndarray, j: int, slope: float, ftol: float) -> np.ndarray:
        """``x`` with component ``j`` moved to a root of ``R(x)[j]`` (decreasing in ``x[j]``), others held."""
        def g(v):
            y = x.copy()
            y[j] = v
            return float(R(y)[j])

        v0, g0 = float(x[j]), g(float(x[j]))
        if abs(g0) <= ftol:
            return x
        direction = 1.0 if g0 > 0.0 else -1.0
        step = max(abs(g0 / slope), 1e-6) if slope < 0.0 else 0.1
        a, ga = v0, g0
        if not np.isfinite(g0):
            return x
        for _ in range(60):
            b = a + direction * step
            gb = g(b)
            if not np.isfinite(gb):  # the femur cannot balance there: approach more slowly
                step *= 0.25
                continue
            if abs(gb) <= ftol or np.sign(gb) != np.sign(ga):
                break
            a, ga, step = b, gb, 2.0 * step
        else:
            raise ConvergenceError("knee rigid, force control: cannot bracket the AP/IE equilibrium; expected a "
                                   "restoring restraint or contact")
        v = b if abs(gb) <= ftol else regula_falsi(g, a, ga, b, gb, ftol, 1e-15)
        y = x.copy()
        y[j] = v
        return y

    def solve_cycle(self, progress=None):
        """Poses, states and per-frame (inner solves, wall s) of the periodic cycle; and the pass count."""
        F = len(self.flex)
        poses: list = [None] * F
        states: list = [None] * F
        stats: list = [(0, 0.0)] * F
        prev = FemurPose(float(self.flex[-1]))
        for n_pass in range(1, MAX_PASSES + 1):
            guess = prev
            for f in range(F):
                t0 = time.perf_counter()
                old = poses[f]
                # a later pass starts from the last pass's solution, kept when it is still in equilibrium
                pose, st, n = self.solve_frame(f, prev if f == 0 else poses[f - 1], guess if old is None else old)
                poses[f], states[f] = pose, st
                stats[f] = (stats[f][0] + n, stats[f][1] + time.perf_counter() - t0)
                if progress is not None and n_pass == 1:
                    progress(f, pose, st)
                if old is not None and _same(old, pose):
                    return poses, states, stats, n_pass
                guess = pose
            if _same(prev, poses[-1]):
                return poses, states, stats, n_pass
            prev = poses[-1]
        raise ConvergenceError(f"knee rigid, force control: the cycle is not periodic after {MAX_PASSES} passes "
                               f"(last frame moved {abs(prev.ap_mm - poses[-1].ap_mm):.3g} mm); expected a "
                               f"repeating cycle")


def _same(a: FemurPose, b: FemurPose) -> bool:
    return (abs(a.ap_mm - b.ap_mm) <= PERIODIC_TOL and abs(a.ie_deg - b.ie_deg) <= PERIODIC_TOL
            and abs(a.dz_mm - b.dz_mm) <= PERIODIC_TOL and abs(a.vv_rad - b.vv_rad) <= PERIODIC_TOL)


def frame_row(model, wf, f: int, pose: FemurPose, st, evals: int, wall_s: float) -> dict:
    """One frame's summary row (docs/knee_rigid.md, "Output rows")."""
    surf = model.surface
    A = surf.nodal_area_mm2
    c = st.pressure_mpa > 0.0
    area = float(A[c].sum())
    fz_i = st.pressure_mpa * A * surf.normals[:, 2]
    fz = float(fz_i.sum())
    # vertical offsets of the condyle reference points caused by (dz, vv)
    s2 = model.design.femur.condyle_spacing_mm / 2.0
    ref = np.array([[s2, model.axis[1], model.axis[2]], [-s2, model.axis[1], model.axis[2]]])
    R1, t1 = pose.transform(model.axis)
    R0, t0 = pose.with_unknowns(0.0, 0.0).transform(model.axis)
    off = (ref @ R1.T + t1 - (ref @ R0.T + t0))[:, 2]
    return {
        "frame": f, "percent": float(wf.percent_cycle[f]), "flexion_deg": pose.flexion_deg,
        "ap_displacement_mm": pose.ap_mm, "ie_rotation_deg": pose.ie_deg,
        "axial_force_n": float(wf.channels["axial_force_n"][f]), "reaction_force_n": fz,
        "ml_force_n": float(st.force_n[0]), "ap_force_n": float(st.force_n[1]),
        "moment_residual_nmm": float(st.moment_nmm),
        "femur_dz_mm": pose.dz_mm, "femur_varus_valgus_deg": math.degrees(pose.vv_rad),
        "medial_condyle_offset_mm": float(off[0]), "lateral_condyle_offset_mm": float(off[1]),
        "max_pressure_mpa": float(st.pressure_mpa.max()),
        "mean_pressure_mpa": float(np.sum(st.pressure_mpa[c] * A[c]) / area) if area else 0.0,
        "contact_area_mm2": area,
        "contact_area_medial_mm2": float(A[c & st.medial].sum()),
        "medial_share": float(fz_i[st.medial].sum() / fz) if fz > 0 else float("nan"),
        "max_overclosure_mm": float(st.overclosure_mm.max()),
        "evaluations": int(evals), "wall_s": float(wall_s),
    }


def control_meta(wf, rows: list[dict], restraint, passes: int) -> dict:
    """Meta keys of the control mode: kinematics ranges; under force control the restraint and residuals."""
    ap = [r["ap_displacement_mm"] for r in rows]
    ie = [r["ie_rotation_deg"] for r in rows]
    meta = {"control": wf.control, "ap_range_mm": [min(ap), max(ap)], "ie_range_deg": [min(ie), max(ie)]}
    if restraint is None:
        return meta
    from dataclasses import asdict

    return {**meta, "restraint": asdict(restraint), "force_control_passes": passes,
            "max_ap_force_residual_n": max(abs(r["ap_force_residual_n"]) for r in rows),
            "max_ie_torque_residual_nmm": max(abs(r["ie_torque_residual_nmm"]) for r in rows),
            "frames_on_fold": sum(r["equilibrium"] == "fold" for r in rows),
            "max_ap_equivalent_error_mm": max(abs(r["ap_equivalent_error_mm"]) for r in rows),
            "max_ie_equivalent_error_deg": max(abs(r["ie_equivalent_error_deg"]) for r in rows),
            "force_control_note": "AP displacement and IE rotation found per frame by equilibrium of the applied AP "
                                  "force and IE torque, the soft-tissue restraint and the contact (friction included; "
                                  "docs/knee_rigid.md); the restraint values are assumptions (docs/loading.md)"}
