"""Effect selection by out-of-sample skill, against the calibrated model and data-only baselines.

Every round scores each candidate effect as the model ``Stack(accepted + (candidate,))``
(calibration per surface, then the effects, each fitted jointly with a level factor; see
:mod:`tkrwear_cli.loop.models`):

1. **Pre-screen in sample**: BIC of the implant-replicate likelihood
   (:func:`tkrwear_cli.loop.stats.replicate_loglik`) of :math:`z = (V^{meas} - \\hat V')/\\hat V_{cal}`,
   :math:`k` = fitted parameters + 2 variances, :math:`n` = weighted rows. ``delta_bic`` must be
   < -2 ("positive" evidence on the Kass-Raftery scale); BIC never decides alone.
2. **Out of sample**, on the split that can test the candidate's mechanism
   (:data:`tkrwear_cli.loop.validation.SPLIT_OF_MECHANISM`: forward chaining in cycles for cycle
   dependence and creep, leave one implant out for fluid uptake, leave one condition out for pressure
   and cross-shear): the
   RMSE on held-out interval means must beat the current model's by more than its SE **and** the best
   data-only baseline's (constant rate, straight line in cycles) by more than its SE.

**Ambiguity.** Among the justified candidates the lowest out-of-sample RMSE leads. Any other
candidate of a *different* mechanism that passes the pre-screen and is within the leader's
uncertainty (RMSE difference on the same split within its SE, or :math:`|\\Delta BIC| < 6`) forms
an ``ambiguous`` group with it: none is accepted and selection stops, since the data cannot say
which mechanism acts. Alternatives of the same mechanism (run-in, wear-in and
drift are all cycle dependence) are listed as forms of the accepted one.
"""

from __future__ import annotations

import numpy as np

from tkrwear_cli.errors import TkrwearError
from tkrwear_cli.loop.effects import EFFECTS
from tkrwear_cli.loop.models import BASELINES, Stack
from tkrwear_cli.loop.predictions import LoopData
from tkrwear_cli.loop.stats import information_criteria, replicate_loglik
from tkrwear_cli.loop.validation import SPLIT_OF_MECHANISM, compare, forward_split, oos_errors, skill, splits_for

AMBIGUOUS_DBIC = 6.0
PRESCREEN_DBIC = -2.0
N_VARIANCE_PARAMS = 2
#: effects the selection does not try: the calibration already is the per-surface factor
NOT_CANDIDATES = ("calibration",)


def clusters_of(rows: LoopData) -> np.ndarray:
    """Likelihood clusters: one implant under one condition on one surface."""
    return np.char.add(np.char.add(rows.unit, "|"), rows.surface)


def score(rows: LoopData, corrected: np.ndarray, scale: np.ndarray, k: int) -> dict:
    """Log-likelihood, BIC and AICc of a corrected prediction (scaled residual :math:`z`)."""
    z = (rows.measured_mm3 - corrected) / scale
    ll, sigma, tau = replicate_loglik(z, clusters_of(rows), rows.weight)
    bic, aicc = information_criteria(ll, k + N_VARIANCE_PARAMS, float(np.sum(rows.weight)))
    return {"loglik": ll, "bic": bic, "aicc": aicc, "sigma_rel": sigma, "tau_rel": tau}


class _Cache:
    """Out-of-sample errors of a model on a split, computed once."""

    def __init__(self, rows, base):
        self.rows, self.base, self.splits, self._d = rows, base, splits_for(rows), {}

    def oos(self, key, model, split_name):
        k = (key, split_name)
        if k not in self._d:
            self._d[k] = oos_errors(model, self.rows, self.base, self.splits[split_name])
        return self._d[k]

    def best_baseline(self, split_name):
        errs = {b.label: self.oos(b.label, b, split_name) for b in BASELINES}
        name = min(errs, key=lambda n: errs[n]["rms_pct"])
        return name, errs[name], errs


def _evaluate(name: str, current: Stack, cache: _Cache, scale, base_score) -> dict:
    rows, base = cache.rows, cache.base
    eff = EFFECTS[name]
    out = {"name": name, "mechanism": eff.mechanism, "justified": False}
    split_name = SPLIT_OF_MECHANISM[eff.mechanism]
    out["split"] = split_name
    why = eff.availability(rows)
    if why:
        out["reason"] = f"not fitted: {why}"
        return out
    if not cache.splits[split_name].ok:
        out["reason"] = (f"not testable out of sample: these data allow no '{split_name}' split "
                         f"({'one test condition' if split_name == 'condition' else 'too few intervals'})")
        return out
    stack = Stack(current.effects + (name,))
    fitted = stack.fit(rows, base)
    sc = score(rows, fitted(rows, base), scale, fitted.n_params)
    try:
        oos = cache.oos(stack.label, stack, split_name)
    except (TkrwearError, ValueError, np.linalg.LinAlgError) as e:
        out["reason"] = f"not testable out of sample: a fold could not be fitted ({e})"
        return out
    cur = cache.oos(current.label, current, split_name)
    bl_name, bl, _ = cache.best_baseline(split_name)
    vs_cur, vs_bl = compare(oos, cur), compare(oos, bl)
    dbic = sc["bic"] - base_score["bic"]
    ok_cur = vs_cur["diff_pct"] < -vs_cur["se_pct"]
    ok_bl = vs_bl["diff_pct"] < -vs_bl["se_pct"]
    out.update(stack=stack, fitted=fitted, oos=oos, bic=sc["bic"], delta_bic=dbic, aicc=sc["aicc"],
               oos_rms_pct=oos["rms_pct"], current_oos_rms_pct=cur["rms_pct"], baseline=bl_name,
               baseline_oos_rms_pct=bl["rms_pct"], vs_current=vs_cur, vs_baseline=vs_bl,
               skill_vs_baseline=skill(oos["rms_pct"], bl["rms_pct"]),
               justified=bool(dbic < PRESCREEN_DBIC and ok_cur and ok_bl))
    out["reason"] = "; ".join([
        f"delta-BIC {dbic:+.1f} ({'<' if dbic < PRESCREEN_DBIC else '>='} {PRESCREEN_DBIC:g}, pre-screen)",
        f"out of sample ({split_name}) {oos['rms_pct']:.1f} % vs current {cur['rms_pct']:.1f} %: "
        f"{vs_cur['diff_pct']:+.1f} +- {vs_cur['se_pct']:.1f} ({'beats' if ok_cur else 'does not beat'} it by > SE)",
        f"vs best baseline ({bl_name}) {bl['rms_pct']:.1f} %: {vs_bl['diff_pct']:+.1f} +- {vs_bl['se_pct']:.1f} "
        f"({'beats' if ok_bl else 'does not beat'} it by > SE)"])
    return out


