"""What the detector sees: the paper's beacon fields, and a radar cross-check with a short
window over it (the window lives in the cycle state, so the ONNX model stays stateless)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from onboard.core.messages import Beacon, EgoSample, RadarSample
from onboard.core.schema import spec, validate


class Features(NamedTuple):
    """One row per cycle with a fresh predecessor beacon. Model cards name these fields."""

    # the paper's inputs (section 2.3), as received
    pred_position_m: float
    pred_speed_mps: float
    pred_accel_mps2: float
    leader_position_m: float
    leader_speed_mps: float
    leader_accel_mps2: float
    # the beacon's claimed speed minus what the radar says it is (ego speed + relative
    # speed): radar noise around 0 when honest, the falsification when not
    speed_residual_mps: float
    residual_mean_mps: float  # mean of the residual over the window
    residual_cusum_up_mps: float  # one-sided CUSUM statistics of the residual
    residual_cusum_down_mps: float
    # the terms of the CACC law the paper's DNN is trained on (its supplementary materials):
    # the speed errors to predecessor and leader (theirs minus ego's) and the spacing error
    # the beacons claim (the predecessor's front carried to now, minus its length and the
    # ego's position, minus the desired gap); the gap terms are 0 without an ego position
    pred_speed_error_mps: float = 0.0
    leader_speed_error_mps: float = 0.0
    gap_error_m: float = 0.0
    gap_residual_m: float = 0.0  # the claimed gap minus the radar's
    gap_cusum_up_m: float = 0.0  # one-sided CUSUM statistics of the gap residual
    gap_cusum_down_m: float = 0.0
    # the claimed acceleration (through the engine lag) minus the radar's (ego acceleration
    # + d relative speed / dt), through two low-passes (onboard.core.checks), and its CUSUMs
    accel_residual_mps2: float = 0.0
    accel_cusum_up_mps2: float = 0.0
    accel_cusum_down_mps2: float = 0.0
    # the plausibility checks of the predecessor's track (onboard.core.checks): each its
    # deviation in units of its tolerance, > 1 failing
    check_position_z: float = 0.0
    check_speed_z: float = 0.0
    check_position_speed_z: float = 0.0
    check_accel_speed_z: float = 0.0
    check_frequency_z: float = 0.0
    check_speed_radar_z: float = 0.0
    check_gap_radar_z: float = 0.0
    check_kalman_z: float = 0.0
    check_accel_radar_z: float = 0.0


FEATURE_NAMES: tuple[str, ...] = Features._fields
PAPER_FEATURES = FEATURE_NAMES[:6]
RESIDUAL_FEATURES = ("speed_residual_mps", "residual_mean_mps", "residual_cusum_up_mps",
                     "residual_cusum_down_mps")
# the five terms of the CACC law (the paper's DNN inputs, per its supplementary materials)
CACC_FEATURES = ("pred_accel_mps2", "leader_accel_mps2", "pred_speed_error_mps",
                 "leader_speed_error_mps", "gap_error_m")
CHECK_FEATURES = FEATURE_NAMES[FEATURE_NAMES.index("check_position_z"):]


@dataclass(frozen=True, slots=True)
class WindowConfig:
    """The detector's window over the radar cross-check (model cards name the one their
    model was trained on)."""

    samples: int = spec(50, ge=1, le=100_000, doc="beacons in the window (0.5 s at 100 Hz)")
    cusum_drift_mps: float = spec(0.1, ge=0, doc="per beacon; below it the CUSUM forgets "
                                  "(radar sd 0.3 m/s)")
    cusum_cap_mps: float = spec(1000.0, gt=0, doc="keeps the statistic bounded through a "
                                "long attack")
    gap_cusum_drift_m: float = spec(0.3, ge=0, doc="of the gap residual's CUSUM, per beacon "
                                    "(radar sd 0.3 m); its cap is cusum_cap_mps's number")
    accel_cusum_drift_mps2: float = spec(0.5, ge=0, doc="of the filtered acceleration "
                                         "residual's CUSUM, per beacon (half the check's "
                                         "tolerance; honest residuals stay under 0.35 m/s^2)")

    def __post_init__(self) -> None:
        validate(self)


class WindowState(NamedTuple):
    residuals: tuple[float, ...]  # the newest ``samples`` residuals, oldest first
    cusum_up_mps: float
    cusum_down_mps: float
    last_seq: int | None  # the predecessor beacon the window last took in
    gap_up_m: float = 0.0  # the gap residual's CUSUM (0 while the gap is not known)
    gap_down_m: float = 0.0
    accel_up_mps2: float = 0.0  # the acceleration residual's
    accel_down_mps2: float = 0.0


EMPTY_WINDOW = WindowState((), 0.0, 0.0, None, 0.0, 0.0, 0.0, 0.0)


def speed_residual_mps(pred: Beacon, radar: RadarSample, ego: EgoSample, age_s: float = 0.0
                       ) -> float:
    """The beacon's speed, carried ``age_s`` forward by its acceleration (the beacon's age
    when the radar is read; 0 where it is newer), minus the radar's."""
    claimed = pred.speed_mps + pred.accel_mps2 * age_s if age_s > 0.0 else pred.speed_mps
    return claimed - (ego.speed_mps + radar.rel_speed_mps)


