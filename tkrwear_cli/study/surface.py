"""Quadratic response surface of a study's result over its continuous settings (pure NumPy/SciPy).

Fitted to the *model's* results (the cases of a sweep), not to measured data. With the settings
scaled to z in [-1, 1] over the sampled range,

    y(z) = b0 + sum_i b_i z_i + sum_{i<=j} b_ij z_i z_j        (p = 1 + d + d(d+1)/2 terms)

by least squares. The residual of a deterministic model is the quadratic's lack of fit, not
noise; its variance s^2 = RSS / (n - p) gives cov(b) = s^2 (X^T X)^-1 (none when n = p). The
optimum is the minimum of y inside the sampled box (no extrapolation); its uncertainty is the
SE of y there, sqrt(phi^T cov phi), and the SD of the minimiser over ``n_boot`` coefficient
draws b ~ N(b_hat, cov) (parametric bootstrap).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from tkrwear_cli.errors import TkrwearError


def n_terms(d: int) -> int:
    return 1 + d + d * (d + 1) // 2


def features(z: np.ndarray) -> np.ndarray:
    """Design matrix of the full quadratic in z (rows = points): 1, z_i, z_i z_j (i <= j)."""
    z = np.atleast_2d(np.asarray(z, float))
    cols = [np.ones(len(z))] + [z[:, i] for i in range(z.shape[1])]
    cols += [z[:, i] * z[:, j] for i, j in itertools.combinations_with_replacement(range(z.shape[1]), 2)]
    return np.column_stack(cols)


@dataclass
class ResponseSurface:
    keys: list
    lo: np.ndarray
    hi: np.ndarray
    beta: np.ndarray
    cov: np.ndarray | None
    n: int
    rss: float
    tss: float = 0.0  # total sum of squares about the mean (R^2 = 1 - rss / tss)

    def z(self, x) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, float))
        return 2.0 * (x - self.lo) / (self.hi - self.lo) - 1.0

    def predict(self, x) -> tuple[np.ndarray, np.ndarray | None]:
        """y and its SE (None without a covariance) at the settings ``x`` (rows = points)."""
        phi = features(self.z(x))
        y = phi @ self.beta
        se = None if self.cov is None else np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", phi, self.cov, phi), 0.0))
        return y, se


def fit_quadratic(x, y, keys) -> ResponseSurface:
    """Least-squares quadratic of ``y`` over the settings ``x`` (n x d), scaled over their range.

    Raises
    ------
    TkrwearError
        Fewer points than terms, or a key with a single value.
    """
    x, y = np.atleast_2d(np.asarray(x, float)), np.asarray(y, float)
    if x.shape[0] != len(y):
        x = x.T
    n, d = x.shape
    p = n_terms(d)
    lo, hi = x.min(axis=0), x.max(axis=0)
    if np.any(hi <= lo):
        raise TkrwearError(f"response surface: {keys[int(np.argmin(hi - lo))]} takes a single value; nothing to fit")
    if n < p:
        raise TkrwearError(f"response surface: {n} cases for a quadratic in {d} setting(s) with {p} terms; "
                           f"expected at least {p}")
    surf = ResponseSurface(list(keys), lo, hi, np.zeros(p), None, n, 0.0, float(np.sum((y - y.mean()) ** 2)))
    X = features(surf.z(x))
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    rss = float(np.sum((X @ beta - y) ** 2))
    cov = rss / (n - p) * np.linalg.pinv(X.T @ X) if n > p else None
    surf.beta, surf.cov, surf.rss = beta, cov, rss
    return surf


def _argmin_box(beta: np.ndarray, d: int, starts: np.ndarray) -> np.ndarray:
    """Minimiser of the quadratic with coefficients ``beta`` on z in [-1, 1]^d (L-BFGS-B, several starts)."""
    from scipy.optimize import minimize

    def f(z):
        return float((features(z[None, :]) @ beta)[0])

    best = None
    for z0 in starts:
        r = minimize(f, z0, method="L-BFGS-B", bounds=[(-1.0, 1.0)] * d)
        if best is None or r.fun < best.fun:
            best = r
    return best.x


def optimum(surf: ResponseSurface, n_boot: int = 200, seed: int = 0) -> dict:
    """The predicted minimum of the surface inside the sampled box, with its uncertainty.

    Returns
    -------
    dict: ``settings`` (key -> value at the minimum), ``predicted`` (y there), ``predicted_se``
    (None without a covariance), ``settings_sd`` (key -> SD over the bootstrap, None without a
    covariance), ``on_boundary`` (keys whose optimum lies on the sampled range's edge: the true
    optimum may lie outside it), ``n_cases``, ``n_terms``, ``rms_lack_of_fit``, ``r2`` (the share of
    the cases' spread the quadratic explains).
    """
    d = len(surf.keys)
    corners = np.array(list(itertools.product([-1.0, 1.0], repeat=d))) if d <= 4 else np.empty((0, d))
    starts = np.vstack([np.zeros((1, d)), corners])
    z_opt = _argmin_box(surf.beta, d, starts)
    x_opt = surf.lo + (z_opt + 1.0) / 2.0 * (surf.hi - surf.lo)
    y, se = surf.predict(x_opt[None, :])
    sd = None
    if surf.cov is not None and n_boot > 0:
        rng = np.random.default_rng(seed)
        draws = rng.multivariate_normal(surf.beta, surf.cov, size=n_boot, method="eigh")
        zs = np.array([_argmin_box(b, d, np.vstack([z_opt[None, :], starts])) for b in draws])
        xs = surf.lo + (zs + 1.0) / 2.0 * (surf.hi - surf.lo)
        sd = {k: float(v) for k, v in zip(surf.keys, xs.std(axis=0, ddof=1))}
    return {"settings": {k: float(v) for k, v in zip(surf.keys, x_opt)}, "predicted": float(y[0]),
            "predicted_se": None if se is None else float(se[0]), "settings_sd": sd,
            "on_boundary": [k for k, z in zip(surf.keys, z_opt) if abs(abs(z) - 1.0) < 1e-6],
            "n_cases": surf.n, "n_terms": n_terms(d),
            "rms_lack_of_fit": float(np.sqrt(surf.rss / surf.n)),
            "r2": float(1.0 - surf.rss / surf.tss) if surf.tss > 0 else None,
            "note": "fitted to the model, not to measured data"}
