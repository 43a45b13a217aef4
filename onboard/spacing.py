"""The radar spacing-error estimate that eq. 6 needs."""

from __future__ import annotations


def spacing_error_m(desired_gap_m: float, gap_m: float) -> float:
    """Positive when the vehicle is closer than desired."""
    return desired_gap_m - gap_m


def filter_step(previous_m: float | None, raw_m: float, dt_s: float, tau_s: float) -> float:
    """One step of an exponential filter with time constant ``tau_s`` (0: no filtering)."""
    if previous_m is None or tau_s <= 0.0:
        return raw_m
    alpha = dt_s / (tau_s + dt_s)
    return previous_m + alpha * (raw_m - previous_m)
