"""Frozen configuration of the cycle core, validated once when built (:mod:`onboard.core.schema`:
each field's type, default, bounds and meaning are written once, here)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from onboard.core.checks import CheckConfig
from onboard.core.features import WindowConfig
from onboard.core.payoffs import PayoffConfig
from onboard.core.schema import ConfigError, require, spec, validate

__all__ = ["ConfigError", "CycleConfig", "DecisionRule", "DefenderKind", "DetectorRates",
           "Fallback",
           "PolicyConfig", "SpacingConfig", "ValidityConfig"]


class DefenderKind(StrEnum):
    NONE = "none"  # no mitigation: CACC unless a fail-safe forces otherwise
    RULE = "rule"  # ACC while the detector reports (plus a hold time)
    GAME = "game"  # the security game's equilibrium decides


class Fallback(StrEnum):
    """What a follower drives when it leaves CACC (the guard's choice or beacon loss)."""

    ACC = "acc"  # sensor-only ACC (the paper's)
    DCACC = "dcacc"  # Ploeg's degraded CACC: the radar's estimate of the predecessor's
    # acceleration, a time gap between CACC's and ACC's


class DecisionRule(StrEnum):
    SAMPLE = "sample"  # draw acc with P(acc | observed report) each cycle (the paper)
    THRESHOLD = "threshold"  # acc when P(acc | observed report) >= threshold


class SpacingEstimator(StrEnum):
    EXPONENTIAL = "exponential"  # the paper's world: the raw error, filtered
    KALMAN = "kalman"


@dataclass(frozen=True, slots=True)
class DetectorRates:
    """The detector's characterised rates, the game's chance node."""

    tpr: float = spec(0.34, ge=0, le=1, doc="P(report | attack): the paper's attack recall")
    fpr: float = spec(0.0, ge=0, le=1, doc="P(report | no attack): the paper's DNN has none")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class PolicyConfig:
    defender: DefenderKind = spec(DefenderKind.GAME, doc="game, rule or none")
    rule: DecisionRule = spec(DecisionRule.SAMPLE, doc="how P(acc) becomes a mode: sample "
                              "(each cycle, the paper) or threshold")
    threshold: float = spec(0.5, ge=0, le=1, doc="the threshold rule's bound on P(acc)")
    acc_dwell_s: float = spec(0.0, ge=0, le=60, doc="minimum time in ACC once entered")
    return_hold_s: float = spec(0.0, ge=0, le=600, doc="out of CACC, back only once the "
                                "policy has been content this long (0: at once, the paper's)")
    link_hold_s: float = spec(0.0, ge=0, le=600, doc="out of CACC, back only once the "
                              "beacons have been fresh this long (0: at once, the paper's)")
    rule_hold_s: float = spec(1.0, ge=0, le=60, doc="the rule baseline stays in ACC this "
                              "long after a report")
    fallback: Fallback = spec(Fallback.ACC, doc="what leaving CACC means: acc, or dcacc "
                              "(degraded CACC on the radar; the mode frame says DCACC)")
    seed: int = spec(0, ge=0, lt=2**64, doc="of the sample rule's per-cycle draw")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class ValidityConfig:
    """Plausibility limits and time-outs of the inputs (validity travels with the data)."""

    beacon_interval_s: float = spec(0.01, gt=0, le=10, doc="how often the predecessor and "
                                    "the leader beacon (the paper's 0.01 s; 0.1 s on an "
                                    "802.11p radio as Plexe's)")
    beacon_timeout_intervals: float = spec(3.0, ge=1, le=1000, doc="no fresh beacon from "
                                           "predecessor or leader for this many intervals "
                                           "-> fail-safe ACC")
    radar_timeout_s: float = spec(0.05, gt=0, le=10, doc="no fresh radar sample -> FAULT")
    ego_timeout_s: float = spec(0.05, gt=0, le=10, doc="no fresh ego sample -> FAULT")
    fault_recovery_s: float = spec(0.2, gt=0, le=10, doc="inputs valid this long to leave "
                                   "FAULT")
    clock_skew_s: float = spec(0.05, ge=0, le=10, doc="a beacon generated this far ahead of "
                               "the receiver's clock is still believed (the senders' and "
                               "the receiver's clocks, GNSS time, may differ by this much)")
    max_seq_jump: int = spec(1000, ge=1, le=2**31 - 1, doc="a sequence number more than "
                             "this ahead of the link's last is refused (a sender counts one "
                             "a beacon; at least the beacon time-out's intervals)")
    max_speed_mps: float = spec(70.0, gt=0)
    max_abs_accel_mps2: float = spec(15.0, gt=0)
    max_gap_m: float = spec(250.0, gt=0)
    max_abs_rel_speed_mps: float = spec(70.0, gt=0)
    max_abs_position_m: float = spec(1.0e7, gt=0, doc="a route coordinate beyond 10,000 km "
                                     "is not a car's")

    def __post_init__(self) -> None:
        validate(self)
        require(self.max_seq_jump >= self.beacon_timeout_intervals,
                f"validity.max_seq_jump {self.max_seq_jump} is fewer than the "
                f"{self.beacon_timeout_intervals:g} beacons a link may miss before it times "
                "out: a sender's number after a loss it survives would be refused")

    @property
    def beacon_timeout_s(self) -> float:
        """How old the newest beacon may be: the time-out counts beacon intervals, so the
        fail-safe means the same (so many beacons missed) at 100 Hz and at 10 Hz."""
        return self.beacon_timeout_intervals * self.beacon_interval_s


@dataclass(frozen=True, slots=True)
class SpacingConfig:
    """The spacing policy of the cooperative law the vehicle drives (the gap eq. 6's spacing
    error and the CACC-term features are measured against): ``desired_gap_m + time_gap_s *
    v``, constant for PATH CACC (time_gap_s 0), r + h v for Ploeg's CACC (2 m + 0.5 s)."""

    desired_gap_m: float = spec(2.0, gt=0, le=100, doc="the cooperative law's gap at "
                                "standstill (its whole gap with time_gap_s = 0, as PATH's)")
    time_gap_s: float = spec(0.0, ge=0, le=10, doc="the cooperative law's time gap h: the "
                             "desired gap grows by h x ego speed (0 for PATH CACC, 0.5 for "
                             "Ploeg's)")
    # One second: with radar noise sd 0.3 m the filtered error has sd ~0.02 m, so eps_max =
    # 0.1 m is ~5 sd away; the cost is ~1 s of lag (docs/design.md, "Spacing error").
    filter_tau_s: float = spec(1.0, ge=0, le=60, doc="time constant of the spacing-error "
                               "filter (0: the raw reading)")
    estimator: SpacingEstimator = spec(SpacingEstimator.EXPONENTIAL, doc="exponential (the "
                                       "raw error filtered, filter_tau_s) or kalman (gap and "
                                       "relative speed with the radar's stated noise)")
    # the kalman estimator's: the radar's stated noise (the world sets them from its
    # sensors), the predecessor's unknown acceleration, and how significant an error must be
    radar_gap_sd_m: float = spec(0.3, gt=0, le=50, doc="the radar's stated gap noise (1 sd)")
    radar_rel_sd_mps: float = spec(0.3, gt=0, le=50, doc="the radar's stated relative-speed "
                                   "noise (1 sd)")
    accel_sd_mps2: float = spec(1.0, gt=0, le=20, doc="the predecessor's acceleration, as "
                                "the filter's process noise (1 sd)")
    significance_z: float = spec(1.645, ge=0, le=10, doc="eq. 6 takes the estimate less this "
                                 "many of its sd (1.645: one-sided 95 %)")
    # eq. 6 was set for the paper's 2 m gap (eps_max 0.1 m: 5 % of it); under a time gap
    # the same error is a smaller part of a larger gap
    reference_gap_m: float = spec(0.0, ge=0, le=100, doc="eq. 6 judges the spacing error as "
                                  "a part of the desired gap, scaled to a gap of this size "
                                  "(0: in metres as measured, the paper's)")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True, slots=True)