def update_window(window: WindowState, residual_mps: float, seq: int, cfg: WindowConfig,
                  gap_residual_m: float | None = None,
                  accel_residual_mps2: float | None = None) -> WindowState:
    """Take in one beacon's residuals (once per beacon: a repeated ``seq`` changes nothing);
    a residual not known (None: no ego position, filters not settled) leaves its CUSUMs
    where they were."""
    if seq == window.last_seq:
        return window
    kept = window.residuals if len(window.residuals) < cfg.samples else window.residuals[1:]
    cap = cfg.cusum_cap_mps
    up, down = _cusum(window.cusum_up_mps, window.cusum_down_mps, residual_mps,
                      cfg.cusum_drift_mps, cap)
    gap_up, gap_down = window.gap_up_m, window.gap_down_m
    if gap_residual_m is not None:
        gap_up, gap_down = _cusum(gap_up, gap_down, gap_residual_m, cfg.gap_cusum_drift_m, cap)
    acc_up, acc_down = window.accel_up_mps2, window.accel_down_mps2
    if accel_residual_mps2 is not None:
        acc_up, acc_down = _cusum(acc_up, acc_down, accel_residual_mps2,
                                  cfg.accel_cusum_drift_mps2, cap)
    return _new(WindowState, ((*kept, residual_mps), up, down, seq, gap_up, gap_down, acc_up,
                              acc_down))


def _cusum(up: float, down: float, x: float, drift: float, cap: float) -> tuple[float, float]:
    """One step of a two-sided CUSUM, each side kept in [0, cap]."""
    return (min(cap, max(0.0, up + x - drift)), min(cap, max(0.0, down - x - drift)))


def window_mean_mps(window: WindowState) -> float:
    """The mean residual over the window (0 while it is empty)."""
    residuals = window.residuals
    return sum(residuals) / len(residuals) if residuals else 0.0


def claimed_gap_m(pred: Beacon, ego: EgoSample, length_m: float, age_s: float) -> float | None:
    """The gap the predecessor's beacon claims: its front carried ``age_s`` forward by its
    speed and acceleration, minus its length and the ego's position (None without one)."""
    if ego.position_m is None:
        return None
    front = pred.position_m
    if age_s > 0.0:
        front += (pred.speed_mps + 0.5 * pred.accel_mps2 * age_s) * age_s
    return front - length_m - ego.position_m


def make_features(pred: Beacon, leader: Beacon, ego: EgoSample, residual_mps: float,
                  window: WindowState, mean_mps: float, gap_error_m: float,
                  gap_residual_m: float, accel_residual_mps2: float,
                  checks_z: tuple[float, ...]) -> Features:
    """``mean_mps``: :func:`window_mean_mps` of ``window`` (the cycle needs it twice)."""
    v = ego.speed_mps
    return _new(Features, (pred.position_m, pred.speed_mps, pred.accel_mps2, leader.position_m,
                           leader.speed_mps, leader.accel_mps2, residual_mps, mean_mps,
                           window.cusum_up_mps, window.cusum_down_mps, pred.speed_mps - v,
                           leader.speed_mps - v, gap_error_m, gap_residual_m, window.gap_up_m,
                           window.gap_down_m, accel_residual_mps2, window.accel_up_mps2,
                           window.accel_down_mps2, *checks_z))


_new = tuple.__new__  # the NamedTuple without its Python-level __new__ (every cycle)
