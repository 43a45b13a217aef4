"""The radar spacing-error estimate that eq. 6 needs: the paper's world filters the raw
error exponentially; on the road a Kalman filter on the radar's gap and relative speed,
with the radar's stated noise, gives the estimate and its uncertainty."""

from __future__ import annotations

import math
from typing import NamedTuple


def policy_gap_m(standstill_m: float, time_gap_s: float, v_mps: float) -> float:
    """The spacing policy's gap at a speed: constant (time_gap_s 0) or r + h v."""
    return standstill_m + time_gap_s * v_mps


def spacing_error_m(desired_gap_m: float, gap_m: float) -> float:
    """Positive when the vehicle is closer than desired."""
    return desired_gap_m - gap_m


def filter_step(previous_m: float | None, raw_m: float, dt_s: float, tau_s: float,
                samples: int = 1 << 30) -> float:
    """One step of an exponential filter with time constant ``tau_s`` (0: no filtering).

    ``samples``: how many the filter has taken in before this one. Until the exponential
    weight would exceed 1 / (samples + 1) the filter is the plain running mean, so it does
    not start from (and then linger on) one noisy first reading.
    """
    if previous_m is None or tau_s <= 0.0:
        return raw_m
    alpha = max(dt_s / (tau_s + dt_s), 1.0 / (samples + 1))
    return previous_m + alpha * (raw_m - previous_m)


def warmed_up(samples: int, tau_s: float, period_s: float) -> bool:
    """The filtered error is trusted after one time constant's worth of samples."""
    return samples * period_s >= tau_s


class GapTrack(NamedTuple):
    """The Kalman filter's estimate of the radar's target: gap and relative speed (the
    predecessor's minus the ego's), their covariance, and the time of the last sample."""

    gap_m: float
    rel_mps: float
    p_gg: float  # var(gap), m^2
    p_gr: float  # cov(gap, rel)
    p_rr: float  # var(rel), (m/s)^2
    t_s: float


def track_step(track: GapTrack | None, gap_m: float, rel_mps: float, t_s: float,
               ego_accel_mps2: float, gap_sd_m: float, rel_sd_mps: float,
               accel_sd_mps2: float) -> GapTrack:
    """One radar sample into the filter: the state carried to the sample's time (the gap
    grows by the relative speed, the relative speed falls by the ego's measured
    acceleration; the predecessor's own acceleration is the process noise, white with
    ``accel_sd_mps2``), then updated by the sample's gap and relative speed with the
    radar's stated noise (``gap_sd_m``, ``rel_sd_mps``, independent). The first sample
    starts it at its reading with the radar's variance."""
    r_g, r_r = gap_sd_m * gap_sd_m, rel_sd_mps * rel_sd_mps
    if track is None:
        return GapTrack(gap_m, rel_mps, r_g, 0.0, r_r, t_s)
    dt = t_s - track.t_s
    if dt < 0.0:
        dt = 0.0
    # predict: x = F x + B u, P = F P F' + Q (Q of white acceleration over dt)
    g = track.gap_m + dt * track.rel_mps - 0.5 * dt * dt * ego_accel_mps2
    r = track.rel_mps - dt * ego_accel_mps2
    q = accel_sd_mps2 * accel_sd_mps2
    p_gg = track.p_gg + 2.0 * dt * track.p_gr + dt * dt * track.p_rr + q * dt ** 4 / 4.0
    p_gr = track.p_gr + dt * track.p_rr + q * dt ** 3 / 2.0
    p_rr = track.p_rr + q * dt * dt
    # update with z = (gap, rel), H = I, R = diag(r_g, r_r)
    s_gg, s_gr, s_rr = p_gg + r_g, p_gr, p_rr + r_r
    det = s_gg * s_rr - s_gr * s_gr
    i_gg, i_gr, i_rr = s_rr / det, -s_gr / det, s_gg / det  # S^-1
    k_gg = p_gg * i_gg + p_gr * i_gr  # K = P S^-1
    k_gr = p_gg * i_gr + p_gr * i_rr
    k_rg = p_gr * i_gg + p_rr * i_gr
    k_rr = p_gr * i_gr + p_rr * i_rr
    y_g, y_r = gap_m - g, rel_mps - r
    g += k_gg * y_g + k_gr * y_r
    r += k_rg * y_g + k_rr * y_r
    # P = (I - K) P
    n_gg = (1.0 - k_gg) * p_gg - k_gr * p_gr
    n_gr = (1.0 - k_gg) * p_gr - k_gr * p_rr
    n_rr = -k_rg * p_gr + (1.0 - k_rr) * p_rr
    return GapTrack(g, r, n_gg, n_gr, n_rr, t_s)


def significant_error_m(eps_m: float, var_m2: float, z: float) -> float:
    """The spacing error as eq. 6 is to judge it: the estimate less ``z`` of its standard
    deviations (a one-sided bound), so eps_max is exceeded only where the error is
    significant against the estimate's own uncertainty."""
    return eps_m - z * math.sqrt(var_m2) if var_m2 > 0.0 else eps_m
