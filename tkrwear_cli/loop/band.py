"""Prediction with a band: every interval and the extrapolation to ``wear.total_mc``.

The final model (a :class:`tkrwear_cli.loop.models.Stack`) is refitted on ``n_boot`` bootstrap
resamples of the implants (implants drawn with replacement, each draw a cluster of its own).
Replicate :math:`b` gives the mean prediction :math:`\\hat V^{(b)}` of every target interval
(parameter uncertainty) and, multiplied by the ratio :math:`r_u = \\sum_{i \\in u} w_i V^{meas}_i /
\\sum_{i \\in u} w_i \\hat V^{(b)}_i` of one implant :math:`u` drawn from the replicate, the wear of a
new insert (implant-to-implant variation). The band is the 5-95 % range of each (90 %), per
interval and for the cumulative volume to the last target interval.
"""

from __future__ import annotations

import numpy as np

from tkrwear_cli.loop.predictions import LoopData, Predictions
from tkrwear_cli.loop.stats import cells_of


def target_rows(pred: Predictions, condition: str = "default", measurement: str = "gravimetric",
                surfaces=None) -> tuple[LoopData, np.ndarray]:
    """Rows to predict (one per predicted interval of ``condition``) and their model volumes."""
    m = pred.condition == condition
    if surfaces is not None:
        m &= np.isin(pred.surface, list(surfaces))
    n = int(m.sum())
    rows = LoopData(
        surface=pred.surface[m].copy(), implant=np.full(n, "mean"), condition=pred.condition[m].copy(),
        measurement=np.full(n, measurement), interval_start_mc=pred.interval_start_mc[m].copy(),
        interval_end_mc=pred.interval_end_mc[m].copy(), measured_mm3=np.full(n, np.nan),
        predicted_mm3=pred.predicted_mm3[m].copy(), mean_pressure_mpa=pred.mean_pressure_mpa[m].copy(),
        mean_cross_shear=pred.mean_cross_shear[m].copy(), sliding_distance_mm=pred.sliding_distance_mm[m].copy(),
        weight=np.ones(n))
    order = np.lexsort((rows.interval_start_mc, rows.surface))
    rows = rows.subset(order)
    return rows, rows.predicted_mm3.copy()


def resample_implants(rows: LoopData, base: np.ndarray, rng) -> tuple[LoopData, np.ndarray]:
    """Implants drawn with replacement; draw k is relabelled ``b<k>`` so it is its own cluster."""
    imps = np.unique(rows.implant)
    draw = rng.choice(imps, size=len(imps), replace=True)
    parts, labels = [], []
    for k, g in enumerate(draw):
        m = rows.implant == g
        parts.append(np.flatnonzero(m))
        labels.append(np.full(int(m.sum()), f"b{k}"))
    idx = np.concatenate(parts)
    sub = rows.subset(idx)
    import dataclasses

    sub = dataclasses.replace(sub, implant=np.concatenate(labels))
    return sub, base[idx]


