"""The models the loop compares: the calibrated wear model with effects, and data-only baselines.

Each model has ``fit(rows, base) -> predictor`` with ``predictor(rows, base) -> volumes``
(mm^3), so that :func:`tkrwear_cli.loop.validation.oos_errors` refits any of them on a fold.

* :class:`Stack`: the wear model's prediction :math:`\\hat V`, calibrated per surface
  (:func:`tkrwear_cli.loop.level.fit_level`), then each effect in turn fitted jointly with a level
  factor per surface (``Effect.fit(..., with_level=True)``), so the effect carries only what a
  scale cannot.
* :class:`ConstantBaseline`: the mean measured wear rate per surface (and condition), times the
  interval length; it never looks at the wear model.
* :class:`LineBaseline`: a straight line in cycles of the measured wear rate per surface (and
  condition), :math:`\\dot V = a + b N_{mid}` (weighted least squares, clipped at 0).

For a condition the training rows do not hold, the baselines pool the surface's rows over the
training conditions: a data-only model has nothing else to go on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tkrwear_cli.loop.effects import EFFECTS
from tkrwear_cli.loop.level import fit_level
from tkrwear_cli.loop.predictions import LoopData


@dataclass(frozen=True)
class FittedStack:
    """A fitted :class:`Stack`: the level fit and each effect's fit, in order."""

    level: object
    fits: tuple

    def __call__(self, rows: LoopData, base: np.ndarray) -> np.ndarray:
        v = self.level.apply(rows, base)
        for name, fit in self.fits:
            v = EFFECTS[name].apply(fit, rows, v)
        return v

    @property
    def n_params(self) -> int:
        return len(self.level.factor) + sum(len([n for n in f.fitted if not n.startswith("level_")])
                                            for _, f in self.fits)


@dataclass(frozen=True)
class Stack:
    """Calibration per surface followed by ``effects`` (names in :data:`EFFECTS`)."""

    effects: tuple = ()

    @property
    def label(self) -> str:
        return "calibrated model" + "".join(f" + {e}" for e in self.effects)

    def unavailable(self, rows: LoopData) -> str | None:
        """Why the stack cannot be fitted to ``rows`` (None when it can)."""
        for e in self.effects:
            why = EFFECTS[e].availability(rows)
            if why:
                return f"{e}: {why}"
        return None

    def fit(self, rows: LoopData, base: np.ndarray) -> FittedStack:
        level = fit_level(rows, base)
        v = level.apply(rows, base)
        fits = []
        for name in self.effects:
            fit = EFFECTS[name].fit(rows, v, with_level=True)
            v = EFFECTS[name].apply(fit, rows, v)
            fits.append((name, fit))
        return FittedStack(level=level, fits=tuple(fits))


def _groups(rows: LoopData, train: LoopData):
    """Per test row, the training mask it is fitted from: same surface and condition, else the surface."""
    out = []
    for s, c in zip(rows.surface, rows.condition):
        m = (train.surface == s) & (train.condition == c)
        out.append(m if m.any() else train.surface == s)
    return out


def _rate(rows: LoopData) -> np.ndarray:
    return rows.measured_mm3 / (rows.interval_end_mc - rows.interval_start_mc)


@dataclass(frozen=True)
class ConstantBaseline:
    label: str = "constant rate per surface"

    def fit(self, train: LoopData, base=None):
        rate = _rate(train)

        def predict(rows: LoopData, base=None):
            out = np.empty(rows.n_rows)
            for i, m in enumerate(_groups(rows, train)):
                out[i] = np.average(rate[m], weights=train.weight[m])
            return out * (rows.interval_end_mc - rows.interval_start_mc)
        return predict


@dataclass(frozen=True)
class LineBaseline:
    label: str = "straight line in cycles per surface"

    def fit(self, train: LoopData, base=None):
        rate = _rate(train)
        mid = 0.5 * (train.interval_start_mc + train.interval_end_mc)

        def predict(rows: LoopData, base=None):
            out = np.empty(rows.n_rows)
            x = 0.5 * (rows.interval_start_mc + rows.interval_end_mc)
            for i, m in enumerate(_groups(rows, train)):
                w = train.weight[m]
                if len(np.unique(np.round(mid[m], 9))) < 2:
                    out[i] = np.average(rate[m], weights=w)
                    continue
                X = np.column_stack([np.ones(m.sum()), mid[m]])
                sw = np.sqrt(w)
                a, b = np.linalg.lstsq(X * sw[:, None], rate[m] * sw, rcond=None)[0]
                out[i] = max(a + b * x[i], 0.0)
            return out * (rows.interval_end_mc - rows.interval_start_mc)
        return predict


BASELINES = (ConstantBaseline(), LineBaseline())
