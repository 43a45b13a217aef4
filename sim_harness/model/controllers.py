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


class RelativeSpeed(StrEnum):
    """Where PATH CACC's ``v - v_pred`` comes from: the predecessor's beaconed speed
    against the ego's odometer (Plexe's, the paper's), or the radar's range rate, which an
    odometer's scale error does not bias (a3/a5 = 7.5 m of steady spacing error per m/s of
    speed bias otherwise)."""

    BEACON = "beacon"
    RADAR = "radar"


@dataclass(frozen=True, slots=True)
class CaccGains:
    """PATH CACC, u = a1 a_pred + a2 a_lead + a3 (v - v_pred) + a4 (v - v_lead) + a5 eps."""

    c1: float = 0.5  # weight of the leader
    xi: float = 1.0  # damping ratio
    omega_n: float = 0.2  # bandwidth, rad/s
    desired_gap_m: float = 2.0
    relative_speed: RelativeSpeed = RelativeSpeed.BEACON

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


@dataclass(frozen=True, slots=True)
class ManoeuvreGains:
    """Leaving and rejoining CACC as manoeuvres, as truck platooning practice (ENSEMBLE)
    drives them, rather than as a jump to the fallback law's raw command (the paper's, with
    ``enabled`` False).

    Out of CACC (for loss, the guard or a fault) a follower drives a time-gap law on its
    radar with the predecessor's acceleration estimated from it (as Ploeg's degraded CACC
    does, through two low-passes: :func:`smoothed_pred_accel`),
    ``a = a_pred_est + (1/h) (v_rel + lambda (gap - gap_ref))``, where the reference gap
    starts at the gap it had and opens towards ``standstill_m + time_gap_s v`` no faster than
    keeps the command within ``open_decel_mps2`` below the predecessor's estimated
    acceleration: braking that the predecessor's own braking or a closing gap needs is never
    limited, only the opening. Back in CACC, the cooperative law's gap closes from the one
    it had to its own no faster than keeps the command within ``close_accel_mps2`` above the
    predecessor's acceleration. When to go back is the guard's (``policy.return_hold_s``).
    """

    enabled: bool = False
    time_gap_s: float = 1.5  # ENSEMBLE's driver-supported gap; between CACC's and ACC's
    standstill_m: float = 2.0
    lam_per_s: float = 0.2
    open_decel_mps2: float = 1.0
    close_accel_mps2: float = 0.5
    # the predecessor's acceleration from the radar: its measured speed low-passed, the
    # derivative low-passed again (a 100 Hz radar's white 0.3 m/s: an sd of 0.16 m/s^2, where
    # dCACC's single 0.1 s filter on a raw difference gives 2.8)
    accel_filter_s: float = 0.2

    def __post_init__(self) -> None:
        for name in ("time_gap_s", "lam_per_s", "open_decel_mps2", "close_accel_mps2",
                     "accel_filter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"manoeuvre.{name} must be a number > 0, got {value!r}")
        if not (math.isfinite(self.standstill_m) and self.standstill_m >= 0):
            raise ValueError(f"manoeuvre.standstill_m must be >= 0, got {self.standstill_m!r}")

    def target_gap_m(self, v_mps: float) -> float:
        return self.standstill_m + self.time_gap_s * max(v_mps, 0.0)


def smoothed_pred_accel(gains: ManoeuvreGains, speed_f_mps: float | None,
                        accel_f_mps2: float, pred_speed_mps: float, dt_s: float
                        ) -> tuple[float, float]:
    """One radar track into the fallback's estimate of the predecessor's acceleration: its
    speed as measured (the ego's odometer plus the radar's relative speed) through a
    first-order low-pass, the low-pass's own derivative ((x - y) / tau) through a second.
    Both parts of the speed pass the same filters, so the ego's own braking does not read
    as the predecessor's. Returns the new (filtered speed, filtered acceleration); the first
    track (``speed_f_mps`` None) starts the filter at it."""
    if speed_f_mps is None:
        return pred_speed_mps, 0.0
    tau = gains.accel_filter_s
    alpha = dt_s / (tau + dt_s)
    derivative = (pred_speed_mps - speed_f_mps) / (tau + dt_s)
    return (speed_f_mps + alpha * (pred_speed_mps - speed_f_mps),
            accel_f_mps2 + alpha * (derivative - accel_f_mps2))


def fallback_accel(gains: ManoeuvreGains, gap_m: float, rel_speed_mps: float,
                   pred_accel_mps2: float, gap_ref_m: float) -> float:
    """The fallback's time-gap law at a reference gap."""
    return pred_accel_mps2 + (rel_speed_mps + gains.lam_per_s * (gap_m - gap_ref_m)) \
        / gains.time_gap_s


def opened_gap_ref_m(gains: ManoeuvreGains, v_mps: float, gap_m: float, rel_speed_mps: float,
                     pred_accel_mps2: float, gap_ref_m: float, max_gap_m: float = math.inf
                     ) -> float:
    """The next reference gap of the opening: towards the target gap, as far as the command
    it gives stays within ``open_decel_mps2`` below the predecessor's acceleration (or no
    lower than holding the reference gives, when that is lower already); a target below
    the reference (the speed fell) is taken at once, as far as the command stays within
    ``close_accel_mps2`` above it. ``max_gap_m``: no target beyond it (a gap the radar
    still sees: the fallback drives on the radar alone)."""
    target = min(gains.target_gap_m(v_mps), max_gap_m)
    hold = fallback_accel(gains, gap_m, rel_speed_mps, pred_accel_mps2, gap_ref_m)
    slope = gains.lam_per_s / gains.time_gap_s  # the command falls this much per metre
    if target >= gap_ref_m:
        floor = min(hold, pred_accel_mps2 - gains.open_decel_mps2)
        return min(target, gap_ref_m + (hold - floor) / slope)
    ceiling = max(hold, pred_accel_mps2 + gains.close_accel_mps2)
    return max(target, gap_ref_m - (ceiling - hold) / slope)


def closed_extra_gap_m(gains: ManoeuvreGains, extra_m: float, u_extra: float, u_none: float,
                       pred_accel_mps2: float) -> float:
    """The next extra gap over the cooperative law's own while CACC closes in: ``u_extra``
    the law's command at the extra gap, ``u_none`` at none (the law is affine in it); the
    extra gap shrinks as far as the command stays within ``close_accel_mps2`` above the
    predecessor's acceleration (or no higher than holding it gives)."""
    if extra_m <= 0.0 or u_none <= u_extra:
        return 0.0 if u_none <= u_extra else extra_m
    ceiling = max(u_extra, pred_accel_mps2 + gains.close_accel_mps2)
    per_m = (u_none - u_extra) / extra_m  # the command rises this much per metre closed
    return max(0.0, extra_m - (ceiling - u_extra) / per_m)
