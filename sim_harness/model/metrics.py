"""Metrics over a run's trace: the Table 1 utilities over 200-step windows."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from onboard.core.config import DefenderKind
from onboard.core.messages import Mode
from onboard.core.payoffs import PayoffConfig
from sim_harness.model.trace import Trace

WINDOW_STEPS = 200


class WindowUtilities(NamedTuple):
    attacker_realized: float  # mean over windows of the per-step realised utility
    defender_realized: float
    attacker_expected: float  # of the strategies both played that step, over the detector
    defender_expected: float
    windows: int


def _leaf_utilities(cfg: PayoffConfig, bs: np.ndarray, attack: np.ndarray, report: np.ndarray,
                    acc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Realised (defender, attacker) utilities of eq. 2-5, elementwise."""
    ad, af, am, bt = cfg.alpha_d, cfg.alpha_f, cfg.alpha_m, cfg.beta_t
    ud1 = np.where(acc, np.where(attack, ad, -af), np.where(attack, -am, 0.0))
    ua1 = np.where(acc, np.where(attack, -ad, 0.0), np.where(attack, am, 0.0))
    follows_report = acc == report  # acc on r, cacc on nr earn bt; the others bs
    u2 = np.where(follows_report, bt, bs)
    return ud1 + u2, ua1 - u2


def _expected(cfg: PayoffConfig, bs: np.ndarray, p: np.ndarray, x_r: np.ndarray,
              x_n: np.ndarray, tpr: float, fpr: float) -> tuple[np.ndarray, np.ndarray]:
    ud = np.zeros_like(bs)
    ua = np.zeros_like(bs)
    for attack, p_s, rate in ((True, p, tpr), (False, 1.0 - p, fpr)):
        for report, p_o in ((True, rate), (False, 1.0 - rate)):
            x = x_r if report else x_n
            for acc, p_d in ((True, x), (False, 1.0 - x)):
                w = p_s * p_o * p_d
                d, a = _leaf_utilities(cfg, bs, np.full(bs.shape, attack),
                                       np.full(bs.shape, report), np.full(bs.shape, acc))
                ud += w * d
                ua += w * a
    return ud, ua


def window_utilities(trace: Trace, cfg: PayoffConfig, defender: DefenderKind, tpr: float,
                     fpr: float, window_steps: int = WINDOW_STEPS) -> WindowUtilities:
    """Table 1 analog: utilities after onset, averaged in windows of 200 steps (2 s)."""
    if trace.onset_time_s is None:
        return WindowUtilities(float("nan"), float("nan"), float("nan"), float("nan"), 0)
    post = (trace.t_s >= trace.onset_time_s) & np.isfinite(trace.beta_s)
    bs = trace.beta_s[post]
    attack = trace.offset_mps[post] != 0.0
    report = trace.report[post]
    acc = trace.target_mode[post] != int(Mode.CACC)
    ud, ua = _leaf_utilities(cfg, bs, attack, report, acc)
    if defender is DefenderKind.GAME:
        x_r, x_n = trace.p_acc_given_r[post], trace.p_acc_given_nr[post]
    elif defender is DefenderKind.RULE:
        x_r, x_n = np.ones_like(bs), np.zeros_like(bs)
    else:
        x_r = x_n = np.zeros_like(bs)
    ud_e, ua_e = _expected(cfg, bs, trace.attacker_p_attack[post], x_r, x_n, tpr, fpr)
    n_windows = len(bs) // window_steps
    if n_windows == 0:
        return WindowUtilities(float("nan"), float("nan"), float("nan"), float("nan"), 0)
    cut = n_windows * window_steps

    def mean_of_windows(values: np.ndarray) -> float:
        return float(values[:cut].reshape(n_windows, window_steps).mean(axis=1).mean())

    return WindowUtilities(mean_of_windows(ua), mean_of_windows(ud), mean_of_windows(ua_e),
                           mean_of_windows(ud_e), n_windows)
