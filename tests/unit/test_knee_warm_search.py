"""The worn-update speed-ups of the free-ML search and the predictors (issue 13), on stubs and on the coarse knee.

Stubs script the bordered Newton's answers so that each rule's branch is taken for certain; the FE test
forces the stalled-evaluation branch on the coarse insert (h 2.5 mm) and checks that it ends in the same
converged state as the plain search, to the Newton's tolerances.
"""

from types import SimpleNamespace

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
from tkrwear_cli.fem.bordered import BorderedResult
from tkrwear_cli.fem.knee import ml_search
from tkrwear_cli.fem.knee.ml_search import ML_FINISH_EXTENSIONS, ML_NEAR, ML_SEARCH_TOL, ML_STALL_R, FreeMLSearch
from tkrwear_cli.fem.knee.predictors import Predictors

F = 1000.0  #: N, the stub frame's load (F* = F)


class _Const:
    def __init__(self, v):
        self.value = v


class _ScriptedSolver:
    """A bordered Newton whose ``solve`` answers from a script; records (held, t_x) of each call."""

    m = 3

    def __init__(self, model, script):
        self.model, self.script, self.calls = model, list(script), []

    def solve(self, tgt, tol_r, tol_g, max_it, on_singular=None, held=(), min_it=0):
        self.calls.append((tuple(held), float(self.model.c_par[2].value)))
        return self.script.pop(0)

    def residuals(self, tgt):
        return 1.0, np.zeros(3)

    def reduced_sensitivity(self, held):
        return None

    def add_sensitivity_step(self, held, dph):
        return False


class _SearchStub(FreeMLSearch):
    def __init__(self, script, x0=0.2, committed=0.1):
        self.u = SimpleNamespace(x=SimpleNamespace(array=np.zeros(4)))
        self.c_par = [_Const(0.5), _Const(0.5), _Const(x0)]
        self.par = [0.5, 0.5, committed]
        self.start_residuals, self.last_predictor, self._k_ml = None, "force", -100.0
        self.solver = _ScriptedSolver(self, script)

    def _targets(self, kin):
        return [F, 0.0, 0.0]


def _r(ok, it, rn, g3, reason=None):
    return BorderedResult(ok, it, rn, (0.0, 0.0, g3), reason or ("converged" if ok else "max iterations"))


TOLS = {"tol_r": 1e-6 * F, "tol_g": [1e-6 * F, 2e-5 * F, 5e-6 * F], "max_it": 60, "on_singular": None}


def test_a_stalled_held_evaluation_near_the_root_goes_to_the_joint_newton():
    m = _SearchStub([_r(False, 15, 0.5 * ML_STALL_R * F, -0.5 * ML_NEAR * F), _r(True, 4, 1e-5, 1e-7)])
    res = m._solve_free_ml(None, TOLS, F)
    assert res.converged and res.iterations == 19
    assert [c[0] for c in m.solver.calls] == [(2,), ()]  # held evaluation, then the joint Newton


def test_a_failed_joint_newton_retreats_instead_of_repeating_the_evaluation():
    x0, committed = 0.2, 0.1
    m = _SearchStub([_r(False, 15, 0.5 * ML_STALL_R * F, -0.5 * ML_NEAR * F), _r(False, 8, 5.0, 1e-3),
                     _r(True, 6, 0.5, 0.2 * ML_NEAR * F), _r(True, 2, 1e-5, 1e-7)], x0=x0, committed=committed)
    res = m._solve_free_ml(None, TOLS, F)
    assert res.converged and res.iterations == 31
    calls = m.solver.calls
    assert [c[0] for c in calls] == [(2,), (), (2,), ()]
    assert calls[2][1] == pytest.approx(0.5 * (x0 + committed))  # the retreat's ML position, not x0 again


STALL = _r(False, 15, 0.5 * ML_STALL_R * F, -0.5 * ML_NEAR * F)  #: a held evaluation stalled near the root
CLOSE = 0.5 * ML_SEARCH_TOL * F  #: |R| of a joint Newton at its cap within the loose tolerances


