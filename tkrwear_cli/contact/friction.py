"""Friction laws by name: the regularised Coulomb law and an exact-stick return map with state.

``contact.friction_law`` selects one of :data:`FRICTION_LAWS` (a FEBio-style named registry);
:func:`make_contact_law` is the one builder of a run's contact law. Both laws share the
penalty normal contact of :class:`~tkrwear_cli.contact.penalty.PenaltyCoulomb`,
``p = k_n <g_act - g>`` (MPa), and one calling convention (UFL for the forms, NumPy for the
written fields), so the solvers call a law without knowing which one it is.

``"regularised"``: :class:`PenaltyCoulomb`, ``t_T = -mu p ds_T / sqrt(|ds_T|^2 + eps^2)`` on the
slip increment ds_T since the last converged step; no state; stuck nodes creep (a node whose
traction is below mu p must slip, by ``eps |t_T| / sqrt((mu p)^2 - |t_T|^2)`` per step).

``"return_map"``: :class:`ReturnMapCoulomb`, a tangential penalty with a radial return
(elasto-plastic analogy of friction, e.g. Wriggers, *Computational Contact Mechanics*, 2006,
sec. 5.2). With the committed tangential traction t_old (MPa, the law's state) projected on the
current tangent plane and the slip increment ds_T (mm) since the last converged step,

.. math:: t_{tr} = (I - n\\otimes n)\\,t_{old} - k_t\\, ds_T, \\qquad
          t_T = t_{tr} \\text{ if } |t_{tr}| \\le \\mu p, \\text{ else } \\mu p\\, t_{tr} / |t_{tr}|

A stuck point then moves relative to the rigid surface only by the elastic tangential
compliance ``|t_T| / k_t`` (mm) in total, not by a creep per step; a sliding point carries
``|t_T| = mu p`` exactly. The state is committed after a converged step and kept on a cut-back
(the adapter :class:`tkrwear_cli.fem.friction_state.FrictionState` holds it as a P1 vector
Function; with vertex quadrature a P1 function is exact at the quadrature points).

Assumption (labelled): the projection of t_old on the current tangent plane shortens it by
``1 - cos(theta)`` for a normal that turned by theta over the step (1.5e-6 of |t| at 0.1 deg);
it is not rescaled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ufl

from tkrwear_cli.contact.penalty import PenaltyCoulomb, _value

#: the friction laws by name (``contact.friction_law``)
FRICTION_LAWS = ("regularised", "return_map")

#: MPa, added under the square root of |t_trial| so that its derivative exists at t_trial = 0
_T_TINY_MPA = 1e-30


@dataclass(frozen=True)
class ReturnMapCoulomb:
    """Penalty normal contact and exact-stick Coulomb friction by a radial return (module docstring).

    Parameters
    ----------
    k_n : float or fem.Constant
        Normal penalty stiffness (N/mm^3).
    mu : float or fem.Constant
        Coulomb friction coefficient (-); a Constant may change between steps.
    k_t : float or fem.Constant
        Tangential penalty stiffness (N/mm^3): a stuck point slips |t_T| / k_t (mm) elastically.
    g_act_mm : float
        Activation gap (mm): the penalty acts for ``g < g_act``.
    """

    k_n: object
    mu: float
    k_t: object
    g_act_mm: float = 0.0
    has_state = True  #: the committed tangential traction (MPa) is carried across steps

    @property
    def _normal(self) -> PenaltyCoulomb:
        return PenaltyCoulomb(self.k_n, 0.0, 1.0, self.g_act_mm)

    # ---- UFL (the forms)
    def pressure_ufl(self, g):
        """p (MPa) of gap g (mm) as UFL."""
        return self._normal.pressure_ufl(g)

    def tangential_ufl(self, p, n, s_t, t_old):
        """t_T (MPa) of pressure p, normal n, slip increment s_t (mm) and committed traction t_old."""
        t0 = t_old - ufl.dot(t_old, n) * n
        tr = t0 - self.k_t * s_t
        norm = ufl.sqrt(ufl.dot(tr, tr) + _T_TINY_MPA**2)
        lim = self.mu * p
        return ufl.conditional(ufl.le(norm, lim), tr, lim * tr / norm)

    def stuck_ufl(self, g, n, s_t, t_old):
        """1 where the trial traction is inside the cone (a stuck point), else 0, as UFL."""
        t0 = t_old - ufl.dot(t_old, n) * n
        tr = t0 - self.k_t * s_t
        p = self.pressure_ufl(g)
        return ufl.conditional(ufl.And(ufl.gt(p, 0), ufl.le(ufl.sqrt(ufl.dot(tr, tr) + _T_TINY_MPA**2), self.mu * p)),
                               1.0, 0.0)

    def traction_ufl(self, g, n, s_t=None, t_old=None):
        """t = p n + t_T (MPa) as UFL; ``s_t`` None or mu = 0: frictionless."""
        p = self.pressure_ufl(g)
        if s_t is None or _value(self.mu) <= 0:
            return p * n
        if t_old is None:
            raise ValueError("return_map friction needs its committed traction t_old (a FrictionState)")
        return p * n + self.tangential_ufl(p, n, s_t, t_old)

    # ---- NumPy (written fields)
    def pressure_np(self, g) -> np.ndarray:
        """p (MPa) of gaps g (mm)."""
        return self._normal.pressure_np(g)

    def friction_np(self, pressure_mpa, slip_mm, t_old=None, normal=None) -> np.ndarray:
        """t_T (MPa) of pressures (n,), slip increments (n, 3), committed tractions and normals (n, 3)."""
        p = np.asarray(pressure_mpa, float)
        s = np.asarray(slip_mm, float)
        if _value(self.mu) <= 0:
            return np.zeros_like(s)
        t0 = np.zeros_like(s) if t_old is None else np.asarray(t_old, float)
        if normal is not None:
            t0 = t0 - np.sum(t0 * normal, axis=-1)[..., None] * normal
        tr = t0 - _value(self.k_t) * s
        norm = np.sqrt(np.sum(tr * tr, axis=-1) + _T_TINY_MPA**2)
        lim = _value(self.mu) * p
        scale = np.where(norm <= lim, 1.0, lim / norm)
        return scale[..., None] * tr

    def nodal_state(self, X, du, surface_gap, rigid_increment, t_old=None):
        """The law at nodes: gap_mm (n,), pressure_mpa (n,), slip_mm (n, 3), shear_traction_mpa (n, 3), normal (n, 3).

        As :meth:`PenaltyCoulomb.nodal_state`; ``t_old`` (n, 3) the committed traction (MPa) at the nodes.
        """
        g, nrm = surface_gap(X)
        p = self.pressure_np(g)
        ds = du - np.asarray(rigid_increment)
        s_t = ds - np.sum(ds * nrm, axis=1)[:, None] * nrm
        return g, p, s_t, self.friction_np(p, s_t, t_old, nrm), nrm


def make_contact_law(name: str, *, k_n, mu: float, eps_slip_mm: float, k_t=None, g_act_mm: float = 0.0):
    """The contact law ``name`` of :data:`FRICTION_LAWS`.

    ``eps_slip_mm`` (mm) is the regularised law's; ``k_t`` (N/mm^3) the return map's.
    """
    if name == "regularised":
        return PenaltyCoulomb(k_n, mu, eps_slip_mm, g_act_mm)
    if name == "return_map":
        if k_t is None:
            raise ValueError("friction law 'return_map' needs a tangential stiffness k_t (N/mm^3)")
        return ReturnMapCoulomb(k_n, mu, k_t, g_act_mm)
    raise ValueError(f"friction law {name!r}: expected one of {', '.join(FRICTION_LAWS)}")


def stick_motion_bound_um(law_settings: dict, *, mu: float, pressure_max_mpa: float, k_n: float) -> float | None:
    """The most a stuck node of the tray contact can move in a (sub)step under its law (um), or None.

    ``law_settings`` is ``KneeContactSection.law_settings()`` of the resolved section. The plain return map
    moves a stuck node elastically by |t_T| / k_t <= mu p_max / k_t with k_t = ``tangential_stiffness_factor``
    x ``k_n`` (N/mm^3; mu p in MPa, so the bound is in mm, x 1e3 here); with Uzawa updates the loop's stop test
    bounds the remaining motion by ``uzawa_tol_mm`` on the surfaces it updates (the tray's in either
    ``uzawa_surfaces`` setting). The regularised law has no bound: its stuck nodes creep (None).
    """
    if law_settings["friction_law"] != "return_map":
        return None
    if law_settings["uzawa_iterations"] > 0:
        return 1e3 * float(law_settings["uzawa_tol_mm"])
    return 1e3 * mu * pressure_max_mpa / (law_settings["tangential_stiffness_factor"] * k_n)
