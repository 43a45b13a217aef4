"""Plausibility checks of the predecessor's beacon track (F2MD's consistency checks, on the
platoon's route coordinate): pure, one step per fresh beacon, their state in the cycle state.

Each check gives a statistic ``z``: the beacon's deviation from what physics allows, in units
of its tolerance (``z > 1``: the check fails). F2MD's legacy rule reports when any fails;
the confidence-weighted rule (CaTCh's idea) weighs how far each is past its tolerance.

- position consistency: the jump between two beacons within max speed x interval;
- speed consistency: the speed change between two beacons within max acceleration and
  deceleration;
- position-speed consistency: the distance the claimed positions travelled, over a window,
  against the claimed speeds integrated over it;
- acceleration-speed consistency: the claimed speed change over the window against the
  claimed (commanded) accelerations through the engine lag, integrated;
- beacon frequency: more beacons in a window than the beacon interval allows, by a margin
  (a rate, not the spacing of two: a sender that catches up after a stall sends a burst at
  its usual rate);
- speed against the radar: the mean, over the detector's window, of the claimed speed
  minus the radar's (ego speed + relative speed), once the window is half full;
- gap against the radar (F2MD's range and proximity plausibility, with the radar for the
  range): the gap the beacon claims (its front position carried to now, minus its length,
  minus the ego's position) against the radar's, each cycle; it needs the ego's position
  (EGO_POSITION) and does not judge without it;
- acceleration against the radar: the claimed commands through the engine lag against the
  predecessor's acceleration the radar gives (ego acceleration + the derivative of the
  relative speed), their difference through two low-passes (the radar's noise,
  differentiated, needs both), each radar sample;
- a Kalman filter of the track: claimed position and speed as measurements of a
  constant-acceleration model driven by the claimed commands through the engine lag; the
  normalised innovation (its chi-square statistic, two degrees of freedom) against a gate.

The windowed checks report the larger of the running window and the last full one, so a
failure does not vanish when a window restarts, and judge from the second window on (the
first starts the engine-lag estimate from a single beacon's command).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from onboard.core.detector import DetectorOutput
from onboard.core.features import CHECK_FEATURES, FEATURE_NAMES, Features
from onboard.core.messages import Beacon, RadarSample
from onboard.core.schema import spec, validate


@dataclass(frozen=True, slots=True)
class CheckConfig:
    max_speed_mps: float = spec(70.0, gt=0, doc="position consistency: the fastest a "
                                "vehicle goes")
    max_accel_mps2: float = spec(5.0, gt=0, doc="speed consistency: the hardest "
                                 "acceleration")
    max_decel_mps2: float = spec(10.0, gt=0, doc="speed consistency: the hardest braking")
    position_tolerance_m: float = spec(1.0, gt=0, doc="position consistency's margin, and "
                                       "position-speed consistency's over a window")
    speed_tolerance_mps: float = spec(0.5, gt=0, doc="speed consistency's margin, and "
                                      "acceleration-speed consistency's over a window")
    window_s: float = spec(1.0, gt=0, le=60, doc="of the position-speed and "
                           "acceleration-speed checks")
    engine_lag_s: float = spec(0.5, ge=0, le=10, doc="the claimed acceleration is the "
                               "command; the vehicle follows it through this lag")
    max_rate_factor: float = spec(2.0, gt=1, le=100, doc="more beacons in a window than "
                                  "this times the beacon rate fail the frequency check")
    radar_speed_tolerance_mps: float = spec(0.3, gt=0, doc="of the window's mean speed "
                                            "residual (radar sd 0.3 m/s: 7 sd of a 50-beacon "
                                            "mean)")
    vehicle_length_m: float = spec(4.0, gt=0, le=50, doc="the predecessor's, between its "
                                   "beaconed front and the rear the radar sees (Plexe's "
                                   "4 m car)")
    radar_gap_tolerance_m: float = spec(2.0, gt=0, doc="of the claimed gap against the "
                                        "radar's, each cycle (radar sd 0.3 m: 6.7 sd)")
    radar_accel_tolerance_mps2: float = spec(1.0, gt=0, doc="of the claimed acceleration "
                                             "against the radar's, filtered (its noise sd "
                                             "there: 0.08 m/s^2)")
    radar_accel_tau1_s: float = spec(0.2, gt=0, le=10, doc="the first low-pass of the "
                                     "acceleration residual")
    radar_accel_tau2_s: float = spec(0.5, gt=0, le=10, doc="the second")
    kalman_position_sd_m: float = spec(0.5, gt=0, doc="the Kalman filter's measurement "
                                       "noise of a claimed position")
    kalman_speed_sd_mps: float = spec(0.2, gt=0, doc="of a claimed speed")
    kalman_accel_sd_mps2: float = spec(1.0, gt=0, doc="its process noise: how far the "
                                       "true acceleration strays from the lagged commands")
    kalman_gate: float = spec(32.2, gt=0, doc="the innovation's chi-square (2 dof) at "
                              "which the check fails (a Gaussian exceeds it once in 10^7)")

    def __post_init__(self) -> None:
        validate(self)


class CheckState(NamedTuple):
    last: Beacon | None  # the predecessor's beacon the checks last took in
    accel_lag_mps2: float  # the claimed commands through the engine lag
    anchor: Beacon | None  # the window's first beacon
    travelled_m: float  # the claimed speeds integrated since the anchor
    gained_mps: float  # the lagged claimed accelerations integrated since the anchor
    held_position_speed_z: float  # the last full window's statistics
    held_accel_speed_z: float
    z: tuple[float, float, float, float, float]  # the statistics of the last beacon
    windows: int = 0  # full windows so far: the windowed checks judge from the first on
    count: int = 0  # beacons since the anchor
    held_frequency_z: float = 0.0
    kalman: tuple[float, float, float, float, float] = (0.0,) * 5  # p, v, P00, P01, P11
    kalman_z: float = 0.0


# In the order of the mode frame's ``checks`` bits (and of the features)
CHECK_NAMES = ("position", "speed", "position_speed", "accel_speed", "frequency",
               "speed_radar", "gap_radar", "kalman", "accel_radar")
N_CHECKS = len(CHECK_NAMES)
NO_Z = (0.0,) * 5  # the track's windowless and windowed checks (state.z)
EMPTY_CHECKS = CheckState(None, 0.0, None, 0.0, 0.0, 0.0, 0.0, NO_Z, 0, 0, 0.0, (0.0,) * 5,
                          0.0)


def lagged(accel_mps2: float, command_mps2: float, dt: float, lag_s: float) -> float:
    """One step of the engine lag, as the platoon model's: a_k = alpha u_k + (1 - alpha)
    a_(k-1), alpha = dt / (lag + dt)."""
    alpha = dt / (lag_s + dt) if lag_s > 0 else 1.0
    return alpha * command_mps2 + (1.0 - alpha) * accel_mps2


def _kalman_start(b: Beacon, cfg: CheckConfig) -> tuple[float, float, float, float, float]:
    return (b.position_m, b.speed_mps, cfg.kalman_position_sd_m ** 2, 0.0,
            cfg.kalman_speed_sd_mps ** 2)


def kalman_step(track: tuple[float, float, float, float, float], b: Beacon, dt: float,
                accel_mps2: float, cfg: CheckConfig
                ) -> tuple[tuple[float, float, float, float, float], float]:
    """One predict-update of the predecessor's (position, speed) on beacon ``b``, ``dt``
    after the last, driven by ``accel_mps2`` (the lagged claimed commands); the new track
    and the innovation's chi-square statistic."""
    p, v, p00, p01, p11 = track
    q = cfg.kalman_accel_sd_mps2 ** 2
    dt2 = dt * dt
    p = p + v * dt + 0.5 * accel_mps2 * dt2
    v = v + accel_mps2 * dt
    p00 = p00 + 2.0 * dt * p01 + dt2 * p11 + 0.25 * q * dt2 * dt2
    p01 = p01 + dt * p11 + 0.5 * q * dt2 * dt
    p11 = p11 + q * dt2
    y0, y1 = b.position_m - p, b.speed_mps - v
    s00, s01, s11 = p00 + cfg.kalman_position_sd_m ** 2, p01, p11 + cfg.kalman_speed_sd_mps ** 2
    det = s00 * s11 - s01 * s01
    nis = (s11 * y0 * y0 - 2.0 * s01 * y0 * y1 + s00 * y1 * y1) / det
    k00, k01 = (p00 * s11 - p01 * s01) / det, (p01 * s00 - p00 * s01) / det
    k10, k11 = (p01 * s11 - p11 * s01) / det, (p11 * s00 - p01 * s01) / det
    new = (p + k00 * y0 + k01 * y1, v + k10 * y0 + k11 * y1,
           p00 - (k00 * p00 + k01 * p01), p01 - (k00 * p01 + k01 * p11),
           p11 - (k10 * p01 + k11 * p11))
    return new, nis


