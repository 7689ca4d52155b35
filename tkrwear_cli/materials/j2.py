"""Rate-independent J2 (von Mises) plasticity with isotropic piecewise-linear hardening.

Seed thesis 3.2.2 (Bergstrom et al.): E = 1051 MPa, nu = 0.46 and the hardening table
(Table 3). The table's strain column is printed in "%"; read as percent the first hardening
slope (21.4 - 12.1) / 0.0003 = 31 GPa would be thirty times E, so it is read as TRUE
plastic strain (dimensionless), errata item 1:

    p      0     0.03  0.11  0.55  0.98  1.09  1.34
    sy    12.1   21.4  23.8  44    92.4  135   515    MPa

The yield stress sigma_y(p) is the linear interpolation of the table; beyond the last
point the last segment is extrapolated linearly (slope 1520 MPa).

Return mapping (radial return, exact for piecewise-linear hardening)
--------------------------------------------------------------------
With G, K the shear and bulk moduli, the elastic trial state is

    s_tr = 2G dev(eps - eps_p_old),   q_tr = sqrt(3/2) |s_tr|,   f_tr = q_tr - sigma_y(p_old).

If f_tr <= 0 the step is elastic. Otherwise the increment dp >= 0 of the accumulated plastic
strain solves

    f(dp) = q_tr - 3G dp - sigma_y(p_old + dp) = 0,

which is strictly decreasing in dp (all slopes H > 0). f is evaluated at every table
breakpoint above p_old; the root lies in the first segment [p_j, p_j+1] at whose right end
f < 0 (the last segment is open-ended), where sigma_y = sy_j + H_j (p - p_j) is linear and

    p_new = (q_tr + 3G p_old - sy_j + H_j p_j) / (3G + H_j)

is exact (no local Newton iteration). With n = s_tr / |s_tr|:

    s = (1 - 3G dp / q_tr) s_tr,   eps_p = eps_p_old + sqrt(3/2) dp n,
    sigma = s + K tr(eps) 1.

Consistent tangent (Simo and Taylor 1985; Simo and Hughes 1998, box 3.2)
------------------------------------------------------------------------

    C_alg = 3K P_vol + 2G theta P_dev - 2G theta_bar n (x) n,
    theta = 1 - 3G dp / q_tr,   theta_bar = 1 / (1 + H_j / (3G)) - (1 - theta),

with H_j the slope of the segment that contains p_new. State per point (7 values): the
plastic strain in Mandel notation (6) followed by p (1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.materials.base import check_inputs, check_range
from tkrwear_cli.materials.tensors import P_DEV, P_VOL, SQRT3_2, deviator, lame_moduli, \
    isotropic_stiffness, trace

#: Seed Table 3, read as true plastic strain (errata item 1).
TABLE3_PLASTIC_STRAIN = (0.0, 0.03, 0.11, 0.55, 0.98, 1.09, 1.34)
TABLE3_YIELD_STRESS_MPA = (12.1, 21.4, 23.8, 44.0, 92.4, 135.0, 515.0)


@dataclass(frozen=True)
class HardeningTable:
    """Piecewise-linear isotropic hardening sigma_y(p), linear extrapolation past the last point.

    Parameters
    ----------
    plastic_strain : tuple of float
        Accumulated true plastic strain p at the breakpoints (dimensionless), starting at 0,
        strictly increasing, at least two points.
    yield_stress_mpa : tuple of float
        sigma_y at the breakpoints (MPa), positive and strictly increasing (positive
        hardening slopes: softening is refused because the return map would not be unique).
    """

    plastic_strain: tuple = TABLE3_PLASTIC_STRAIN
    yield_stress_mpa: tuple = TABLE3_YIELD_STRESS_MPA

    def __post_init__(self):
        p = np.asarray(self.plastic_strain, dtype=float)
        s = np.asarray(self.yield_stress_mpa, dtype=float)
        if p.ndim != 1 or p.shape != s.shape or p.size < 2:
            raise TkrwearError("HardeningTable: 'plastic_strain' and 'yield_stress_mpa' must be "
                               "1-D of equal length >= 2")
        if p[0] != 0.0 or np.any(np.diff(p) <= 0.0) or not np.all(np.isfinite(p)):
            raise TkrwearError("HardeningTable: 'plastic_strain' must start at 0 and increase "
                               f"strictly, got {tuple(p)}")
        if s[0] <= 0.0 or np.any(np.diff(s) <= 0.0) or not np.all(np.isfinite(s)):
            raise TkrwearError("HardeningTable: 'yield_stress_mpa' must be > 0 and increase "
                               f"strictly (hardening slope > 0), got {tuple(s)}")
        object.__setattr__(self, "plastic_strain", tuple(float(x) for x in p))
        object.__setattr__(self, "yield_stress_mpa", tuple(float(x) for x in s))

    @property
    def slopes_mpa(self) -> np.ndarray:
        """Hardening slopes H_j = d sigma_y / d p of the segments (MPa), shape (n_points - 1,)."""
        return np.diff(self.yield_stress_mpa) / np.diff(self.plastic_strain)

    def segment(self, p: np.ndarray) -> np.ndarray:
        """Index j of the segment [p_j, p_j+1) that contains p (last segment open-ended)."""
        bp = np.asarray(self.plastic_strain)
        j = np.searchsorted(bp, np.asarray(p, dtype=float), side="right") - 1
        return np.clip(j, 0, bp.size - 2)

    def yield_stress(self, p: np.ndarray) -> np.ndarray:
        """sigma_y(p) in MPa: linear interpolation, linear extrapolation past the last point."""
        p = np.asarray(p, dtype=float)
        j = self.segment(p)
        bp = np.asarray(self.plastic_strain)
        sy = np.asarray(self.yield_stress_mpa)
        return sy[j] + self.slopes_mpa[j] * (p - bp[j])


@dataclass(frozen=True)
class J2Plasticity:
    """Small-strain J2 plasticity, isotropic hardening, exact radial return (module docstring).

    Parameters
    ----------
    E_mpa : float
        Young's modulus in MPa, in (0, 1e6]. Default 1051 MPa (seed 3.2.2).
    nu : float
        Poisson's ratio in (-1, 0.5). Default 0.46.
    hardening : HardeningTable
        sigma_y(p); default seed Table 3 read as true plastic strain.
    """

    E_mpa: float = 1051.0
    nu: float = 0.46
    hardening: HardeningTable = field(default_factory=HardeningTable)
    name: ClassVar[str] = "j2"
    n_state: ClassVar[int] = 7

    def __post_init__(self):
        check_range("J2Plasticity", "E_mpa", self.E_mpa, 0.0, 1e6, lo_open=True)
        check_range("J2Plasticity", "nu", self.nu, -1.0, 0.5, lo_open=True, hi_open=True)
        if not isinstance(self.hardening, HardeningTable):
            raise TkrwearError("J2Plasticity: parameter 'hardening' must be a HardeningTable")

    def elastic_tangent(self) -> np.ndarray:
        """Elastic stiffness 3K P_vol + 2G P_dev (6x6, MPa)."""
        return isotropic_stiffness(self.E_mpa, self.nu)

    def initial_state(self, n_points: int) -> np.ndarray:
        """Zero plastic strain and p = 0, shape (n_points, 7)."""
        return np.zeros((int(n_points), 7))

    def _return_p(self, q_tr: np.ndarray, p_old: np.ndarray, G: float):
        """Exact p_new and its segment index for points with f_tr > 0 (see module docstring)."""
        bp = np.asarray(self.hardening.plastic_strain)
        sy = np.asarray(self.hardening.yield_stress_mpa)
        H = self.hardening.slopes_mpa
        # j = number of breakpoints k >= 1 with f(p_k) > 0 (f(p_k) > 0 for p_k <= p_old too)
        j = np.zeros(q_tr.shape, dtype=int)
        for k in range(1, bp.size):
            f_k = q_tr - 3.0 * G * (bp[k] - p_old) - sy[k]
            j += (f_k > 0.0) | (bp[k] <= p_old)
        j = np.minimum(j, bp.size - 2)
        Hj = H[j]
        p_new = (q_tr + 3.0 * G * p_old - sy[j] + Hj * bp[j]) / (3.0 * G + Hj)
        return p_new, Hj

    def constitutive_update(self, eps, state_old, dt_s: float = 0.0):
        """Radial return; returns (sigma (n,6) MPa, consistent tangent (n,6,6) MPa, state (n,7))."""
        eps, state_old = check_inputs("J2Plasticity", eps, state_old, 7, dt_s)
        G, K = lame_moduli(self.E_mpa, self.nu)
        eps_p_old = state_old[:, :6]
        p_old = state_old[:, 6]

        s_tr = 2.0 * G * deviator(eps - eps_p_old)
        norm_s = np.linalg.norm(s_tr, axis=1)
        q_tr = SQRT3_2 * norm_s
        sy_old = self.hardening.yield_stress(p_old)
        f_tr = q_tr - sy_old
        # a point left on the yield surface by the last return has f_tr ~ +-1e-16 sy at zero
        # increment: it is elastic until it is loaded beyond round-off (first-iteration tangent)
        plastic = f_tr > 1e-12 * sy_old

        n_pts = eps.shape[0]
        dp = np.zeros(n_pts)
        H = np.zeros(n_pts)
        if np.any(plastic):
            p_new_pl, H_pl = self._return_p(q_tr[plastic], p_old[plastic], G)
            dp[plastic] = np.maximum(p_new_pl - p_old[plastic], 0.0)
            H[plastic] = H_pl

        n_dir = np.zeros_like(s_tr)
        n_dir[plastic] = s_tr[plastic] / norm_s[plastic, None]
        theta = np.ones(n_pts)
        theta[plastic] = 1.0 - 3.0 * G * dp[plastic] / q_tr[plastic]
        theta_bar = np.zeros(n_pts)
        theta_bar[plastic] = 1.0 / (1.0 + H[plastic] / (3.0 * G)) - (1.0 - theta[plastic])

        sigma = theta[:, None] * s_tr + (K * trace(eps))[:, None] * np.array([1, 1, 1, 0, 0, 0.0])
        # elastic points (theta 1, theta_bar 0): the general expression below reduces bitwise to this
        tangent = np.empty((n_pts, 6, 6))
        tangent[:] = 3.0 * K * P_VOL + 2.0 * G * P_DEV
        if np.any(plastic):
            npl = n_dir[plastic]
            tangent[plastic] = (3.0 * K * P_VOL)[None] + (2.0 * G * theta[plastic])[:, None, None] * P_DEV[None] \
                - (2.0 * G * theta_bar[plastic])[:, None, None] * np.einsum("ni,nj->nij", npl, npl)

        state_new = np.empty_like(state_old)
        state_new[:, :6] = eps_p_old + (SQRT3_2 * dp)[:, None] * n_dir
        state_new[:, 6] = p_old + dp
        return sigma, tangent, state_new