def _close(a: dict, b: dict) -> tuple[bool, bool]:
    """(OOS difference within SE on the same split, |delta-BIC| < 6) between two evaluated candidates."""
    same = a["split"] == b["split"] and a["oos"]["cells"] == b["oos"]["cells"]
    oos_close = False
    if same:
        c = compare(a["oos"], b["oos"])
        oos_close = abs(c["diff_pct"]) <= c["se_pct"]
    return oos_close, abs(a["bic"] - b["bic"]) < AMBIGUOUS_DBIC


def select_effects(rows: LoopData, base: np.ndarray, names=None, max_rounds: int = 3) -> dict:
    """Forward selection (module docstring).

    Returns
    -------
    dict with ``rounds`` (per round the candidates' evaluations, the leader, the accepted name
    or None, the ambiguous group), ``stack`` (the final :class:`Stack`), ``fitted`` (it fitted on
    all rows), ``ambiguous`` (list of groups, each a list of candidate names), ``forms`` (same-
    mechanism alternatives of each accepted effect) and ``cache`` (out-of-sample errors).
    """
    names = tuple(n for n in (tuple(EFFECTS) if names is None else tuple(names)) if n not in NOT_CANDIDATES)
    cache = _Cache(rows, base)
    scale = Stack().fit(rows, base)(rows, base)
    current = Stack()
    rounds, ambiguous, forms = [], [], {}
    for r in range(max_rounds):
        fitted_cur = current.fit(rows, base)
        base_score = score(rows, fitted_cur(rows, base), scale, fitted_cur.n_params)
        evals = [_evaluate(n, current, cache, scale, base_score) for n in names if n not in current.effects]
        ok = sorted([e for e in evals if e["justified"]], key=lambda e: (e["oos_rms_pct"], e["bic"]))
        rd = {"round": r + 1, "base_bic": base_score["bic"], "candidates": evals, "accepted": None,
              "ambiguous": []}
        rounds.append(rd)
        if not ok:
            break
        lead = ok[0]
        group = [lead]
        for e in evals:
            if e is lead or "bic" not in e or e["mechanism"] == lead["mechanism"]:
                continue
            oos_close, bic_close = _close(lead, e)
            if e["delta_bic"] < PRESCREEN_DBIC and (oos_close or bic_close):
                group.append(e)
        if len(group) > 1:
            rd["ambiguous"] = [e["name"] for e in group]
            ambiguous.append(rd["ambiguous"])
            break
        rd["accepted"] = lead["name"]
        forms[lead["name"]] = [e["name"] for e in ok[1:] if e["mechanism"] == lead["mechanism"]]
        current = lead["stack"]
    return {"rounds": rounds, "stack": current, "fitted": current.fit(rows, base), "ambiguous": ambiguous,
            "forms": forms, "cache": cache, "scale": scale}


def skill_table(rows: LoopData, base: np.ndarray, final: Stack, cache=None) -> list[dict]:
    """Out-of-sample RMSE of the uncalibrated model, the calibrated model, the final model and the
    baselines on each split these data allow, with each model's skill against the best baseline.

    Splits: forward chaining at each origin alone (``fit 0-t, predict t-end``), forward pooled over
    origins, leave one implant out, leave one condition out.
    """

    class _Raw:
        label = "model as predicted (nothing fitted)"

        def fit(self, tr, b):
            return lambda rows_, base_: base_

    fwd = forward_split(rows)
    specs = [(lab, type(fwd)("forward", ((lab, tr, te),))) for lab, tr, te in fwd.folds]
    sp = splits_for(rows) if cache is None else cache.splits
    specs += [("forward chaining, origins with >= 4 training intervals pooled (selection split)", sp["forward"]),
              ("leave one implant out", sp["implant"]), ("leave one condition out", sp["condition"])]
    models = [_Raw(), Stack(), *([final] if final.effects else []), *BASELINES]
    table = []
    for lab, split in specs:
        if not split.ok:
            continue
        res = {m.label: oos_errors(m, rows, base, split)["rms_pct"] for m in models}
        best_bl = min(res[b.label] for b in BASELINES)
        table.append({"split": lab, "rms_pct": res, "best_baseline_rms_pct": best_bl,
                      "skill": {k: skill(v, best_bl) for k, v in res.items()}})
    return table