def prediction_band(rows: LoopData, base: np.ndarray, stack, targets: LoopData, target_base: np.ndarray,
                    n_boot: int = 200, seed: int = 0) -> dict:
    """Central prediction and 90 % bands of ``targets`` (module docstring).

    Returns
    -------
    dict with ``intervals`` (per target row: surface, interval, prediction, parameter band and
    new-insert band, mm^3; ``measured`` True inside the measured range), ``cumulative`` (per surface,
    to the last target interval), ``n_boot`` and ``n_failed`` (replicates that could not be fitted).
    """
    rng = np.random.default_rng(seed)
    central = stack.fit(rows, base)(targets, target_base)
    reps, news, failed = [], [], 0
    for _ in range(n_boot):
        sub, sb = resample_implants(rows, base, rng)
        try:
            f = stack.fit(sub, sb)
        except Exception:  # a replicate without the rows an effect needs
            failed += 1
            continue
        v = f(targets, target_base)
        fit_rows = f(sub, sb)
        u = rng.choice(np.unique(sub.implant))
        mu = sub.implant == u
        r_u = float(np.sum(sub.weight[mu] * sub.measured_mm3[mu]) / np.sum(sub.weight[mu] * fit_rows[mu]))
        reps.append(v)
        news.append(v * r_u)
    reps, news = np.array(reps), np.array(news)
    last_measured = float(np.max(rows.interval_end_mc))
    out = []
    for i in range(targets.n_rows):
        out.append({"surface": targets.surface[i], "interval_start_mc": float(targets.interval_start_mc[i]),
                    "interval_end_mc": float(targets.interval_end_mc[i]), "model_mm3": float(target_base[i]),
                    "predicted_mm3": float(central[i]),
                    "mean_band_mm3": [float(np.percentile(reps[:, i], 5)), float(np.percentile(reps[:, i], 95))],
                    "new_insert_band_mm3": [float(np.percentile(news[:, i], 5)), float(np.percentile(news[:, i], 95))],
                    "measured_range": bool(targets.interval_end_mc[i] <= last_measured + 1e-9)})
    cum = {}
    for s in np.unique(targets.surface):
        m = targets.surface == s
        cum[str(s)] = {"to_mc": float(np.max(targets.interval_end_mc[m])), "model_mm3": float(np.sum(target_base[m])),
                       "predicted_mm3": float(np.sum(central[m])),
                       "mean_band_mm3": [float(np.percentile(reps[:, m].sum(1), 5)),
                                         float(np.percentile(reps[:, m].sum(1), 95))],
                       "new_insert_band_mm3": [float(np.percentile(news[:, m].sum(1), 5)),
                                               float(np.percentile(news[:, m].sum(1), 95))]}
    return {"intervals": out, "cumulative": cum, "n_boot": n_boot, "n_failed": failed,
            "last_measured_mc": last_measured, "measurement": str(targets.measurement[0]) if targets.n_rows else None}


def relative_se_of_interval_mean(rows: LoopData) -> float:
    """Pooled relative SE of an interval mean over implants: rms over cells of SD/mean, / sqrt(n)."""
    rel, n = [], []
    for idx in cells_of(rows).values():
        v = rows.measured_mm3[idx]
        if len(v) > 1 and np.mean(v) > 0:
            rel.append(np.std(v, ddof=1) / np.mean(v))
            n.append(len(v))
    if not rel:
        return float("nan")
    return float(np.sqrt(np.mean(np.square(rel))) / np.sqrt(np.mean(n)))


def calibrated_band(measured, predictions: Predictions, n_boot: int = 200, seed: int = 0) -> dict:
    """The calibrated model's prediction with its 90 % band, from measured data and predictions.

    The level per surface is fitted to the measured rows (in sample); every predicted interval of
    the default condition (to ``wear.total_mc``) is predicted with a band (:func:`prediction_band`).
    Effects are :mod:`tkrwear_cli.loop.diagnose`'s business; this is what ``predict --measured`` reports.
    """
    from tkrwear_cli.loop.models import Stack
    from tkrwear_cli.loop.predictions import join

    from tkrwear_cli.io.measured import only_surfaces

    surfaces = sorted(set(predictions.surface))
    measured, _ = only_surfaces(measured, surfaces)
    rows = join(measured, predictions)
    kind = max(set(rows.measurement), key=list(rows.measurement).count)
    cond = "default" if "default" in set(predictions.condition) else str(predictions.condition[0])
    targets, tbase = target_rows(predictions, cond, kind, surfaces)
    band = prediction_band(rows, rows.predicted_mm3, Stack(), targets, tbase, n_boot=n_boot, seed=seed)
    fit = Stack().fit(rows, rows.predicted_mm3).level
    band["calibration"] = {"factor": fit.factor, "se": fit.se, "fitted_on": f"{measured.source} (in sample)"}
    return band
