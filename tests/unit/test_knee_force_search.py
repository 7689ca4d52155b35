"""The deformable knee's outer AP / IE search under ISO 14243-1 force control (fem/knee/force_search.py) on
analytic balance functions: a stand-in for the held FE solve returns g(x) (x = femur t_y mm, psi rad) and its
exact derivative, so the search's logic is checked in milliseconds, against known roots.

- Stick / slip: g = k (x - a) + f tanh((x - s) / eps), the regularised Coulomb friction's step of 2 f over eps
  (f = mu F = 6.7 N at 168 N, eps = 1e-4 mm) with the root on the stick segment: the exact tangent away from s is
  k, 5000 times softer than the stick slope f / eps. The exact-tangent Newton with halving of before this branch
  stopped there ("AP/IE step halved 4 times without decrease", as the J2 swing frame at 83 % of the 12-frame cycle
  did); the secant search converges.
- Branches: g_AP = k (t - 1)(t - 4)(t - 7) / 9 has stable roots at t_y = 1 mm and 7 mm; from a start at 6 mm the
  unbounded search lands on the far one; started at the rigid-body guide's solution (t_y = 1 mm) and kept within
  its bound, it stays on the near one.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
from tkrwear_cli.fem.bordered import BorderedResult
from tkrwear_cli.fem.knee.force_search import ForceControlSearch, broyden_update
from tkrwear_cli.fem.knee.rigid_guide import GUIDE_BOUND
from tkrwear_cli.loading.iso14243 import RESTRAINTS

F = 167.6  #: N, the swing frames' axial load
TOLS = {"tol_g": [5e-6 * F, 2e-5 * F]}  #: the model's AP (N) and IE (N mm) tolerances at F


class _Const:
    def __init__(self, v=0.0):
        self.value = float(v)


class _Search(ForceControlSearch):
    """ForceControlSearch on an analytic balance g(x) with exact derivative dg(x) (no FE)."""

    def __init__(self, g, dg, x_start, guide=None, committed=(0.0, 0.0)):
        self.idx = [3, 4]  # the solver's unknowns are the femur's t_y and psi only
        self.c_par = [_Const(), _Const(), _Const(), _Const(x_start[0]), _Const(x_start[1])]
        self.par = [0.0, 0.0, 0.0, *committed]
        self.kin, self.guide, self.restraint = None, guide, RESTRAINTS["iso14243_1_2009"]
        self.cfg = SimpleNamespace(tray=SimpleNamespace(tray_ml_width_mm=71.0))
        self.u = SimpleNamespace(x=SimpleNamespace(array=np.zeros(1)))
        self.g, self.evaluations = g, 0

        def add(h, dph):
            for c, d in zip(self.solver.params, dph):
                c.value += float(d)
            return True

        self.solver = SimpleNamespace(params=self.c_par[3:], add_sensitivity_step=add,
                                      reduced_sensitivity=lambda h: (dg(self.x()), None))

    def x(self):
        return np.array([c.value for c in self.c_par[3:]])

    def _solve_held(self, kin, tols, F, h):
        self.evaluations += 1
        return BorderedResult(True, 1, 0.0, tuple(self.g(self.x())), "converged")

    def _targets(self, kin):
        return [0.0, 0.0]


def test_broyden_update_meets_the_secant_and_keeps_the_orthogonal_action():
    """J+ dx = dg exactly; J+ v = J v for v W-orthogonal to dx (W = diag(scale^-2))."""
    rng = np.random.default_rng(3)
    J, dx, dg, scale = rng.normal(size=(2, 2)), rng.normal(size=2), rng.normal(size=2), np.array([2.0, 0.05])
    Jp = broyden_update(J, dx, dg, scale)
    assert Jp @ dx == pytest.approx(dg, rel=1e-12, abs=1e-12)
    v = np.array([-dx[1] / scale[1] ** 2, dx[0] / scale[0] ** 2])  # dx^T W v = 0
    assert Jp @ v == pytest.approx(J @ v, rel=1e-12, abs=1e-12)
    assert np.array_equal(broyden_update(J, np.zeros(2), dg, scale), J)  # no secant information


def test_stick_segment_root_is_found_where_the_exact_tangent_newton_stopped():
    """The root on a regularised-Coulomb stick segment (slope f / eps = 6.7e4 N/mm) from 1.7 mm away, with the exact
    tangent k = 15 N/mm off the segment: the secant search balances AP to 8.4e-4 N and IE to 3.4e-3 N mm within
    25 evaluations (measured 21), at the analytic root t_y = s + eps artanh(k (a - s) / f) (IE: sliding,
    psi = a - f / k)."""
    k, f = np.array([15.0, math.degrees(218.0)]), np.array([6.7, 60.0])
    eps, a, s = np.array([1e-4, 1e-4 / 30.0]), np.array([0.5, 0.01]), np.array([0.3, 0.0])
    g = lambda x: k * (x - a) + f * np.tanh((x - s) / eps)  # noqa: E731
    dg = lambda x: np.diag(k + f / eps / np.cosh(np.clip((x - s) / eps, -300, 300)) ** 2)  # noqa: E731
    m = _Search(g, dg, np.array([2.0, 0.05]))
    res = m._solve_force(None, TOLS, F)
    assert res.converged, res.reason
    assert m.evaluations <= 25
    # AP on the stick segment: k (a - s) / f = 0.45; IE beyond it (k (a - s) / f > 1): psi = a - f / k, sliding
    root = np.array([s[0] + eps[0] * np.arctanh(k[0] * (a[0] - s[0]) / f[0]), a[1] - f[1] / k[1]])
    slope = np.diag(dg(root))
    assert np.all(np.abs(m.x() - root) * slope <= 1.01 * np.asarray(TOLS["tol_g"]))  # within tol / slope
    assert abs(m.x()[0] - s[0]) <= 10 * eps[0]  # AP on the stick segment (slope f / eps there)
    assert [t[6] for t in m.fc_trace].count(False) >= 1  # a rejected trial taught the secant the stick slope


def test_guide_keeps_the_outer_search_on_the_near_branch():
    """g_AP = k (t - 1)(t - 4)(t - 7) / 9 (k 20 N/mm), g_IE = 1000 N mm/rad psi: from a start at t_y = 6 mm (6 mm
    from the committed 0) the search without a guide converges on the far root t_y = 7 mm; with a guide whose
    fast-path solution is AP -1 mm (t_y = 1 mm) the search starts there and converges on t_y = 1 mm, every trial
    within GUIDE_BOUND of it."""
    kk = 20.0

    def g(x):
        t = x[0]
        return np.array([kk * (t - 1) * (t - 4) * (t - 7) / 9, 1000.0 * x[1]])

    def dg(x):
        t = x[0]
        return np.diag([kk * ((t - 4) * (t - 7) + (t - 1) * (t - 7) + (t - 1) * (t - 4)) / 9, 1000.0])

    class Guide:
        calls = 0

        def solve(self, start, goal, restraint):
            Guide.calls += 1
            return (-1.0, 0.0)  # tray AP (mm), IE (deg): femur t_y = 1 mm, psi = 0

    free = _Search(g, dg, np.array([6.0, 0.0]))
    assert free._solve_force(None, TOLS, F).converged and free.x()[0] == pytest.approx(7.0, abs=1e-4)
    guided = _Search(g, dg, np.array([6.0, 0.0]), guide=Guide())
    res = guided._solve_force(None, TOLS, F)
    assert res.converged, res.reason
    assert guided.x()[0] == pytest.approx(1.0, abs=1e-4) and guided.fc_reference == (-1.0, 0.0)
    assert Guide.calls == 1 and all(abs(t[0] - 1.0) <= GUIDE_BOUND[0] + 1e-12 for t in guided.fc_trace)
    # a guide whose fast-path solve failed (None): unbounded, from the predicted start, as without a guide
    failed = _Search(g, dg, np.array([6.0, 0.0]), guide=SimpleNamespace(solve=lambda start, goal, restraint: None))
    assert failed._solve_force(None, TOLS, F).converged and failed.x()[0] == pytest.approx(7.0, abs=1e-4)


def test_a_root_beyond_the_guide_bound_is_refused():
    """A single root 3 mm from the guide's solution (beyond GUIDE_BOUND = 1.5 mm): the search stops with a reason
    naming the bound (the (sub)step is then cut back) instead of leaving the bound."""
    g = lambda x: np.array([20.0 * (x[0] - 4.0), 1000.0 * x[1]])  # noqa: E731
    dg = lambda x: np.diag([20.0, 1000.0])  # noqa: E731
    guide = SimpleNamespace(solve=lambda start, goal, restraint: (-1.0, 0.0))
    m = _Search(g, dg, np.array([3.0, 0.0]), guide=guide)  # starts at the guide's t_y = 1 mm
    res = m._solve_force(None, TOLS, F)
    assert not res.converged and "guide's bound" in res.reason
    assert m.x()[0] <= 1.0 + GUIDE_BOUND[0] + 1e-12


def test_rigid_guide_balances_the_fast_paths_equations_and_is_a_pure_function(tmp_path_factory):
    """RigidGuide.solve (the fast path's ForceControl on a one-frame waveform, rigid_linear_ef) from the 50 % pose of
    the 12-frame ISO 14243-1 cycle to the 58.3 % loads: the returned (AP, IE) balance R_AP and R_IE of the fast path
    (ForceControl.residual at that pose, the femur's (dz, vv) re-solved) within the fast path's own tolerance, and a second guide asked after another (sub)step returns the same values bit for bit
    (no state: a resumed run and every MPI rank get the same guide)."""
    from conftest import amk_config, insert_mesh
    from tkrwear_cli.contact.knee_force import KINEMATIC_TOL, STIFFNESS_CAP, ForceControl
    from tkrwear_cli.contact.rigid_pose import FemurPose
    from tkrwear_cli.fem.knee.kinematics import Kinematics
    from tkrwear_cli.fem.knee.rigid_guide import RigidGuide

    cfg = amk_config(mesh={"size_contact_mm": 2.5}, gait={"waveform": "iso14243_1"})
    mesh = insert_mesh(tmp_path_factory, cfg)
    r = RESTRAINTS["iso14243_1_2009"]
    start = Kinematics(9.0, 1697.6, -2.107, 5.071, -249.5, 3879.0)
    goal = Kinematics(30.41, 372.0, 0.0, 0.0, -63.1, 801.4)
    g1, g2 = RigidGuide(cfg, mesh), RigidGuide(cfg, mesh)
    ap, ie = g1.solve(start, goal, r)
    assert g2.solve(goal, Kinematics(54.5, 167.6, 0.0, 0.0), r) is not None  # another (sub)step first
    assert g2.solve(start, goal, r) == (ap, ie)
    m = g1.model
    prev, _ = m.solve_frame(FemurPose(start.flexion_deg, start.ap_displacement_mm, start.ie_rotation_deg),
                            start.axial_force_n)
    pose, st = m.solve_frame(FemurPose(goal.flexion_deg, ap, ie, prev.dz_mm, prev.vv_rad), goal.axial_force_n)
    ch = {"flexion_deg": np.array([goal.flexion_deg]), "axial_force_n": np.array([goal.axial_force_n]),
          "ap_force_n": np.array([goal.ap_force_n]), "ie_torque_nmm": np.array([goal.ie_torque_nmm])}
    fc = ForceControl(m, SimpleNamespace(channels=ch), r, cfg.contact.friction_coefficient,
                      cfg.contact.slip_regularisation_mm)
    res = fc.residual(0, prev, pose, st)
    # the fast path's tolerance: KINEMATIC_TOL (0.005 mm, 0.01 deg) of motion at its chord stiffness, at most the
    # restraint's plus STIFFNESS_CAP per N of load (measured 0.137 N, 1.70 N mm)
    bound = KINEMATIC_TOL * (np.array([r.ap_stiffness_n_per_mm, r.ie_stiffness_nmm_per_deg])
                             + STIFFNESS_CAP * goal.axial_force_n)
    assert np.all(np.abs(res) <= bound), (res, bound)
    assert -2.0 < ap < -1.0 and 2.5 < ie < 4.5  # the fast path's 58.3 % frame: AP -1.46 mm, IE +3.38 deg (rigid_j2rb)
