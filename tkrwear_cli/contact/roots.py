"""A bracketed scalar root (the rigid fast path's equilibria: :mod:`tkrwear_cli.contact.knee_rigid`,
:mod:`tkrwear_cli.contact.knee_force`)."""

from __future__ import annotations

import numpy as np

from tkrwear_cli.errors import ConvergenceError


def regula_falsi(fun, a, fa, b, fb, ftol, xtol, maxiter=400):
    """Root of a scalar function in a sign-changing bracket: Illinois regula falsi.

    The secant point ``c = (f(a) b - f(b) a) / (f(a) - f(b))`` replaces the end whose ``f`` has the sign of
    ``f(c)``; the end kept twice in a row has its ``f`` halved (Illinois), and every fourth point is a
    bisection when the bracket has not halved in the last four.

    Parameters
    ----------
    fun : callable float -> float
    a, fa, b, fb : the bracket's ends and ``fun`` there, of opposite signs
    ftol : stop when ``|fun(c)| <= ftol`` (the units of ``fun``)
    xtol : stop when ``|b - a| <= xtol max(1, |c|)`` (the units of ``a``, relative)
    maxiter : evaluations at most

    Returns
    -------
    float
        ``c`` with ``|fun(c)| <= ftol``, else the end of the narrowed bracket with the smaller ``|f|``.

    Raises
    ------
    ConvergenceError
        Neither test met within ``maxiter`` evaluations.
    """
    side = 0
    width = abs(b - a)
    abs_fa, abs_fb = abs(fa), abs(fb)  # the ends' own |f|; fa, fb are the Illinois-scaled ones
    for it in range(maxiter):
        c = (fa * b - fb * a) / (fa - fb)
        if not (min(a, b) < c < max(a, b)) or (it % 4 == 3 and abs(b - a) > 0.5 * width):
            c = 0.5 * (a + b)
        if it % 4 == 3:
            width = abs(b - a)
        fc = fun(c)
        if abs(fc) <= ftol:
            return c
        if np.sign(fc) == np.sign(fb):
            b, fb, abs_fb = c, fc, abs(fc)
            if side == -1:
                fa *= 0.5
            side = -1
        else:
            a, fa, abs_fa = c, fc, abs(fc)
            if side == 1:
                fb *= 0.5
            side = 1
        if abs(b - a) <= xtol * max(1.0, abs(c)):
            break
    else:
        raise ConvergenceError(f"root not converged in {maxiter} iterations (|f| = {abs(fc):.3g})")
    return a if abs_fa <= abs_fb else b
