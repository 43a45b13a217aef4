"""Frozen configuration of the cycle core, validated once when built."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from onboard.core.features import WindowConfig
from onboard.core.payoffs import UtilityConfig


class ConfigError(ValueError):
    """A configuration value that cannot work; the message names the field."""


class DefenderKind(StrEnum):
    NONE = "none"  # no mitigation: CACC unless a fail-safe forces otherwise
    RULE = "rule"  # ACC while the detector reports (plus a hold time)
    GAME = "game"  # the security game's equilibrium decides


class DecisionRule(StrEnum):
    SAMPLE = "sample"  # draw acc with P(acc | observed report) each cycle (the paper)
    THRESHOLD = "threshold"  # acc when P(acc | observed report) >= threshold


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)


@dataclass(frozen=True, slots=True)
class DetectorRates:
    """The detector's characterised rates, the game's chance node."""

    tpr: float = 0.34  # P(report | attack): the paper's per-sample attack recall
    fpr: float = 0.0  # P(report | no attack): the paper's DNN has no false alarms

    def __post_init__(self) -> None:
        for name in ("tpr", "fpr"):
            value = getattr(self, name)
            _require(0.0 <= value <= 1.0, f"detector {name} must be in [0, 1], got {value!r}")


@dataclass(frozen=True, slots=True)
class PolicyConfig:
    defender: DefenderKind = DefenderKind.GAME
    rule: DecisionRule = DecisionRule.SAMPLE
    threshold: float = 0.5  # for DecisionRule.THRESHOLD, on P(acc | report)
    acc_dwell_s: float = 0.0  # minimum time in ACC once entered (0: none)
    rule_hold_s: float = 1.0  # the rule baseline stays in ACC this long after a report
    seed: int = 0  # for the per-cycle draw of DecisionRule.SAMPLE

    def __post_init__(self) -> None:
        _require(isinstance(self.defender, DefenderKind), f"unknown defender {self.defender!r}")
        _require(isinstance(self.rule, DecisionRule), f"unknown decision rule {self.rule!r}")
        _require(0.0 <= self.threshold <= 1.0, f"threshold must be in [0, 1], got {self.threshold}")
        _require(self.acc_dwell_s >= 0.0, f"acc_dwell_s must be >= 0, got {self.acc_dwell_s}")
        _require(self.rule_hold_s >= 0.0, f"rule_hold_s must be >= 0, got {self.rule_hold_s}")


@dataclass(frozen=True, slots=True)
class ValidityConfig:
    """Plausibility limits and time-outs of the inputs (validity travels with the data)."""

    beacon_timeout_s: float = 0.1  # no fresh beacon from pred or leader -> fail-safe ACC
    radar_timeout_s: float = 0.05  # no fresh radar sample -> fault state
    fault_recovery_s: float = 0.2  # radar must stay valid this long to leave the fault state
    max_speed_mps: float = 70.0
    max_abs_accel_mps2: float = 15.0
    max_gap_m: float = 250.0
    max_abs_rel_speed_mps: float = 70.0
    max_abs_position_m: float = 1.0e7  # a route coordinate beyond 10,000 km is not a car's

    def __post_init__(self) -> None:
        for name in ("beacon_timeout_s", "radar_timeout_s", "fault_recovery_s", "max_speed_mps",
                     "max_abs_accel_mps2", "max_gap_m", "max_abs_rel_speed_mps",
                     "max_abs_position_m"):
            value = getattr(self, name)
            _require(math.isfinite(value) and value > 0, f"{name} must be > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class SpacingConfig:
    desired_gap_m: float = 2.0  # the CACC gap the spacing error is measured against
    # Exponential filter on the radar spacing error. One second: with radar noise sd 0.3 m
    # the filtered error has sd ~0.02 m, so eps_max = 0.1 m is ~5 sd away; the cost is ~1 s
    # of lag before a real closing of the gap counts (DESIGN.md).
    filter_tau_s: float = 1.0

    def __post_init__(self) -> None:
        _require(self.desired_gap_m > 0, f"desired_gap_m must be > 0, got {self.desired_gap_m}")
        _require(self.filter_tau_s >= 0, f"filter_tau_s must be >= 0, got {self.filter_tau_s}")


@dataclass(frozen=True, slots=True)
class CycleConfig:
    vehicle_id: int = 3
    predecessor_id: int = 2
    leader_id: int = 1
    period_s: float = 0.01
    utilities: UtilityConfig = field(default_factory=UtilityConfig)
    rates: DetectorRates = field(default_factory=DetectorRates)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    validity: ValidityConfig = field(default_factory=ValidityConfig)
    spacing: SpacingConfig = field(default_factory=SpacingConfig)
    window: WindowConfig = field(default_factory=WindowConfig)

    def __post_init__(self) -> None:
        _require(self.period_s > 0, f"period_s must be > 0, got {self.period_s}")
        _require(self.vehicle_id not in (self.predecessor_id, self.leader_id),
                 "vehicle_id must differ from predecessor_id and leader_id")
