"""Rotation matrices about the frame axes, for NumPy angles and UFL expressions alike.

Right-handed, active rotations (a vector is turned by +a about the axis):

.. math:: R_x(a) = \\begin{pmatrix}1&0&0\\\\0&c&-s\\\\0&s&c\\end{pmatrix},\\quad
          R_y(a) = \\begin{pmatrix}c&0&s\\\\0&1&0\\\\-s&0&c\\end{pmatrix},\\quad
          R_z(a) = \\begin{pmatrix}c&-s&0\\\\s&c&0\\\\0&0&1\\end{pmatrix}

with c = cos a, s = sin a (a in rad). One convention for the rigid-body fast path and the FE gait.
"""

from __future__ import annotations

import math

import numpy as np


def _is_ufl(a) -> bool:
    """A UFL expression (a ``fem.Constant`` included), not a number."""
    if isinstance(a, (int, float, np.floating, np.integer)):
        return False
    import ufl

    return isinstance(a, ufl.core.expr.Expr)


def _build(a, rows):
    if _is_ufl(a):
        import ufl

        c, s = ufl.cos(a), ufl.sin(a)
        return ufl.as_matrix(rows(c, s))
    c, s = math.cos(a), math.sin(a)
    return np.array(rows(c, s), dtype=float)


def rx(a):
    """:math:`R_x(a)` (NumPy array for a number, UFL matrix for a UFL expression)."""
    return _build(a, lambda c, s: [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a):
    """:math:`R_y(a)`."""
    return _build(a, lambda c, s: [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a):
    """:math:`R_z(a)`."""
    return _build(a, lambda c, s: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
