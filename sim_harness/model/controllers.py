"""Longitudinal controllers from Plexe / Rajamani / Ploeg (also SUMO's CC car-following
model), and the paper's own ACC.

Pure functions: each returns a commanded acceleration and reads no clock. Ploeg's laws keep
one state, the controller's previous desired acceleration, which the caller holds.

- cooperative (CACC): PATH's (Rajamani 7.39, constant 2 m spacing, the paper's) or Ploeg's
  (a 0.5 s time gap, its desired acceleration a first-order filter of the predecessor's:
  ``h du/dt = -u + kp e + kd de/dt + u_pred``, with ``e = gap - (r + h v)``);
- degraded (dCACC, Ploeg et al. 2015, graceful degradation): Ploeg's law at a longer time
  gap on the radar alone, the predecessor's acceleration estimated as the ego acceleration
  plus the filtered derivative of the radar's relative speed;
- sensor-only (ACC): Rajamani's constant time gap (h 1.2 s, string stable above 2 tau), or
  the paper's, ``a = KP v_rel + KI (gap_des - gap)`` with KP 1, KI -0.25 and a constant 2 m
  desired gap; beyond the radar's range (no target) a follower holds the set speed as a
  cruise control does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum


class Cooperative(StrEnum):
    PATH = "path"
    PLOEG = "ploeg"


class AccLaw(StrEnum):
    PAPER = "paper"
    RAJAMANI = "rajamani"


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


@dataclass(frozen=True, slots=True)
class PloegGains:
    """Ploeg's CACC at Plexe's (and SUMO CC's) parameters: ccph, ccpkp, ccpkd."""

    headway_s: float = 0.5
    kp: float = 0.2
    kd: float = 0.7
    standstill_m: float = 2.0  # r: SUMO's CC model has 2 m

    def desired_gap_m(self, v_mps: float) -> float:
        return self.standstill_m + self.headway_s * v_mps


def ploeg_accel(gains: PloegGains, u_prev_mps2: float, dt_s: float, v_mps: float,
                a_mps2: float, gap_m: float, pred_speed_mps: float, pred_accel_mps2: float
                ) -> float:
    """One step of Ploeg's law (forward Euler, as SUMO's CC model integrates it):
    ``u_prev_mps2`` the controller's previous desired acceleration, ``a_mps2`` the ego's
    actual acceleration, ``pred_accel_mps2`` the predecessor's (commanded, from its beacon,
    or estimated)."""
    h = gains.headway_s
    e = gap_m - (gains.standstill_m + h * v_mps)
    e_dot = pred_speed_mps - v_mps - h * a_mps2
    return u_prev_mps2 + dt_s / h * (-u_prev_mps2 + gains.kp * e + gains.kd * e_dot
                                     + pred_accel_mps2)


@dataclass(frozen=True, slots=True)
class DcaccGains:
    """Ploeg's degraded CACC: the CACC law on the radar alone. The estimated acceleration
    lags the commanded one a beacon carries by the engine lag and the filter, so the law
    needs a longer time gap than CACC's 0.5 s: with a 0.5 s lag and a 0.1 s filter it is
    string stable from 1.52 s, where the same law without the feed-forward (Ploeg's ACC)
    needs 3.16 s (``sim_harness.model.string_stability``; Ploeg et al. 2015 find the same order)."""

    headway_s: float = 1.6
    kp: float = 0.2
    kd: float = 0.7
    standstill_m: float = 2.0
    accel_filter_s: float = 0.1  # low-pass of the predecessor's estimated acceleration

    @property
    def ploeg(self) -> PloegGains:
        return PloegGains(self.headway_s, self.kp, self.kd, self.standstill_m)


def estimated_pred_accel(gains: DcaccGains, previous_mps2: float, a_mps2: float,
                         rel_speed_mps: float, prev_rel_speed_mps: float, dt_s: float
                         ) -> float:
    """The predecessor's acceleration from onboard sensors, one filter step: ego
    acceleration plus the derivative of the radar's relative speed, low-passed."""
    raw = a_mps2 + (rel_speed_mps - prev_rel_speed_mps) / dt_s
    alpha = dt_s / (gains.accel_filter_s + dt_s)
    return previous_mps2 + alpha * (raw - previous_mps2)


@dataclass(frozen=True, slots=True)
class PaperAccGains:
    """The paper's ACC (its supplementary materials): on the radar alone, a constant
    desired gap."""

    kp: float = 1.0
    ki: float = -0.25
    desired_gap_m: float = 2.0


def paper_acc_accel(gains: PaperAccGains, gap_m: float, rel_speed_mps: float) -> float:
    """``a = KP v_rel + KI (gap_des - gap)``; ``rel_speed_mps`` predecessor minus ego."""
    return gains.kp * rel_speed_mps + gains.ki * (gains.desired_gap_m - gap_m)
