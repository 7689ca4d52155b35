"""Bordered Newton (tkrwear_cli/fem/bordered.py): held parameters, the reduced sensitivity and the
bracketed scalar root step.

The field problem is linear, -lap u + u = p1 + p2 x on the unit square (natural boundary
conditions), with the border equations G1 = int u = g1 and G2 = int x u = g2: Newton is exact
in one step, and the derivative of G2 along the (R = 0, G1 = g1) path is constant, so a finite
difference checks ``reduced_sensitivity`` to round-off.
"""

import math

import pytest

import dolfinx_solver  # noqa: F401  (before dolfinx)
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI

from tkrwear_cli.fem.bordered import BorderedNewton, decreasing_root_step

G1, G2 = 0.3, 0.1


def _problem(prefix):
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v, du = fem.Function(V), ufl.TestFunction(V), ufl.TrialFunction(V)
    c = [fem.Constant(msh, 0.0), fem.Constant(msh, 0.0)]
    p = [ufl.variable(ci) for ci in c]
    x = ufl.SpatialCoordinate(msh)
    r = ufl.inner(ufl.grad(u), ufl.grad(v)) + u * v - (p[0] + p[1] * x[0]) * v
    R = r * ufl.dx
    G = [u * ufl.dx, x[0] * u * ufl.dx]
    sol = BorderedNewton(u, R, ufl.derivative(R, u, du), c, [ufl.diff(r, pj) * ufl.dx for pj in p], G,
                         [ufl.derivative(g, u, v) for g in G], [[None, None], [None, None]], prefix,
                         max_param_step=1e3)
    return sol, u, c


def test_bordered_newton_solves_a_linear_bordered_system_in_one_step():
    sol, u, c = _problem("tb_all_")
    res = sol.solve([G1, G2], tol_r=1e-11, tol_g=[1e-12, 1e-12])
    assert res.converged and res.iterations == 1
    assert abs(res.g_residuals[0]) < 1e-12 and abs(res.g_residuals[1]) < 1e-12
    # test function v = 1 in the discrete equations: int u = int (p1 + p2 x) = p1 + p2 / 2
    f_int = float(c[0].value) + float(c[1].value) / 2
    assert f_int == pytest.approx(G1, abs=1e-10)


def test_held_parameter_and_reduced_sensitivity_match_a_finite_difference():
    sol, u, c = _problem("tb_held_")
    c[1].value = 0.4
    res = sol.solve([G1, G2], tol_r=1e-11, tol_g=[1e-12, 1e-12], held=[1])
    assert res.converged and float(c[1].value) == 0.4  # held
    assert abs(res.g_residuals[0]) < 1e-12  # the free equation is met; G2 is not solved
    g2_a = res.g_residuals[1]
    dg, dpa = sol.reduced_sensitivity([1])
    delta = 0.05
    c[1].value = 0.4 + delta
    res_b = sol.solve([G1, G2], tol_r=1e-11, tol_g=[1e-12, 1e-12], held=[1], min_it=1)
    fd = (res_b.g_residuals[1] - g2_a) / delta
    assert dg.shape == (1, 1) and dg[0, 0] == pytest.approx(fd, rel=1e-9)
    assert dpa[0, 0] == pytest.approx(-0.5, rel=1e-9)  # int (p1 + p2 x) = p1 + p2 / 2 stays G1


def test_sensitivity_step_lands_on_the_equilibrium_path():
    sol, u, c = _problem("tb_step_")
    c[1].value = 0.4
    sol.solve([G1, G2], tol_r=1e-11, tol_g=[1e-12, 1e-12], held=[1], min_it=1)
    assert sol.add_sensitivity_step([1], [0.25])
    assert float(c[1].value) == pytest.approx(0.65, abs=1e-15)
    rn, g = sol.residuals([G1, G2])
    assert rn < 1e-11 and abs(g[0]) < 1e-12  # linear problem: the tangent predictor is exact


def test_decreasing_root_step_cases():
    # Newton inside the bracket is taken
    assert decreasing_root_step(0.5, 1.0, -4.0, (0.0, 3.0), (1.0, -2.0), 0.2) == pytest.approx(0.75)
    # Newton outside the bracket: regula falsi, kept 10 % inside the bracket
    x = decreasing_root_step(0.5, 1.0, -0.1, (0.0, 3.0), (1.0, -2.0), 0.2)
    assert x == pytest.approx(0.6)
    x = decreasing_root_step(0.9, 1e-6, -1e-9, (0.9, 1e-6), (1.0, -100.0), 0.2)
    assert x == pytest.approx(0.91)
    # one side open: the Newton step capped, and a step of max_step towards the root when f' >= 0
    assert decreasing_root_step(0.0, 5.0, -1.0, (0.0, 5.0), None, 0.2) == pytest.approx(0.2)
    assert decreasing_root_step(0.0, -5.0, 3.0, None, (0.0, -5.0), 0.2) == pytest.approx(-0.2)
    assert decreasing_root_step(0.0, 1.0, -10.0, (0.0, 1.0), None, 0.2) == pytest.approx(0.1)


