"""regula_falsi: bracketed roots of monotone and flat-sided functions."""

import math

import pytest
from hypothesis import given, settings, strategies as st

from tkrwear_cli.contact.roots import regula_falsi
from tkrwear_cli.errors import ConvergenceError


@settings(max_examples=200, deadline=None)
@given(root=st.floats(-50, 50), slope=st.floats(1e-3, 1e3), cubic=st.floats(0, 10),
       left=st.floats(1e-3, 100), right=st.floats(1e-3, 100))
def test_the_root_of_a_monotone_cubic_meets_the_force_test(root, slope, cubic, left, right):
    f = lambda x: slope * (x - root) + cubic * (x - root) ** 3  # noqa: E731
    a, b = root - left, root + right
    calls = []
    c = regula_falsi(lambda x: calls.append(x) or f(x), a, f(a), b, f(b), ftol=1e-9 * slope, xtol=1e-15)
    assert abs(f(c)) <= 1e-9 * slope or abs(c - root) <= 4e-15 * max(1.0, abs(root))
    assert min(a, b) <= c <= max(a, b)
    # the bisection safeguard at least halves the bracket every 4 evaluations, so it is within 1e-10 (where
    # |f| <= 1e-9 slope) after 4 log2(width / 1e-10) of them; maxiter (400) alone would not be reached either
    assert len(calls) <= 4 * math.ceil(math.log2((left + right) / 1e-10)) + 4


def test_a_step_function_ends_on_the_bracket_end_with_the_smaller_value():
    # no point meets |f| <= 1e-12, so the bracket narrows onto the jump at 0.3 and the smaller end is returned
    f = lambda x: -1.0 if x < 0.3 else 2.0  # noqa: E731
    c = regula_falsi(f, 0.0, -1.0, 1.0, 2.0, ftol=1e-12, xtol=1e-12)
    assert abs(c - 0.3) <= 2e-12 and f(c) == -1.0


def test_too_few_evaluations_raise():
    f = lambda x: math.atan(x - 0.123456789)  # noqa: E731
    with pytest.raises(ConvergenceError, match="root not converged in 3 iterations"):
        regula_falsi(f, -10.0, f(-10.0), 10.0, f(10.0), ftol=0.0, xtol=0.0, maxiter=3)