def check_beacon_track(state: CheckState, b: Beacon, interval_s: float, cfg: CheckConfig
                       ) -> CheckState:
    """Take in one new beacon of the predecessor (once: a repeated sequence number changes
    nothing) and judge it against the track."""
    last = state.last
    if last is None or b.seq == last.seq:
        if last is None:
            return _new(CheckState, (b, b.accel_mps2, b, 0.0, 0.0, 0.0, 0.0, NO_Z, 0, 0, 0.0,
                                     _kalman_start(b, cfg), 0.0))
        return state
    dt = b.sent_s - last.sent_s
    count = state.count + 1
    # the window's beacons against the most it may hold (1 at the bound)
    z_count = count * interval_s / (cfg.max_rate_factor * cfg.window_s)
    step = max(dt, 0.0)
    # the margins: the configured ones, or what the sender states of its own error (its
    # 95 % confidences, as CaTCh's checks take them; 0 where it states none)
    pos_tol, speed_tol = cfg.position_tolerance_m, cfg.speed_tolerance_mps
    stated_pos, stated_speed = b.position_conf_m, b.speed_conf_mps
    if stated_pos or stated_speed or last.position_conf_m or last.speed_conf_mps:
        pos_tol = max(pos_tol, stated_pos + last.position_conf_m)
        speed_tol = max(speed_tol, stated_speed + last.speed_conf_mps)
    jump = abs(b.position_m - last.position_m) - cfg.max_speed_mps * step
    z_pos = max(0.0, jump) / pos_tol
    dv = b.speed_mps - last.speed_mps
    excess = dv - cfg.max_accel_mps2 * step if dv > 0 else -dv - cfg.max_decel_mps2 * step
    z_speed = max(0.0, excess) / speed_tol
    accel = lagged(state.accel_lag_mps2, b.accel_mps2, step, cfg.engine_lag_s)
    anchor = state.anchor if state.anchor is not None else last
    travelled = state.travelled_m + 0.5 * (b.speed_mps + last.speed_mps) * step
    gained = state.gained_mps + accel * step
    window_pos_tol, window_speed_tol = cfg.position_tolerance_m, cfg.speed_tolerance_mps
    if stated_pos or stated_speed or anchor.position_conf_m or anchor.speed_conf_mps:
        window_pos_tol = max(window_pos_tol, stated_pos + anchor.position_conf_m)
        window_speed_tol = max(window_speed_tol, stated_speed + anchor.speed_conf_mps)
    z_ps = abs(b.position_m - anchor.position_m - travelled) / window_pos_tol
    z_as = abs(b.speed_mps - anchor.speed_mps - gained) / window_speed_tol
    # the filter is driven by the lagged commands over the interval (their mean at its ends)
    track, nis = kalman_step(state.kalman, b, step, 0.5 * (state.accel_lag_mps2 + accel), cfg)
    z_kalman = math.sqrt(max(nis, 0.0) / cfg.kalman_gate)
    held_ps, held_as, windows = (state.held_position_speed_z, state.held_accel_speed_z,
                                 state.windows)
    z_freq = max(z_count, state.held_frequency_z)
    if windows:
        z = (z_pos, z_speed, max(z_ps, held_ps), max(z_as, held_as), z_freq)
    else:  # the first window: the lag estimate starts from one beacon's command
        z = (z_pos, z_speed, 0.0, 0.0, z_freq)
    if b.sent_s - anchor.sent_s >= cfg.window_s:  # a full window: hold it, start the next
        if not windows:
            z_ps = z_as = 0.0
        return _new(CheckState, (b, accel, b, 0.0, 0.0, z_ps, z_as, z, windows + 1, 0,
                                 z_count, track, z_kalman))
    return _new(CheckState, (b, accel, anchor, travelled, gained, held_ps, held_as, z,
                             windows, count, state.held_frequency_z, track, z_kalman))