@pytest.mark.parametrize("root", [-0.7, 0.013, 0.9])
def test_decreasing_root_step_finds_the_root_of_a_step_like_monotone_function(root):
    """A plateau-and-cliff response (the ML force of a coarse contact) with a misleading slope."""
    def f(x):
        return -30.0 * math.atan(200.0 * (x - root)) - 2.0 * (x - root)

    def slope(x):  # the tangent seen on the plateaus is ~ 100x too flat
        return -2.0 - 6000.0 / (1.0 + (200.0 * (x - root)) ** 2)

    x, below, above = 0.0, None, None
    for n in range(60):
        fx = f(x)
        if abs(fx) <= 1e-9:
            break
        if fx > 0 and (below is None or x > below[0]):
            below = (x, fx)
        if fx < 0 and (above is None or x < above[0]):
            above = (x, fx)
        x = decreasing_root_step(x, fx, slope(x), below, above, 0.5)
    assert abs(f(x)) <= 1e-9 and abs(x - root) < 1e-10
    assert n < 30, n


def test_scalar_terms_add_a_spring_on_a_parameter():
    """``scalar_terms`` with a spring alone: G1 = int u = g1 and G2 = int u + F_r(p2) = g2, F_r the soft-tissue
    restraint's AP spring (k = 2, free zone +-0.1: loading.iso14243.restraint_force, slope restraint_stiffness in
    D). Testing with v = 1 gives int u = p1 + p2 / 2 exactly, so the spring carries F_r = g2 - g1 and the
    analytic answer is p2 = gap + (g1 - g2) / k beyond the free zone (a linear spring loaded by a force)."""
    import numpy as np

    from tkrwear_cli.loading.iso14243 import SoftTissueRestraint, restraint_force, restraint_stiffness

    k, gap = 2.0, 0.1
    spring = SoftTissueRestraint(k, 0.0, gap, 0.0, source="test")

    def terms(p):
        f, _ = restraint_force(p[1], 0.0, spring)
        dk, _ = restraint_stiffness(p[1], 0.0, spring)
        return np.array([0.0, f]), np.array([[0.0, 0.0], [0.0, dk]])

    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v, du = fem.Function(V), ufl.TestFunction(V), ufl.TrialFunction(V)
    c = [fem.Constant(msh, 0.0), fem.Constant(msh, 0.2)]  # p2 starts beyond the free zone (else no pivot)
    p = [ufl.variable(ci) for ci in c]
    x = ufl.SpatialCoordinate(msh)
    r = ufl.inner(ufl.grad(u), ufl.grad(v)) + u * v - (p[0] + p[1] * x[0]) * v
    R = r * ufl.dx
    G = [u * ufl.dx, u * ufl.dx]
    sol = BorderedNewton(u, R, ufl.derivative(R, u, du), c, [ufl.diff(r, pj) * ufl.dx for pj in p], G,
                         [ufl.derivative(g, u, v) for g in G], [[None, None], [None, None]], "tb_spring_",
                         max_param_step=1e3, scalar_terms=terms)
    g2 = G1 - 0.7  # the spring pushes back with -0.7
    res = sol.solve([G1, g2], tol_r=1e-11, tol_g=[1e-12, 1e-12])
    assert res.converged and res.iterations == 1  # linear beyond the free zone: one exact step
    p2 = gap + 0.7 / k
    assert float(c[1].value) == pytest.approx(p2, abs=1e-12)
    assert float(c[0].value) + float(c[1].value) / 2 == pytest.approx(G1, abs=1e-12)
    assert sol.functionals()[1] - sol.functionals()[0] == pytest.approx(-0.7, abs=1e-12)  # = F_r(p2)
    assert sol.border_matrix()[1, 1] == -k


def test_on_iterate_updates_a_multiplier_inside_the_newton_loop():
    """An augmented-Lagrangian style hook: lam <- (lam + LAM) / 2 at each near-converged iterate until
    the change is below 1e-9. The problem is linear, so every Newton step is exact: each update
    costs exactly one iteration, and the converged state solves the problem at the final lam
    (int u = p1 + p2 / 2 + lam = G1)."""
    msh = mesh.create_unit_square(MPI.COMM_WORLD, 8, 8)
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, v = fem.Function(V), ufl.TestFunction(V)
    c = [fem.Constant(msh, 0.0), fem.Constant(msh, 0.0)]
    lam, target = fem.Constant(msh, 0.0), 0.2
    x = ufl.SpatialCoordinate(msh)
    p = [ufl.variable(ci) for ci in c]
    du = ufl.TrialFunction(u.function_space)
    r = ufl.inner(ufl.grad(u), ufl.grad(v)) + u * v - (p[0] + p[1] * x[0] + lam) * v
    R = r * ufl.dx
    G = [u * ufl.dx, x[0] * u * ufl.dx]
    sol = BorderedNewton(u, R, ufl.derivative(R, u, du), c, [ufl.diff(r, pj) * ufl.dx for pj in p], G,
                         [ufl.derivative(g, u, v) for g in G], [[None, None], [None, None]], "tb_hook3_",
                         max_param_step=1e3)
    updates = []

    def hook():
        new = 0.5 * (float(lam.value) + target)
        if abs(new - float(lam.value)) <= 1e-9:
            return False
        lam.value = new
        updates.append(new)
        return True

    res = sol.solve([G1, G2], tol_r=1e-11, tol_g=[1e-12, 1e-12], max_it=60, on_iterate=hook)
    assert res.converged
    n = len(updates)
    # update k changes lam by LAM / 2^k; the hook stops at the first change 0.2 / 2^(n+1) <= 1e-9
    assert n == math.ceil(math.log2(target / 1e-9)) - 1
    assert res.iterations == n + 1  # one exact Newton step per update, and one after the last
    lam_f = float(lam.value)
    assert abs(lam_f - target) <= 2e-9
    assert float(c[0].value) + float(c[1].value) / 2 + lam_f == pytest.approx(G1, abs=1e-10)
