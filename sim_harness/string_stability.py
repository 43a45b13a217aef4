"""ACC string stability: the analytic gain against a closed-loop measurement.

For the constant-time-gap ACC law with a first-order engine lag, the predecessor-to-ego
transfer function is H(s) = (s + lambda) / (h tau s^3 + h s^2 + (1 + lambda h) s + lambda);
the ACC is string stable when |H(jw)| <= 1 at every w, which holds for h >= 2 tau.
"""

from __future__ import annotations

import math

import numpy as np

from sim_harness.controllers import AccGains, acc_accel
from sim_harness.dynamics import VehicleParams, advance, engine_alpha


def analytic_gain(gains: AccGains, tau_s: float, omega_rad_s: float) -> float:
    s = 1j * omega_rad_s
    h, lam = gains.headway_s, gains.lam
    return abs((s + lam) / (h * tau_s * s**3 + h * s**2 + (1 + lam * h) * s + lam))


def measured_gain(gains: AccGains, params: VehicleParams, omega_rad_s: float,
                  dt_s: float = 0.01, v0_mps: float = 20.0, amplitude_mps: float = 0.5,
                  periods: int = 12) -> float:
    """Amplitude of the follower's speed over the predecessor's, in steady state.

    The predecessor's speed is prescribed, v0 + A sin(w t); the follower runs the ACC law
    on exact gap and relative speed. The first half of the run is discarded as transient;
    amplitudes come from a least-squares fit of a sinusoid at w.
    """
    period_s = 2 * math.pi / omega_rad_s
    settle_s = max(6 * period_s, 60.0)
    n_steps = int((settle_s + periods * period_s) / dt_s)
    alpha = engine_alpha(dt_s, params.engine_tau_s)
    gap0 = gains.headway_s * v0_mps + gains.standstill_m
    x_pred, x, v, a = gap0 + params.length_m, 0.0, v0_mps, 0.0
    t = np.arange(n_steps) * dt_s
    v_pred = v0_mps + amplitude_mps * np.sin(omega_rad_s * t)
    v_follow = np.empty(n_steps)
    for k in range(n_steps):
        gap = x_pred - params.length_m - x
        u = acc_accel(gains, v, gap, float(v_pred[k]) - v)
        x, v, a = advance(x, v, a, u, alpha, dt_s)
        v_follow[k] = v
        x_pred += float(v_pred[k]) * dt_s
    keep = t >= settle_s
    return _amplitude(t[keep], v_follow[keep], omega_rad_s) / _amplitude(
        t[keep], v_pred[keep], omega_rad_s)


def _amplitude(t: np.ndarray, y: np.ndarray, omega: float) -> float:
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(math.hypot(coef[0], coef[1]))
