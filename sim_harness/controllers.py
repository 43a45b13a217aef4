"""Longitudinal controllers from Plexe / Rajamani (also SUMO's CC car-following model).

Pure functions: each returns a commanded acceleration and reads no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class CaccGains:
    """PATH CACC, u = a1 a_pred + a2 a_lead + a3 (v - v_pred) + a4 (v - v_lead) + a5 eps."""

    c1: float = 0.5  # weight of the leader
    xi: float = 1.0  # damping ratio
    omega_n: float = 0.2  # bandwidth, rad/s
    desired_gap_m: float = 2.0

    @property
    def coefficients(self) -> tuple[float, float, float, float, float]:
        root = math.sqrt(self.xi * self.xi - 1.0)
        a1 = 1.0 - self.c1
        a2 = self.c1
        a3 = -(2.0 * self.xi - self.c1 * (self.xi + root)) * self.omega_n
        a4 = -self.c1 * (self.xi + root) * self.omega_n
        a5 = -self.omega_n * self.omega_n
        return a1, a2, a3, a4, a5


@dataclass(frozen=True, slots=True)
class AccGains:
    """Rajamani 6.18, constant time gap: a = -(1/h)[(v - v_pred) + lambda(-gap + h v + d0)]."""

    headway_s: float = 1.2  # string stable above 2 * tau = 1.0 s
    lam: float = 0.1  # 1/s
    standstill_m: float = 2.0


def cacc_accel(coefficients: tuple[float, float, float, float, float], v_mps: float,
               gap_m: float, desired_gap_m: float, pred_speed_mps: float,
               pred_accel_mps2: float, lead_speed_mps: float, lead_accel_mps2: float) -> float:
    a1, a2, a3, a4, a5 = coefficients
    eps = desired_gap_m - gap_m
    return (a1 * pred_accel_mps2 + a2 * lead_accel_mps2 + a3 * (v_mps - pred_speed_mps)
            + a4 * (v_mps - lead_speed_mps) + a5 * eps)


def acc_accel(gains: AccGains, v_mps: float, gap_m: float, rel_speed_mps: float) -> float:
    """``rel_speed_mps`` is predecessor minus ego, as a radar measures it."""
    spacing_error = -gap_m + gains.headway_s * v_mps + gains.standstill_m
    return -(1.0 / gains.headway_s) * (-rel_speed_mps + gains.lam * spacing_error)


def speed_tracking_accel(v_mps: float, v_ref_mps: float, a_ref_mps2: float,
                         gain_per_s: float = 1.0) -> float:
    """The leader's cruise control: feed-forward of the profile plus a speed loop."""
    return a_ref_mps2 + gain_per_s * (v_ref_mps - v_mps)