def radar_speed_z(mean_mps: float, n: int, window_samples: int, cfg: CheckConfig) -> float:
    """The speed-against-radar check from the detector's window: the mean of its ``n``
    residuals (``window_samples`` when full)."""
    if 2 * n < window_samples or n == 0:
        return 0.0
    return abs(mean_mps) / cfg.radar_speed_tolerance_mps


# A longer gap between radar samples starts the acceleration-against-radar check afresh (or
# the cycle's radar time-out, where longer: a radar that tracks at 72 ms and drops a sample
# now and then must not restart the check at each drop, or it never settles)
RADAR_ACCEL_GAP_S = 0.1
# (the filters' settling is judged in time, against their time constants, so that a radar
# slower than the cycle settles as soon as one at the cycle's rate)
_SETTLE_SLACK_S = 1e-9


class RadarAccel(NamedTuple):
    """The acceleration-against-radar check's state, one step per radar sample."""

    rel_speed_mps: float  # the last sample's
    t_s: float
    claimed_mps2: float  # the claimed commands through the engine lag
    low1_mps2: float  # the residual through the first low-pass, and the second
    low2_mps2: float
    start_s: float  # its first sample's: the check judges once the filters have settled


def radar_accel_step(state: RadarAccel | None, radar: RadarSample, ego_accel_mps2: float,
                     command_mps2: float, cfg: CheckConfig,
                     max_gap_s: float = RADAR_ACCEL_GAP_S) -> RadarAccel:
    """Take in a new radar sample (a repeated one changes nothing): the residual of the
    claimed acceleration (``command_mps2``, the predecessor's newest beacon) against ego
    acceleration + d(relative speed)/dt, filtered. A gap in the radar longer than
    ``max_gap_s`` starts it afresh."""
    t = radar.t_s
    if state is not None and t == state.t_s:
        return state
    if state is None or not 0.0 < t - state.t_s <= max_gap_s:
        return RadarAccel(radar.rel_speed_mps, t, command_mps2, 0.0, 0.0, t)
    dt = t - state.t_s
    claimed = lagged(state.claimed_mps2, command_mps2, dt, cfg.engine_lag_s)
    x = (radar.rel_speed_mps - state.rel_speed_mps) / dt + ego_accel_mps2 - claimed
    tau1, tau2 = cfg.radar_accel_tau1_s, cfg.radar_accel_tau2_s
    low1 = state.low1_mps2 + dt / (tau1 + dt) * (x - state.low1_mps2)
    low2 = state.low2_mps2 + dt / (tau2 + dt) * (low1 - state.low2_mps2)
    return _new(RadarAccel, (radar.rel_speed_mps, t, claimed, low1, low2, state.start_s))


