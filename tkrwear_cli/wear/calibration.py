"""Fit wear-law parameters to pin-on-disk volumes per cycle: energy_mo's R_w and M_mc, Kang's eq. (5).

No measured data ship with this module: the caller provides ``(PinOnDiskPath, volume)``
pairs with their source.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.wear.laws import EnergyMOLaw, EnergyMOParams, KangLaw, KangParams, cross_shear
from tkrwear_cli.wear.pin_on_disk import PinOnDiskPath, steady_volume_per_cycle_mm3


@dataclass(frozen=True)
class CalibrationResult:
    """Fitted parameters, the fit's predictions and residuals (natural-log space)."""

    params: EnergyMOParams
    predicted_mm3: np.ndarray
    measured_mm3: np.ndarray
    residuals_ln: np.ndarray
    success: bool
    message: str
    nfev: int


def predict_volumes_mm3(params: EnergyMOParams, paths: Sequence[PinOnDiskPath], *,
                        rtol: float = 1e-10) -> np.ndarray:
    """Steady per-cycle energy_mo volume (mm^3) of each pin-on-disk path."""
    law = EnergyMOLaw(params)
    return np.array([steady_volume_per_cycle_mm3(law, p.frames(), rtol=rtol) for p in paths])


def calibrate_energy_mo(targets: Sequence[tuple[PinOnDiskPath, float]],
                        initial: EnergyMOParams | None = None, *, rtol: float = 1e-10,
                        xtol: float = 1e-12, ftol: float = 1e-12) -> CalibrationResult:
    """Least-squares fit of ``r_w_mm`` and ``m_mc_n_per_mm`` in log space.

    Minimises ``sum_j (ln V_pred,j - ln V_meas,j)^2`` over ``x = (ln r_w, ln M)`` with
    :func:`scipy.optimize.least_squares`, V_pred the steady (periodic) per-cycle volume of
    each path. mu, MM and the preconditioning are taken from ``initial`` (default
    :class:`EnergyMOParams`) and held fixed. R_w only scales all volumes; M sets how they
    depend on the path, so at least two paths with different cross-shear are needed.

    Parameters
    ----------
    targets : ``(PinOnDiskPath, measured volume per cycle in mm^3 > 0)`` pairs, >= 2
    initial : starting point and fixed parameters
    """
    if len(targets) < 2:
        raise TkrwearError(f"calibrate_energy_mo.targets: expected at least 2 (path, volume) pairs, got {len(targets)}")
    paths = []
    meas = []
    for j, t in enumerate(targets):
        try:
            p, v = t
        except (TypeError, ValueError):
            raise TkrwearError(f"calibrate_energy_mo.targets[{j}]: expected a (PinOnDiskPath, volume_mm3) pair") from None
        if not isinstance(p, PinOnDiskPath):
            raise TkrwearError(f"calibrate_energy_mo.targets[{j}][0]: expected PinOnDiskPath, got {type(p).__name__}")
        v = float(v)
        if not np.isfinite(v) or v <= 0:
            raise TkrwearError(f"calibrate_energy_mo.targets[{j}][1] = {v!r}: expected a volume > 0 mm^3")
        paths.append(p)
        meas.append(v)
    meas = np.array(meas)
    base = EnergyMOParams() if initial is None else initial

    def params_of(x):
        return replace(base, r_w_mm=float(np.exp(x[0])), m_mc_n_per_mm=float(np.exp(x[1])))

    def residuals(x):
        return np.log(predict_volumes_mm3(params_of(x), paths, rtol=rtol)) - np.log(meas)

    x0 = np.log([base.r_w_mm, base.m_mc_n_per_mm])
    lo = np.log([1e-30, 1e-12])
    hi = np.log([1.0, 1e9])
    sol = least_squares(residuals, x0, bounds=(lo, hi), xtol=xtol, ftol=ftol, gtol=1e-14)
    best = params_of(sol.x)
    pred = predict_volumes_mm3(best, paths, rtol=rtol)
    return CalibrationResult(params=best, predicted_mm3=pred, measured_mm3=meas,
                             residuals_ln=np.log(pred) - np.log(meas), success=bool(sol.success),
                             message=str(sol.message), nfev=int(sol.nfev))


# --------------------------------------------------------------------------------------
# Kang et al., seed eq. (5)
# --------------------------------------------------------------------------------------

KANG_FIELDS = ("ln_k0", "cs_exponent", "pressure_coeff_per_mpa")


