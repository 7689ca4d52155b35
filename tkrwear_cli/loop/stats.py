"""Residual statistics of measured against predicted interval wear.

Implants are replicates: every test below compares a structure in the residual with the
implant-to-implant scatter, not with the row-to-row scatter alone. The replicate *unit* is
one implant under one condition (``implant|condition``). The relative residual of row
:math:`i` is

.. math:: e_i = \\frac{V_i^{meas} - V_i^{pred}}{V_i^{pred}}.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, stats

from tkrwear_cli.loop.predictions import LoopData


def relative_residual(data: LoopData, predicted: np.ndarray | None = None) -> np.ndarray:
    """:math:`e_i = (V^{meas}_i - V^{pred}_i) / V^{pred}_i`."""
    p = data.predicted_mm3 if predicted is None else predicted
    return (data.measured_mm3 - p) / p


def cells_of(data: LoopData) -> dict:
    """Row indices of each cell (surface, condition, interval), keys sorted; bounds rounded to 1e-9 Mc."""
    keys = list(zip(data.surface, data.condition, np.round(data.interval_start_mc, 9), np.round(data.interval_end_mc, 9)))
    out = {}
    for i, k in enumerate(keys):
        out.setdefault(k, []).append(i)
    return {k: np.array(v) for k, v in sorted(out.items())}


def error_summary(data: LoopData, predicted: np.ndarray) -> dict:
    """Error of a prediction against the interval means of the implants.

    For each cell :math:`c` = (surface, condition, interval) with implant mean
    :math:`\\bar V_c` and mean prediction :math:`\\hat V_c`, the relative error (the thesis's
    "deviation from average", positive = over-prediction) is

    .. math:: \\epsilon_c = 100\\,(\\hat V_c - \\bar V_c) / \\bar V_c \\quad [\\%],

    ``rms_pct`` :math:`= \\sqrt{\\overline{\\epsilon_c^2}}` and ``mean_pct``
    :math:`= \\overline{\\epsilon_c}` over cells; also per surface, and a per-interval table
    with the implant scatter (SD and SE of the mean) and the residual
    :math:`r = \\bar V_c - \\hat V_c` in mm^3.
    """
    rows = []
    for (s, c, a, b), idx in cells_of(data).items():
        m = data.measured_mm3[idx]
        p = float(np.mean(predicted[idx]))
        mm = float(np.mean(m))
        sd = float(np.std(m, ddof=1)) if len(m) > 1 else float("nan")
        rows.append({
            "surface": s, "condition": c, "interval_start_mc": float(a), "interval_end_mc": float(b),
            "n_implants": int(len(idx)), "measured_mean_mm3": mm, "measured_sd_mm3": sd,
            "measured_se_mm3": sd / np.sqrt(len(m)) if len(m) > 1 else float("nan"),
            "predicted_mm3": p, "residual_mm3": mm - p,
            "error_pct": 100.0 * (p - mm) / mm if mm > 0 else float("nan"),
        })
    err = np.array([r["error_pct"] for r in rows])
    out = {
        "definition": "error_pct = 100 (predicted - measured mean) / measured mean per (surface, condition, interval)",
        "rms_pct": float(np.sqrt(np.nanmean(err ** 2))),
        "mean_pct": float(np.nanmean(err)),
        "per_surface": {},
        "per_interval": [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
                         for r in rows],
    }
    for s in sorted(set(data.surface)):
        e = np.array([r["error_pct"] for r in rows if r["surface"] == s])
        out["per_surface"][s] = {"rms_pct": float(np.sqrt(np.nanmean(e ** 2))), "mean_pct": float(np.nanmean(e))}
    return out


def _unit_means(e, units):
    labels = np.unique(units)
    return labels, np.array([np.mean(e[units == u]) for u in labels])


def _ols(y, X):
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    return beta, y - X @ beta


def cluster_ols(y: np.ndarray, X: np.ndarray, clusters: np.ndarray):
    """OLS with the cluster-robust (CR1) covariance

    .. math:: V = \\frac{G}{G-1} (X^T X)^{-1} \\Big(\\sum_g X_g^T u_g u_g^T X_g\\Big) (X^T X)^{-1}.

    Returns ``beta, se, G``.
    """
    beta, u = _ols(y, X)
    bread = np.linalg.pinv(X.T @ X)
    labels = np.unique(clusters)
    meat = np.zeros((X.shape[1], X.shape[1]))
    for g in labels:
        s = X[clusters == g].T @ u[clusters == g]
        meat += np.outer(s, s)
    G = len(labels)
    V = G / max(G - 1, 1) * bread @ meat @ bread
    return beta, np.sqrt(np.maximum(np.diag(V), 0.0)), G


def _test(name, surface, statistic_name, statistic, df, p, description, **extra):
    return {"name": name, "surface": surface, "statistic_name": statistic_name, "statistic": float(statistic),
            "df": df, "p_value": float(p), "description": description, **extra}


def structure_tests(data: LoopData, predicted: np.ndarray) -> list[dict]:
    """Tests for structure in the relative residual, per surface, against implant scatter.

    * ``bias``: one-sample t-test of the unit means :math:`\\bar e_u` (H0: mean 0), df = U - 1.
    * ``trend_cycles``: per unit, the OLS slope :math:`\\beta_u` of :math:`e` on the interval
      midpoint; t-test of the :math:`\\beta_u` across units (replicate-based SE), df = U - 1.
    * ``interval_pattern``: two-way additive ANOVA of :math:`e` on unit + interval factors;
      F of the interval factor against the interval x unit scatter (a repeated-measures
      test catching any interval-wise pattern: steps, oscillations, curvature).
    * ``condition``: one-way ANOVA of unit means across conditions (two or more).
    * ``measurement``: Welch t-test of unit means, gravimetric vs dimensional.
    * ``pressure`` / ``cross_shear``: slope of :math:`e` on the log covariate, cluster-robust
      SE (clusters = units), t with G - 1 df; only when the covariate varies.

    With one unit only, the bias and trend tests fall back to the rows (no replicate
    scatter) and the interval test is skipped. p-values are also Holm-adjusted across the
    whole family (``p_holm``).
    """
    e = relative_residual(data, predicted)
    units = data.unit
    mid = data.midpoint_mc
    out = []
    for s in sorted(set(data.surface)):
        sm = data.surface == s
        es, us, ms = e[sm], units[sm], mid[sm]
        labels, means = _unit_means(es, us)
        U = len(labels)
        if U >= 2:
            t, p = stats.ttest_1samp(means, 0.0)
            out.append(_test("bias", s, "t", t, U - 1, p,
                             f"mean relative residual on {s}: {100 * np.mean(means):+.1f} % "
                             f"(SE {100 * np.std(means, ddof=1) / np.sqrt(U):.1f} % over {U} implant units)",
                             effect_pct=100 * float(np.mean(means))))
        elif len(es) >= 2:
            t, p = stats.ttest_1samp(es, 0.0)
            out.append(_test("bias", s, "t", t, len(es) - 1, p,
                             f"mean relative residual on {s}: {100 * np.mean(es):+.1f} % (one implant: row scatter)",
                             effect_pct=100 * float(np.mean(es))))
        slopes = []
        for u in labels:
            x, y = ms[us == u], es[us == u]
            if len(np.unique(x)) >= 3:
                slopes.append(np.polyfit(x, y, 1)[0])
        if len(slopes) >= 2:
            slopes = np.array(slopes)
            t, p = stats.ttest_1samp(slopes, 0.0)
            out.append(_test("trend_cycles", s, "t", t, len(slopes) - 1, p,
                             f"trend of relative residual with cycles on {s}: {100 * np.mean(slopes):+.1f} %/Mc "
                             f"(SE {100 * np.std(slopes, ddof=1) / np.sqrt(len(slopes)):.1f} %/Mc over implants)",
                             effect_pct_per_mc=100 * float(np.mean(slopes))))
        elif U == 1 and len(np.unique(ms)) >= 3:
            X = np.column_stack([np.ones_like(ms), ms])
            beta, r = _ols(es, X)
            dof = len(es) - 2
            se = np.sqrt(np.sum(r ** 2) / dof * np.linalg.pinv(X.T @ X)[1, 1])
            t = beta[1] / se if se > 0 else 0.0
            out.append(_test("trend_cycles", s, "t", t, dof, 2 * stats.t.sf(abs(t), dof),
                             f"trend with cycles on {s}: {100 * beta[1]:+.1f} %/Mc (one implant: row scatter)",
                             effect_pct_per_mc=100 * float(beta[1])))
        ik = np.array([f"{c}|{a:.9g}|{b:.9g}" for c, a, b in zip(data.condition[sm], data.interval_start_mc[sm],
                                                                   data.interval_end_mc[sm])])
        ilabels = np.unique(ik)
        if U >= 2 and len(ilabels) >= 2:
            Xu = (us[:, None] == labels[None, :]).astype(float)
            Xi = (ik[:, None] == ilabels[None, 1:]).astype(float)
            _, rr = _ols(es, Xu)
            Xf = np.column_stack([Xu, Xi])
            _, rf = _ols(es, Xf)
            df1 = np.linalg.matrix_rank(Xf) - np.linalg.matrix_rank(Xu)
            df2 = len(es) - np.linalg.matrix_rank(Xf)
            if df1 > 0 and df2 > 0:
                rss_f = np.sum(rf ** 2)
                F = ((np.sum(rr ** 2) - rss_f) / df1) / (rss_f / df2) if rss_f > 0 else np.inf
                p = stats.f.sf(F, df1, df2)
                order = sorted(ilabels, key=lambda lab: (lab.split("|")[0], float(lab.split("|")[1])))
                im = {lab: 100 * float(np.mean(es[ik == lab])) for lab in order}
                pattern = ", ".join(f"{lab.split('|', 1)[1].replace('|', '-')}: {v:+.0f}%" for lab, v in im.items())
                out.append(_test("interval_pattern", s, "F", F, [int(df1), int(df2)], p,
                                 f"interval-to-interval pattern of relative residual on {s} beyond implant scatter "
                                 f"(interval means {pattern})"))
        conds = np.unique(data.condition[sm])
        if len(conds) >= 2:
            ucond = np.array([lab.split("|", 1)[1] for lab in labels])
            groups = [means[ucond == c] for c in conds]
            if all(len(g) >= 1 for g in groups) and U > len(conds):
                F, p = stats.f_oneway(*groups)
                cm = ", ".join(f"{c}: {100 * np.mean(g):+.0f}%" for c, g in zip(conds, groups))
                out.append(_test("condition", s, "F", F, [len(conds) - 1, U - len(conds)], p,
                                 f"relative residual differs between conditions on {s} ({cm})"))
        meas = data.measurement[sm]
        if len(np.unique(meas)) == 2:
            um = np.array([meas[us == u][0] for u in labels])
            g1, g2 = means[um == "gravimetric"], means[um == "dimensional"]
            if len(g1) >= 2 and len(g2) >= 2:
                t, p = stats.ttest_ind(g1, g2, equal_var=False)
                out.append(_test("measurement", s, "t", t, None, p,
                                 f"gravimetric vs dimensional relative residual on {s}: "
                                 f"{100 * np.mean(g1):+.1f} % vs {100 * np.mean(g2):+.1f} %"))
        for cov, label in (("mean_pressure_mpa", "pressure"), ("mean_cross_shear", "cross_shear")):
            x = getattr(data, cov)[sm]
            ok = np.isfinite(x) & (x > 0)
            if ok.sum() >= 4 and np.ptp(np.log(x[ok])) > 0.01:
                X = np.column_stack([np.ones(ok.sum()), np.log(x[ok])])
                beta, se, G = cluster_ols(es[ok], X, us[ok])
                if G >= 3 and se[1] > 0:
                    t = beta[1] / se[1]
                    out.append(_test(label, s, "t", t, G - 1, 2 * stats.t.sf(abs(t), G - 1),
                                     f"relative residual vs log {cov} on {s}: slope {beta[1]:+.3f} per unit log "
                                     f"(cluster-robust SE {se[1]:.3f}, {G} units)"))
    ps = np.array([t["p_value"] for t in out])
    holm = holm_adjust(ps)
    for t, ph in zip(out, holm):
        t["p_holm"] = float(ph)
    return out


def holm_adjust(p: np.ndarray) -> np.ndarray:
    """Holm step-down adjusted p-values: :math:`\\tilde p_{(k)} = \\max_{j \\le k} \\min(1, (m-j+1) p_{(j)})`."""
    p = np.asarray(p, dtype=float)
    m = len(p)
    if m == 0:
        return p
    order = np.argsort(p)
    adj = np.empty(m)
    running = 0.0
    for rank, j in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[j]))
        adj[j] = running
    return adj


def replicate_loglik(z: np.ndarray, clusters: np.ndarray, weight: np.ndarray) -> tuple[float, float, float]:
    """Log-likelihood of scaled residuals under the implant-replicate (random-intercept) model.

    .. math:: z_{cj} = b_c + \\varepsilon_{cj}, \\quad b_c \\sim N(0, \\tau^2),\\;
              \\varepsilon_{cj} \\sim N(0, \\sigma^2),

    so each cluster :math:`c` (one implant, condition and surface) of :math:`n_c` rows is
    :math:`N(0, \\sigma^2 I + \\tau^2 J)`. With :math:`\\rho = \\tau^2/\\sigma^2`,

    .. math:: \\ell = -\\tfrac12 \\sum_c w_c \\Big[n_c \\ln(2\\pi\\sigma^2) + \\ln(1 + n_c\\rho)
              + \\sigma^{-2}\\Big(\\sum_j z_{cj}^2 - \\frac{\\rho}{1+n_c\\rho}\\big(\\sum_j z_{cj}\\big)^2\\Big)\\Big],

    :math:`\\sigma^2` profiled in closed form and :math:`\\rho \\ge 0` by a bounded search;
    ``w_c`` are the row weights (1/2 for surfaces that are copies of one measured number).

    Returns ``(loglik, sigma, tau)``.
    """
    labels, inv = np.unique(clusters, return_inverse=True)
    n = np.bincount(inv).astype(float)
    s1 = np.bincount(inv, weights=z)
    s2 = np.bincount(inv, weights=z * z)
    w = np.bincount(inv, weights=weight) / n

    def prof(log_rho):
        rho = np.exp(log_rho)
        q = s2 - rho / (1 + n * rho) * s1 ** 2
        sig2 = max(np.sum(w * q) / np.sum(w * n), 1e-300)
        ll = -0.5 * np.sum(w * (n * np.log(2 * np.pi * sig2) + np.log1p(n * rho) + q / sig2))
        return ll, sig2, rho

    res = optimize.minimize_scalar(lambda x: -prof(x)[0], bounds=(-12.0, 6.0), method="bounded",
                                   options={"xatol": 1e-4})
    best = max((prof(x) for x in (res.x, -12.0)), key=lambda t: t[0])
    ll, sig2, rho = best
    return float(ll), float(np.sqrt(sig2)), float(np.sqrt(rho * sig2))


def information_criteria(loglik: float, k: int, n_eff: float) -> tuple[float, float]:
    """BIC :math:`= -2\\ell + k \\ln n` and AICc :math:`= -2\\ell + 2k + 2k(k+1)/(n-k-1)`."""
    bic = -2 * loglik + k * np.log(n_eff)
    aicc = -2 * loglik + 2 * k + (2 * k * (k + 1) / (n_eff - k - 1) if n_eff - k - 1 > 0 else np.inf)
    return float(bic), float(aicc)