def radar_accel_residual(state: RadarAccel | None, cfg: CheckConfig) -> float | None:
    """The filtered acceleration residual, or None until the filters have had three of
    their time constants."""
    settle_s = 3.0 * (cfg.radar_accel_tau1_s + cfg.radar_accel_tau2_s)
    if state is None or state.t_s - state.start_s < settle_s - _SETTLE_SLACK_S:
        return None
    return state.low2_mps2


def radar_accel_z(residual_mps2: float | None, cfg: CheckConfig) -> float:
    """The acceleration-against-radar check's statistic (0 while the residual is unknown)."""
    return 0.0 if residual_mps2 is None else abs(residual_mps2) / cfg.radar_accel_tolerance_mps2


def radar_gap_z(gap_residual_m: float, cfg: CheckConfig, position_conf_m: float = 0.0
                ) -> float:
    """The gap-against-radar check from the cycle's gap residual (claimed minus radar);
    its margin at least the sender's stated position confidence."""
    tolerance = cfg.radar_gap_tolerance_m
    return abs(gap_residual_m) / (position_conf_m if position_conf_m > tolerance
                                  else tolerance)


def failed_checks(features: Features) -> int:
    """Bit i set when check i (CHECK_NAMES) fails: the mode frame's ``checks`` signal."""
    zs = features[_FIRST_CHECK:]
    if max(zs) <= 1.0:  # the honest cycle's answer, in one call (every cycle, every core)
        return 0
    bits = 0
    for i, z in enumerate(zs):
        if z > 1.0:
            bits |= 1 << i
    return bits


