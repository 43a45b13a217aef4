"""String stability: the analytic gain against a closed-loop measurement.

For the constant-time-gap ACC law with a first-order engine lag, the predecessor-to-ego
transfer function is H(s) = (s + lambda) / (h tau s^3 + h s^2 + (1 + lambda h) s + lambda);
the ACC is string stable when |H(jw)| <= 1 at every w, which holds for h >= 2 tau.

For Ploeg's law, h du/dt = -u + K e + D u_pred with K(s) = kp + kd s, the spacing policy
H(s) = 1 + h s and the vehicle G(s) = 1 / (s^2 (tau s + 1)), the transfer from the
predecessor to the ego (in acceleration, speed or position alike) is

    Gamma(s) = (K G + D) / (H (1 + K G)),

where D is what the feed-forward sees of the predecessor's commanded acceleration: the
beacon's, one step late (D = exp(-dt s); with no delay Gamma = 1 / H, string stable at any
h), or, for dCACC, its acceleration estimated from the radar, which lags the command by the
engine and the estimator's filter: D = 1 / ((tau s + 1)(T_f s + 1)).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from sim_harness.model.controllers import (
    AccGains,
    DcaccGains,
    PloegGains,
    acc_accel,
    estimated_pred_accel,
    ploeg_accel,
)
from sim_harness.model.dynamics import VehicleParams, advance, engine_alpha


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
    def acc(t: np.ndarray) -> Command:
        return lambda k, gap, v, a, v_pred: acc_accel(gains, v, gap, v_pred - v)

    return _closed_loop_gain(params, omega_rad_s, dt_s, v0_mps, amplitude_mps, periods,
                             gains.headway_s * v0_mps + gains.standstill_m, acc)


# the follower's command at step k from (k, gap, its speed, its acceleration, the
# predecessor's speed); made for the run's time grid
Command = Callable[[int, float, float, float, float], float]


def _closed_loop_gain(params: VehicleParams, omega_rad_s: float, dt_s: float, v0_mps: float,
                      amplitude_mps: float, periods: int, gap0_m: float,
                      make_command: Callable[[np.ndarray], Command]) -> float:
    """A follower behind a predecessor whose speed is prescribed, v0 + A sin(w t), from the
    gap ``gap0_m``: its speed amplitude over the predecessor's once settled."""
    period_s = 2 * math.pi / omega_rad_s
    settle_s = max(6 * period_s, 60.0)
    n_steps = int((settle_s + periods * period_s) / dt_s)
    alpha = engine_alpha(dt_s, params.engine_tau_s)
    x_pred, x, v, a = gap0_m + params.length_m, 0.0, v0_mps, 0.0
    t = np.arange(n_steps) * dt_s
    v_pred = v0_mps + amplitude_mps * np.sin(omega_rad_s * t)
    command = make_command(t)
    v_follow = np.empty(n_steps)
    for k in range(n_steps):
        gap = x_pred - params.length_m - x
        u = command(k, gap, v, a, float(v_pred[k]))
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


def ploeg_analytic_gain(gains: PloegGains, tau_s: float, omega_rad_s: float,
                        delay_s: float = 0.0, filter_s: float | None = None,
                        feed_forward: bool = True) -> float:
    """|Gamma(jw)| with the beacon's command ``delay_s`` late, or (``filter_s`` given) the
    radar's estimate behind a filter of that time constant (dCACC); without
    ``feed_forward``, D = 0 (the same law as an ACC)."""
    s = 1j * omega_rad_s
    g = 1.0 / (s * s * (tau_s * s + 1.0))
    k = gains.kp + gains.kd * s
    h = 1.0 + gains.headway_s * s
    d = (1.0 / ((tau_s * s + 1.0) * (filter_s * s + 1.0)) if filter_s is not None
         else np.exp(-delay_s * s))
    if not feed_forward:
        d = 0.0
    return float(abs((k * g + d) / (h * (1.0 + k * g))))


def ploeg_peak_gain(gains: PloegGains, tau_s: float, delay_s: float = 0.0,
                    filter_s: float | None = None, feed_forward: bool = True) -> float:
    """The largest |Gamma(jw)| over 1e-3..1e2 rad/s."""
    return max(ploeg_analytic_gain(gains, tau_s, w, delay_s, filter_s, feed_forward)
               for w in np.logspace(-3, 2, 4000))


def ploeg_measured_gain(gains: PloegGains, params: VehicleParams, omega_rad_s: float,
                        dcacc: DcaccGains | None = None, dt_s: float = 0.01,
                        v0_mps: float = 20.0, amplitude_mps: float = 0.5,
                        periods: int = 12) -> float:
    """The follower's speed amplitude over its predecessor's, in steady state, with the
    law as the platoon model runs it: ``ploeg_accel`` on exact gap and speeds, fed the
    predecessor's commanded acceleration as its beacon carries it (last step's), or, with
    ``dcacc``, the radar's estimate (``estimated_pred_accel``) instead."""
    w, amp, tau = omega_rad_s, amplitude_mps, params.engine_tau_s

    def ploeg(t: np.ndarray) -> Command:
        # what the predecessor commanded to drive its speed through its lag: a + tau da/dt
        u_pred = amp * w * np.cos(w * t) - tau * amp * w * w * np.sin(w * t)
        state = {"u": 0.0, "est": 0.0, "prev_rel": 0.0}

        def command(k: int, gap: float, v: float, a: float, v_pred: float) -> float:
            rel = v_pred - v
            if dcacc is None:
                feed = float(u_pred[k - 1]) if k else 0.0  # the beacon carries last step's
            else:
                state["est"] = estimated_pred_accel(dcacc, state["est"], a, rel,
                                                    state["prev_rel"] if k else rel, dt_s)
                feed = state["est"]
            state["prev_rel"] = rel
            state["u"] = ploeg_accel(gains, state["u"], dt_s, v, a, gap, v_pred, feed)
            return state["u"]

        return command

    return _closed_loop_gain(params, w, dt_s, v0_mps, amp, periods,
                             gains.desired_gap_m(v0_mps), ploeg)
