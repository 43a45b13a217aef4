"""The selected equilibrium of many paper games at once (numpy), for sweeps and data
generation.

The two fast paths of :func:`onboard.core.game.select` are vectorised with the same tie margins;
every row they do not settle (degenerate games, roots of D_r above that of D_n, decisions
too close to a tie for floats) goes through the scalar :func:`solve_paper` (memoised: eq. 6
repeats bs), so the answer is the scalar one, row for row.
"""

from __future__ import annotations

import numpy as np

from onboard.core.game import FLOAT_TIE_PROB, FLOAT_TIE_REL
from onboard.core.payoffs import solve_paper_cached


def solve_paper_batch(alpha_d: float, alpha_f: float, alpha_m: float, beta_t: float,
                      beta_s_values: np.ndarray, tpr: np.ndarray | float,
                      fpr: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P(a), P(acc|r), P(acc|nr)) of eq. 2-5 for arrays of bs (and of the rates)."""
    bs, t, f = np.broadcast_arrays(np.asarray(beta_s_values, dtype=float),
                                   np.asarray(tpr, dtype=float), np.asarray(fpr, dtype=float))
    ad, af, am, bt = (float(v) for v in (alpha_d, alpha_f, alpha_m, beta_t))
    tol = FLOAT_TIE_REL * (abs(ad) + abs(af) + abs(am) + abs(bt) + np.abs(bs)) + 1e-300
    delta = bt - bs
    k = ad + am
    w_r_na = f * (delta - af)
    w_r_a = t * (k + delta)
    w_n_na = (1 - f) * (-af - delta)
    w_n_a = (1 - t) * (k - delta)
    g0 = am + (t - f) * delta
    g_r = f * delta - t * (k + delta)
    g_n = -(w_n_a + (1 - f) * delta)

    p = np.full(bs.shape, np.nan)
    x_r = np.full(bs.shape, np.nan)
    x_n = np.full(bs.shape, np.nan)

    clear = (np.abs(w_r_a) > tol) & (np.abs(w_n_a) > tol)
    xr1 = (w_r_a > 0).astype(float)
    xn1 = (w_n_a > 0).astype(float)
    a_at_1 = g0 + g_r * xr1 + g_n * xn1
    at_one = clear & (a_at_1 > tol)
    p[at_one], x_r[at_one], x_n[at_one] = 1.0, xr1[at_one], xn1[at_one]

    inner = (clear & (a_at_1 < -tol) & (np.abs(g_n) > tol)
             & (((w_n_na > tol) & (w_n_a < 0)) | ((w_n_na < -tol) & (w_n_a > 0))))
    root_r = ((w_r_na > 0) & (w_r_a < 0)) | ((w_r_na < 0) & (w_r_a > 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        p_n = w_n_na / (w_n_na - w_n_a)
        p_r = np.where(root_r, w_r_na / (w_r_na - w_r_a), -1.0)
        d_r = w_r_na + p_n * (w_r_a - w_r_na)
        xr_n = (d_r > 0).astype(float)
        xn_n = -(g0 + g_r * xr_n) / g_n
    inner &= ((np.abs(d_r) > tol) & (p_r < p_n - FLOAT_TIE_PROB)
              & (xn_n > FLOAT_TIE_PROB) & (xn_n < 1 - FLOAT_TIE_PROB))
    p[inner], x_r[inner], x_n[inner] = p_n[inner], xr_n[inner], xn_n[inner]

    pf, xrf, xnf = p.reshape(-1), x_r.reshape(-1), x_n.reshape(-1)
    bsf, tf, ff = bs.reshape(-1), t.reshape(-1), f.reshape(-1)
    for i in np.flatnonzero(~(at_one | inner).reshape(-1)):
        profile = solve_paper_cached(ad, af, am, bt, float(bsf[i]), float(tf[i]), float(ff[i]))
        pf[i], xrf[i], xnf[i] = profile[0], profile[1], profile[2]
    return pf.reshape(bs.shape), xrf.reshape(bs.shape), xnf.reshape(bs.shape)