class CycleConfig:
    vehicle_id: int = spec(3, ge=1, le=0xFFFF, doc="this follower")
    predecessor_id: int = spec(2, ge=1, le=0xFFFF, doc="the vehicle ahead (the leader, for "
                               "the first follower)")
    leader_id: int = spec(1, ge=1, le=0xFFFF)
    period_s: float = spec(0.01, gt=0, le=1, doc="the cycle")
    payoffs: PayoffConfig = spec(factory=PayoffConfig, toml="game")
    # the daemon takes these from the detector's model card (onboard.runtime.model_card)
    rates: DetectorRates = spec(factory=DetectorRates, in_toml=False)
    policy: PolicyConfig = spec(factory=PolicyConfig)
    validity: ValidityConfig = spec(factory=ValidityConfig)
    spacing: SpacingConfig = spec(factory=SpacingConfig)
    window: WindowConfig = spec(factory=WindowConfig)
    checks: CheckConfig = spec(factory=CheckConfig)

    def __post_init__(self) -> None:
        validate(self)
        require(self.vehicle_id not in (self.predecessor_id, self.leader_id),
                f"vehicle_id {self.vehicle_id} must differ from predecessor_id "
                f"{self.predecessor_id} and leader_id {self.leader_id}")
        v = self.validity
        require(v.beacon_timeout_s >= self.period_s,
                f"[validity] beacon_timeout_intervals x beacon_interval_s = "
                f"{v.beacon_timeout_intervals:g} x {v.beacon_interval_s:g} s is shorter than "
                f"the period ({self.period_s:g} s): every beacon would be stale")
        for name in ("radar_timeout_s", "ego_timeout_s"):
            value = getattr(v, name)
            require(value >= self.period_s,
                    f"[validity] {name} = {value:g} s is shorter than the period "
                    f"({self.period_s:g} s): every input would be stale")
