"""Plausibility checks of single inputs: each returns None when valid, else the reason."""

from __future__ import annotations

import math

from onboard.core.config import ValidityConfig
from onboard.core.messages import Beacon, EgoSample, RadarSample, Reject

# The wire's sequence numbers are u32 and wrap: they compare as serial numbers (RFC 1982),
# newer when less than half the space ahead.
SEQ_SPACE = 2**32
_SEQ_HALF = 2**31


def check_beacon(beacon: Beacon, now_s: float, last: Beacon | None, cfg: ValidityConfig
                 ) -> Reject | None:
    """``last``: the link's newest accepted beacon. Its sequence number is the high-water
    mark only while it is fresh: once the link has been stale for the beacon time-out, any
    number is new again, so a sender that restarts its counter recovers and no one number
    (however far ahead) holds a link for longer than the time-out. Within that, a number
    must be newer, and at most ``max_seq_jump`` ahead."""
    isfinite = math.isfinite
    confidences = (beacon.position_conf_m, beacon.speed_conf_mps, beacon.accel_conf_mps2,
                   beacon.heading_conf_deg)
    if not (isfinite(beacon.sent_s) and isfinite(beacon.position_m)
            and isfinite(beacon.speed_mps) and isfinite(beacon.accel_mps2)
            and isfinite(sum(confidences))):
        return Reject.BEACON_NOT_FINITE
    if not (0.0 <= beacon.speed_mps <= cfg.max_speed_mps
            and abs(beacon.accel_mps2) <= cfg.max_abs_accel_mps2
            and abs(beacon.position_m) <= cfg.max_abs_position_m
            and min(confidences) >= 0.0):
        return Reject.BEACON_OUT_OF_RANGE
    if last is not None and now_s - last.sent_s <= cfg.beacon_timeout_s:
        ahead = (beacon.seq - last.seq) % SEQ_SPACE
        if ahead == 0 or ahead >= _SEQ_HALF:
            return Reject.BEACON_REPLAYED
        if ahead > cfg.max_seq_jump:
            return Reject.BEACON_SEQ_JUMP
    if beacon.sent_s > now_s + cfg.clock_skew_s:
        return Reject.BEACON_FROM_FUTURE
    if now_s - beacon.sent_s > cfg.beacon_timeout_s:
        return Reject.BEACON_STALE
    return None


def check_radar(radar: RadarSample, cfg: ValidityConfig) -> Reject | None:
    if not (math.isfinite(radar.gap_m) and math.isfinite(radar.rel_speed_mps)
            and math.isfinite(radar.t_s)):
        return Reject.RADAR_NOT_FINITE
    if not radar.sensor_ok:
        return Reject.RADAR_SENSOR_FAULT
    if not (0.0 <= radar.gap_m <= cfg.max_gap_m
            and abs(radar.rel_speed_mps) <= cfg.max_abs_rel_speed_mps):
        return Reject.RADAR_OUT_OF_RANGE
    return None


def check_ego(ego: EgoSample, cfg: ValidityConfig) -> Reject | None:
    position = 0.0 if ego.position_m is None else ego.position_m
    if not (math.isfinite(ego.speed_mps) and math.isfinite(ego.accel_mps2)
            and math.isfinite(ego.t_s) and math.isfinite(position)):
        return Reject.EGO_NOT_FINITE
    if not (0.0 <= ego.speed_mps <= cfg.max_speed_mps
            and abs(ego.accel_mps2) <= cfg.max_abs_accel_mps2
            and abs(position) <= cfg.max_abs_position_m):
        return Reject.EGO_OUT_OF_RANGE
    return None