def legacy_report(z: tuple[float, ...]) -> bool:
    """F2MD's legacy rule: any check fails."""
    return max(z) > 1.0


def confidence_score(z: tuple[float, ...]) -> float:
    """How sure the checks are, in [0, 1]: each check's confidence grows from 0 at half its
    tolerance through 0.5 at it to 1 at 1.5 times it, and they combine as independent
    evidence (two checks each near their tolerance report together)."""
    clear = 1.0
    for value in z:
        if value > 0.5:
            clear *= 1.0 - min(1.0, value - 0.5)
    return 1.0 - clear if math.isfinite(clear) else 1.0


_new = tuple.__new__  # the NamedTuple without its Python-level __new__ (every beacon)
_FIRST_CHECK = FEATURE_NAMES.index(CHECK_FEATURES[0])
_FIRED, _QUIET = DetectorOutput(1.0, True), DetectorOutput(0.0, False)


CHECK_DETECTORS = ("legacy", "catch", "legacy_road", "catch_road")
# The checks re-thresholded for the road (production sensors, Plexe's radios): the same
# statistics, each judged against its own gate (z > gate fails) instead of 1; the gates are
# chosen on benign road runs (sim_harness.detectors.road) and kept with the checks'
# characterisation, models/checks.json, which the runtime reads them from.
ROAD_CHECKS = {"legacy_road": "legacy", "catch_road": "catch"}
# The chance node's rates (tpr, fpr) for the checks. The game's payoffs describe the paper's
# attack (a falsified speed that opens a spacing error), so its chance node takes the rates
# measured on that attack (docs/design.md, "Rates by attack"): `platoon-sim detector
# characterise --model legacy` (S1, 20 seeds, undefended, as every card's rates by attack)
# gives recall 0.80 on the boiling frog, per cycle an attacker's beacon reached the target,
# and no report in the runs without an attack (nor in S3's heavy traffic on the plexe and
# lossy radios); catch gives the same. models/checks.json has the rates on every attack
# (and the road rules' own rates, by world).
CHECK_RATES: dict[str, tuple[float, float]] = {"legacy": (0.80, 0.0), "catch": (0.80, 0.0)}


class ChecksScorer:
    """The checks as the cycle's detector (the seam of :mod:`onboard.core.detector`):
    ``legacy`` reports when any check fails, its score 0 or 1; ``catch`` scores the
    confidence-weighted evidence and reports from ``threshold``. ``gates``: one per check
    (CHECK_FEATURES), each check's z judged in units of its gate (the road rules'); none,
    every gate 1."""

    def __init__(self, rule: str = "legacy", threshold: float = 0.5,
                 gates: tuple[float, ...] | None = None) -> None:
        if rule not in CHECK_DETECTORS:
            raise ValueError(f"unknown check rule {rule!r}; known: {', '.join(CHECK_DETECTORS)}")
        if not 0.0 < threshold <= 1.0:
            raise ValueError(f"threshold must be in (0, 1], got {threshold}")
        if rule in ROAD_CHECKS and gates is None:
            raise ValueError(f"{rule} judges each check against its road gate: give gates")
        if gates is not None and (len(gates) != len(CHECK_FEATURES) or not all(
                math.isfinite(g) and g >= 1.0 for g in gates)):
            raise ValueError(f"gates must be {len(CHECK_FEATURES)} finite numbers of at least "
                             f"1 (one per check: {', '.join(CHECK_FEATURES)}), got {gates}")
        self.rule, self.threshold = rule, threshold
        self.gates = gates
        self._legacy = ROAD_CHECKS.get(rule, rule) == "legacy"
        self._scale = None if gates is None or all(g == 1.0 for g in gates) else gates

    def score(self, features: Features, cycle: int) -> DetectorOutput:
        z = features[_FIRST_CHECK:]
        if self._scale is not None:
            z = tuple(v / g for v, g in zip(z, self._scale, strict=True))
        if self._legacy:
            return _FIRED if legacy_report(z) else _QUIET
        value = confidence_score(z)
        return DetectorOutput(value, value >= self.threshold)
