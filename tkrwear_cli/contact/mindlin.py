"""Mindlin / Cattaneo partial slip of a sphere on a half-space, and the figures read from nodal fields.

A rigid sphere (radius R, mm) pressed by P (N) on an elastic half-space (E MPa, nu) makes a Hertz
contact of radius a = (3 P R / (4 E*))^(1/3) mm, E* = E / (1 - nu^2), peak p0 = 3 P / (2 pi a^2) MPa.
A tangential force Q < mu P (N) along x, applied after P with friction coefficient mu, leaves a
central stick zone of radius (Mindlin 1949; Johnson, *Contact Mechanics*, 1985, sec. 7.2)

.. math:: c = a\\, (1 - Q / (\\mu P))^{1/3}

with the tangential traction (MPa, along x) of Cattaneo

.. math:: q(r) = \\mu p_0 \\sqrt{1 - r^2/a^2} - [r < c]\\, \\frac{c}{a}\\, \\mu p_0 \\sqrt{1 - r^2/c^2}

and the tangential approach of the sphere to a remote point of the half-space (mm)

.. math:: \\delta(Q) = \\frac{3 \\mu P (2 - \\nu)}{16\\, G\\, a} \\left[1 - (1 - Q/(\\mu P))^{2/3}\\right],
          \\qquad G = E / (2 (1 + \\nu)).

Unloading from Q* (Mindlin & Deresiewicz 1953) traces
``delta(Q) = delta(Q*) - 2 delta((Q* - Q) / 2)`` for Q* >= Q >= -Q*.

Assumption (labelled): these neglect the normal-tangential coupling of a rigid sphere on a
compressible half-space (Dundurs beta = (1 - 2 nu) / (2 (1 - nu)), 0.074 at nu = 0.46). The
benchmark applies P without friction, so no radial friction traction is locked in during the
normal loading; the remaining coupling during the tangential loading is in its error figures.
"""

from __future__ import annotations

import math

import numpy as np


def hertz_contact(load_n: float, radius_mm: float, e_mpa: float, nu: float) -> tuple[float, float]:
    """(a_mm, p0_mpa) of a rigid sphere on a half-space (module docstring)."""
    e_star = e_mpa / (1 - nu**2)
    a = (3 * load_n * radius_mm / (4 * e_star)) ** (1 / 3)
    return a, 3 * load_n / (2 * math.pi * a * a)


def stick_radius_mm(a_mm: float, q_over_mu_p: float) -> float:
    """Mindlin's stick radius c = a (1 - Q / (mu P))^(1/3) (mm)."""
    return a_mm * max(1.0 - q_over_mu_p, 0.0) ** (1 / 3)


def cattaneo_traction_mpa(r_mm, a_mm: float, c_mm: float, mu: float, p0_mpa: float) -> np.ndarray:
    """Cattaneo's tangential traction q(r) (MPa) at radii r (mm) (module docstring)."""
    r = np.asarray(r_mm, float)
    q = mu * p0_mpa * np.sqrt(np.clip(1 - (r / a_mm) ** 2, 0.0, None))
    if c_mm > 0:
        q = q - (r < c_mm) * (c_mm / a_mm) * mu * p0_mpa * np.sqrt(np.clip(1 - (r / c_mm) ** 2, 0.0, None))
    return q


def mindlin_travel_mm(q_n: float, mu: float, load_n: float, a_mm: float, e_mpa: float, nu: float) -> float:
    """Mindlin's tangential approach delta(Q) (mm) for monotonic loading 0 <= Q < mu P."""
    g = e_mpa / (2 * (1 + nu))
    return 3 * mu * load_n * (2 - nu) / (16 * g * a_mm) * (1 - max(1 - q_n / (mu * load_n), 0.0) ** (2 / 3))


def unloading_travel_mm(q_n: float, q_star_n: float, mu: float, load_n: float, a_mm: float, e_mpa: float,
                        nu: float) -> float:
    """Mindlin-Deresiewicz unloading branch from Q* down to Q (mm): delta* - 2 delta((Q* - Q) / 2)."""
    d = lambda q: mindlin_travel_mm(q, mu, load_n, a_mm, e_mpa, nu)  # noqa: E731
    return d(q_star_n) - 2 * d((q_star_n - q_n) / 2)


def stick_slip_figures(points_mm, nodal_area_mm2, pressure_mpa, shear_mpa, slip_mm, mu: float,
                       area_factor: float = 2.0, rtol: float = 1e-6) -> dict:
    """Stick radius and slips read from the nodal fields of one converged step.

    A node sticks when p > 0 and |t_T| < mu p (1 - rtol) (the return map puts sliding nodes at
    |t_T| = mu p to rounding). The stick radius is that of the circle of the same area,
    c = sqrt(area_factor * sum(A_i over stuck nodes) / pi) (mm; ``area_factor`` 2 for a half
    model). Returns c_mm, the number of stuck and sliding nodes, and the largest and mean slip
    magnitude over the step (mm) of each group.
    """
    p = np.asarray(pressure_mpa, float)
    t = np.linalg.norm(np.asarray(shear_mpa, float), axis=1)
    s = np.linalg.norm(np.asarray(slip_mm, float), axis=1)
    on = p > 0
    stuck = on & (t < mu * p * (1 - rtol))
    sliding = on & ~stuck
    c = math.sqrt(area_factor * float(np.sum(np.asarray(nodal_area_mm2)[stuck])) / math.pi)
    pick = lambda m, f: float(f(s[m])) if m.any() else 0.0  # noqa: E731
    return {"c_mm": c, "n_stuck": int(stuck.sum()), "n_sliding": int(sliding.sum()),
            "stuck_slip_max_mm": pick(stuck, np.max), "stuck_slip_mean_mm": pick(stuck, np.mean),
            "sliding_slip_max_mm": pick(sliding, np.max), "sliding_slip_mean_mm": pick(sliding, np.mean)}


def traction_errors(points_mm, pressure_mpa, shear_mpa, a_mm: float, c_mm: float, mu: float, p0_mpa: float) -> dict:
    """RMS of (t_x - q(r)) / (mu p0) over the contact nodes in the stick (r < c) and slip (c <= r < a) zones."""
    r = np.hypot(points_mm[:, 0], points_mm[:, 1])
    q = cattaneo_traction_mpa(r, a_mm, c_mm, mu, p0_mpa)
    e = (np.asarray(shear_mpa)[:, 0] - q) / (mu * p0_mpa)
    on = np.asarray(pressure_mpa) > 0
    rms = lambda m: float(np.sqrt(np.mean(e[m] ** 2))) if m.any() else float("nan")  # noqa: E731
    return {"rms_stick": rms(on & (r < c_mm)), "rms_slip": rms(on & (r >= c_mm) & (r < a_mm))}