def test_a_joint_newton_at_its_cap_but_converging_goes_on_instead_of_retreating():
    """Medium mesh, cycle 1, frame 18: the joint Newton stopped at |R| 0.52 N (tolerance 1.6e-3 N); 2 more finished."""
    m = _SearchStub([STALL, _r(False, 8, CLOSE, 1e-4), _r(True, 2, 1e-5, 1e-7)])
    res = m._solve_free_ml(None, TOLS, F)
    assert res.converged and res.iterations == 25
    assert [c[0] for c in m.solver.calls] == [(2,), (), ()]


@pytest.mark.parametrize("ends", [[CLOSE, 1.2 * CLOSE],  # |R| did not fall: no second extension
                                  [CLOSE, 0.5 * CLOSE, 0.25 * CLOSE],  # at most ML_FINISH_EXTENSIONS
                                  [3 * CLOSE]])  # outside the loose tolerances: no extension
def test_the_joint_newtons_extensions_stop_when_it_no_longer_converges(ends):
    x0, committed = 0.2, 0.1
    joint = [_r(False, 8, rn, 1e-4) for rn in ends]
    m = _SearchStub([STALL, *joint, _r(True, 6, 0.5, 0.2 * ML_NEAR * F), _r(True, 2, 1e-5, 1e-7)],
                    x0=x0, committed=committed)
    res = m._solve_free_ml(None, TOLS, F)
    assert res.converged and len(joint) <= 1 + ML_FINISH_EXTENSIONS
    calls = m.solver.calls
    assert [c[0] for c in calls] == [(2,), *[()] * len(joint), (2,), ()]
    assert calls[1 + len(joint)][1] == pytest.approx(0.5 * (x0 + committed))  # then the retreat


@pytest.mark.parametrize("rn, g3", [(3 * ML_STALL_R * F, -0.5 * ML_NEAR * F),  # field residual too large
                                    (0.5 * ML_STALL_R * F, -2 * ML_NEAR * F)])  # ML force not near the root
def test_a_stalled_evaluation_far_from_equilibrium_retreats_directly(rn, g3):
    m = _SearchStub([_r(False, 15, rn, g3), _r(True, 6, 0.5, 0.2 * ML_NEAR * F), _r(True, 2, 1e-5, 1e-7)])
    res = m._solve_free_ml(None, TOLS, F)
    assert res.converged
    assert [c[0] for c in m.solver.calls] == [(2,), (2,), ()]


class _PredictStub(Predictors):
    """Two nodal values, depths and ML; residual 0 only where u is the committed u (the geometric start)."""

    def __init__(self):
        self.cfg = SimpleNamespace(solver=SimpleNamespace(prefer_cycle_predictor=True))
        self.ml_free, self.hint_preferred = True, False
        arr = lambda v: SimpleNamespace(x=SimpleNamespace(array=np.array(v, float)))  # noqa: E731
        self.u, self.u_old, self.u_prev = arr([1.0, 1.0]), arr([1.0, 1.0]), arr([0.5, 0.5])
        self.par, self.par_prev = [0.3, 0.3, 0.2], [0.3, 0.3, 0.3]  # the secant continues ML by -0.1 mm
        self.c_par = [_Const(v) for v in self.par]
        self.c_depth = self.c_par[:2]
        self._step_len = 1.0
        self.hint = (np.array([0.1, 0.1]), [0.0, 0.0, 0.05])  # the previous cycle: ML +0.05 mm in this frame
        u = self.u
        self.solver = SimpleNamespace(
            residuals=lambda tgt: (float(np.abs(u.x.array - self.u_old.x.array).sum()), np.zeros(3)),
            merit=lambda rn, g: rn ** 2 + float(np.sum(g ** 2)))

    def _targets(self, kin):
        return [F, 0.0, 0.0]

    def predict_depths(self, kin, min_pen=2e-3):
        for c in self.c_depth:
            c.value = 0.31

    def match_force_depths(self, kin, max_it=25):
        return False


