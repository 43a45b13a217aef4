"""The radar spacing-error estimate that eq. 6 needs."""

from __future__ import annotations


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