@dataclass(frozen=True)
class KangCalibration:
    """Fitted Kang coefficients, which of them the data determined, predictions, residuals."""

    params: KangParams
    fitted: tuple  #: the fields fitted (the others held at ``initial``)
    predicted_mm3: np.ndarray
    measured_mm3: np.ndarray
    residuals_ln: np.ndarray
    sd: dict  #: 1-sigma of each fitted field, s^2 (A^T A)^-1 (None with no residual dof)


def calibrate_kang(targets: Sequence[tuple[PinOnDiskPath, float]], initial=None) -> KangCalibration:
    """Least-squares fit of Kang's eq. (5) to pin-on-disk volumes per cycle, in log space.

    On a flat pin every node has the path's cross-shear CS (eq. 3) and the pin's pressure
    p = F / A, so the law's volume per cycle is exactly

        ``ln V = ln_k0 + b ln CS - c p + ln(W / 1000)``,   W = sum_f sum_i p S NA  [N mm]

    linear in ``(ln_k0, b, c)``: the fit is a linear least-squares solve, checked by evaluating
    :class:`KangLaw` at the result. b is fitted only when the paths have two or more distinct
    CS, c only with two or more distinct pressures; otherwise it is held at ``initial``
    (default: the printed coefficients). A path with CS = 0 (linear tracking) has zero Kang
    wear and is refused.

    Parameters
    ----------
    targets : ``(PinOnDiskPath, measured volume per cycle in mm^3 > 0)`` pairs, >= 2
    initial : :class:`KangParams` for the held coefficients
    """
    base = KangParams() if initial is None else initial
    if len(targets) < 2:
        raise TkrwearError(f"calibrate_kang.targets: expected at least 2 (path, volume) pairs, got {len(targets)}")
    rows, meas, paths = [], [], []
    for j, (p, v) in enumerate(targets):
        v = float(v)
        if not np.isfinite(v) or v <= 0:
            raise TkrwearError(f"calibrate_kang.targets[{j}][1] = {v!r}: expected a volume > 0 mm^3")
        fr = p.frames()
        cs = cross_shear(fr)
        loaded = fr.pressure_mpa > 0
        pressure = float(fr.pressure_mpa[loaded].max(initial=0.0))
        if not (np.ptp(cs) <= 1e-12 * max(cs.max(), 1.0) and np.ptp(fr.pressure_mpa[loaded]) <= 1e-12 * pressure):
            raise TkrwearError(f"calibrate_kang.targets[{j}]: expected a flat pin (one CS and one pressure)")
        if cs.max() <= 0:
            raise TkrwearError(f"calibrate_kang.targets[{j}] ({p.path}): cross-shear 0, Kang's wear is 0 there; "
                               f"expected paths with CS > 0")
        work = float(np.sum(fr.ps_mpa_mm().sum(axis=0) * fr.nodal_area_mm2))
        rows.append((math.log(cs.max()), pressure, math.log(work / 1000.0)))
        meas.append(v)
        paths.append(p)
    meas = np.array(meas)
    lncs, pres, lnw = (np.array(c) for c in zip(*rows))
    fitted = ["ln_k0"] + (["cs_exponent"] if np.ptp(lncs) > 1e-9 else []) + \
        (["pressure_coeff_per_mpa"] if np.ptp(pres) > 1e-9 * pres.max() else [])
    cols = {"ln_k0": np.ones_like(lncs), "cs_exponent": lncs, "pressure_coeff_per_mpa": -pres}
    held = {k: getattr(base, k) for k in KANG_FIELDS if k not in fitted}
    rhs = np.log(meas) - lnw - sum(cols[k] * v for k, v in held.items())
    A = np.column_stack([cols[k] for k in fitted])
    x, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    params = KangParams(**{**held, **dict(zip(fitted, map(float, x)))})
    law = KangLaw(params)
    pred = np.array([p.frames().volume_mm3(law.cycle_depth(p.frames())[0]) for p in paths])
    res = np.log(pred) - np.log(meas)
    dof = len(meas) - len(fitted)
    sd = {k: None for k in fitted}
    if dof > 0:
        cov = float(res @ res) / dof * np.linalg.inv(A.T @ A)
        sd = {k: float(np.sqrt(cov[i, i])) for i, k in enumerate(fitted)}
    return KangCalibration(params=params, fitted=tuple(fitted), predicted_mm3=pred, measured_mm3=meas,
                           residuals_ln=res, sd=sd)
