"""Longitudinal vehicle dynamics with a first-order engine lag."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class VehicleParams:
    length_m: float = 4.0
    engine_tau_s: float = 0.5
    max_accel_mps2: float = 2.5
    max_decel_mps2: float = 9.0


def engine_alpha(dt_s: float, tau_s: float) -> float:
    """The lag filter's weight: a_k = alpha u_k + (1 - alpha) a_{k-1}."""
    return dt_s / (tau_s + dt_s)


def clamp_command(u_mps2: float, params: VehicleParams) -> float:
    if u_mps2 != u_mps2:  # NaN: never let it reach the engine
        return -params.max_decel_mps2
    return min(params.max_accel_mps2, max(-params.max_decel_mps2, u_mps2))


def advance(x_m: float, v_mps: float, a_mps2: float, u_mps2: float, alpha: float, dt_s: float
            ) -> tuple[float, float, float]:
    """One step: lagged acceleration, then speed (never negative), then position."""
    a = alpha * u_mps2 + (1.0 - alpha) * a_mps2
    v = v_mps + a * dt_s
    if v < 0.0:
        v = 0.0
        a = max(a, 0.0) if v_mps <= 0.0 else -v_mps / dt_s
    return x_m + v * dt_s, v, a