def test_the_geometric_start_takes_the_cycle_predictors_ml_position():
    """With a previous cycle's hint (a warm start's first cycle) the geometric / force starts begin at its ML,
    not at the secant's extrapolation (J2, h 2.5 mm, 24 frames, the first cycles of two worn updates: 591 -> 552 Newton iterations)."""
    m = _PredictStub()
    assert m.predict(None, 1.0) == "geometric"
    assert [c.value for c in m.c_par] == pytest.approx([0.31, 0.31, 0.25])
    m.hint = None  # no hint: the secant's ML, as before
    m.c_par[2].value = 0.2
    assert m.predict(None, 1.0) == "geometric" and m.c_par[2].value == pytest.approx(0.1)


# -- the coarse knee: the stalled-evaluation branch ends in the plain search's converged state


@pytest.fixture(scope="module")
def knee(tmp_path_factory):
    from conftest import amk_config, insert_mesh

    from tkrwear_cli.fem.knee import Kinematics

    cfg = amk_config(mesh={"size_contact_mm": 2.5}, material={"name": "j2"})
    frames = [(1, Kinematics(0.0, 800.0, 0.0, 0.0))]
    return cfg, insert_mesh(tmp_path_factory, cfg), frames


def test_the_stalled_evaluation_branch_gives_the_plain_searchs_state(knee, monkeypatch):
    """The first held evaluation of each (sub)step stopped at |R| <= ML_STALL_R x F and reported stalled: the joint Newton
    finishes from there (the branch is counted); the records equal the plain search's to the Newton's
    tolerances (both runs without cut-backs, so the committed friction history is the same)."""
    from tkrwear_cli.fem.bordered import BorderedNewton
    from tkrwear_cli.fem.knee import run_knee_gait

    cfg, msh, frames = knee
    plain = run_knee_gait(cfg, msh, frames=frames, cycles=1)
    fired, first = [], {"held": True}
    solve, stalled = BorderedNewton.solve, ml_search._stalled_near_root

    def cut_first_held(self, targets, *a, **kw):
        if not kw.get("held"):
            first["held"] = True  # a joint Newton ends the (sub)step's search: cut the next one's first evaluation
        elif first["held"]:
            first["held"] = False
            loose = ML_STALL_R * targets[0]  # stop where a real stall stops: |R|, |G| <= ML_STALL_R x F
            r = solve(self, targets, *a, **{**kw, "tol_r": loose, "tol_g": [loose] * self.m})
            if r.converged and abs(r.g_residuals[2]) <= ML_NEAR * targets[0]:
                return BorderedResult(False, r.iterations, r.residual_norm, r.g_residuals, "max iterations")
            rest = solve(self, targets, *a, **kw)  # not a stall case: the evaluation goes on as usual
            return BorderedResult(rest.converged, r.iterations + rest.iterations, rest.residual_norm,
                                  rest.g_residuals, rest.reason)
        return solve(self, targets, *a, **kw)

    def count(br, F):
        fired.append(stalled(br, F))
        return fired[-1]

    monkeypatch.setattr(BorderedNewton, "solve", cut_first_held)
    monkeypatch.setattr(ml_search, "_stalled_near_root", count)
    fast = run_knee_gait(cfg, msh, frames=frames, cycles=1)
    assert plain.error is None and fast.error is None and sum(fired) >= 2, fired  # seating pre-steps and the frame
    for a, b in zip(plain.records, fast.records, strict=True):
        Fs = max(a.axial_force_n, 100.0)
        assert a.substeps == b.substeps == 1
        for r in (a, b):
            assert abs(r.force_residual_n) <= 1e-6 * Fs and abs(r.ml_force_residual_n) <= 5e-6 * Fs
        # measured: ML 9e-10 mm, AP 2e-8 um, depth 3e-12 mm, medial force 1.4e-7 N apart
        assert abs(a.ml_translation_mm - b.ml_translation_mm) <= 1e-6
        for k in ("ap_micromotion_medial_um", "ap_micromotion_lateral_um", "depth_medial_mm", "depth_lateral_mm",
                  "medial_force_n", "max_pressure_backside_mpa"):
            va, vb = getattr(a, k), getattr(b, k)
            assert abs(va - vb) <= 1e-6 * abs(va) + 1e-6, (k, a.frame, va, vb)
