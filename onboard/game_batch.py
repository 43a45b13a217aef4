"""The selected equilibrium of many games at once (numpy), for sweeps and data generation.

The two fast paths of :func:`onboard.game.select` are vectorised; every row they do not
settle (degenerate games, roots of D_r) goes through the scalar solver, so the answer is
the scalar one row for row.
"""

from __future__ import annotations

import numpy as np

from onboard.game import select


def select_batch(w_r_na: np.ndarray, w_r_a: np.ndarray, w_n_na: np.ndarray,
                 w_n_a: np.ndarray, g0: np.ndarray, g_r: np.ndarray, g_n: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arrays = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in
                                   (w_r_na, w_r_a, w_n_na, w_n_a, g0, g_r, g_n)))
    w_r_na, w_r_a, w_n_na, w_n_a, g0, g_r, g_n = arrays
    shape = w_r_na.shape
    p = np.full(shape, np.nan)
    x_r = np.full(shape, np.nan)
    x_n = np.full(shape, np.nan)

    pure = (w_r_a != 0) & (w_n_a != 0)
    xr1 = (w_r_a > 0).astype(float)
    xn1 = (w_n_a > 0).astype(float)
    at_one = pure & (g0 + g_r * xr1 + g_n * xn1 >= 0)
    p[at_one], x_r[at_one], x_n[at_one] = 1.0, xr1[at_one], xn1[at_one]

    root_n = (w_n_na > 0) & (w_n_a < 0) | (w_n_na < 0) & (w_n_a > 0)
    root_r = (w_r_na > 0) & (w_r_a < 0) | (w_r_na < 0) & (w_r_a > 0)
    inner = pure & ~at_one & root_n & (g_n != 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        p_n = np.where(inner, w_n_na / (w_n_na - w_n_a), np.nan)
        p_r = np.where(root_r, w_r_na / (w_r_na - w_r_a), -1.0)
        d_r = w_r_na + p_n * (w_r_a - w_r_na)
        xr_n = (d_r > 0).astype(float)
        xn_n = -(g0 + g_r * xr_n) / g_n
    inner &= (d_r != 0) & (p_r < p_n) & (xn_n >= 0) & (xn_n <= 1)
    p[inner], x_r[inner], x_n[inner] = p_n[inner], xr_n[inner], xn_n[inner]

    rest = np.flatnonzero(~(at_one | inner).ravel())
    if rest.size:
        flat = [a.ravel() for a in arrays]
        pf, xrf, xnf = p.ravel(), x_r.ravel(), x_n.ravel()
        for i in rest:
            pf[i], xrf[i], xnf[i] = select(*(float(a[i]) for a in flat))
    return p, x_r, x_n


def solve_paper_batch(alpha_d: float, alpha_f: float, alpha_m: float, beta_t: float,
                      beta_s_values: np.ndarray, tpr: np.ndarray | float,
                      fpr: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P(a), P(acc|r), P(acc|nr)) of eq. 2-5 for arrays of bs (and rates)."""
    bs = np.asarray(beta_s_values, dtype=float)
    tpr = np.asarray(tpr, dtype=float)
    fpr = np.asarray(fpr, dtype=float)
    delta = beta_t - bs
    k = alpha_d + alpha_m
    w_n_a = (1 - tpr) * (k - delta)
    return select_batch(fpr * (delta - alpha_f), tpr * (k + delta), (1 - fpr) * (-alpha_f - delta),
                        w_n_a, alpha_m + (tpr - fpr) * delta, fpr * delta - tpr * (k + delta),
                        -(w_n_a + (1 - fpr) * delta))
