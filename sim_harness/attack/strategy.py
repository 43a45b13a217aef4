"""The attacker on one V2V link: what it does to the beacons (an attack of the catalog,
:mod:`sim_harness.attack.catalog`; the paper's boiling frog, eq. 1, by default), where, from when,
and its strategy: greedy (every beacon from the onset) or intelligent (each beacon with the
game's P(a))."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum

from onboard.core.config import DetectorRates
from onboard.core.payoffs import PayoffConfig, beta_s, solve_paper_cached
from onboard.core.rng import STREAM_ATTACKER, uniform
from sim_harness.attack.catalog import ThreatError, ThreatSpec, boiling_frog_offset, threat_spec

KMH = 1.0 / 3.6  # m/s per km/h
# gamma is the paper's growth per falsified beacon at its 100 Hz beacons; on a radio that
# beacons every T s each falsified beacon grows by gamma * T / PAPER_BEACON_INTERVAL_S, so the
# ramp to Vmax takes the paper's 1 / gamma beacons' worth of time (10 s) at any rate
PAPER_BEACON_INTERVAL_S = 0.01


class AttackKind(StrEnum):
    NONE = "none"
    GREEDY = "greedy"  # attacks every step from onset
    INTELLIGENT = "intelligent"  # attacks with the game's P(a) each step


@dataclass(frozen=True, slots=True)
class AttackConfig:
    kind: AttackKind = AttackKind.GREEDY
    gamma: float = 0.001  # per 10 ms of falsified beacons (PAPER_BEACON_INTERVAL_S)
    vmax_mps: float = 10.0 * KMH
    onset_m: float = 500.0  # distance driven by the target before the attack starts
    sender_id: int = 2
    receiver_id: int = 3
    # what the intelligent attacker assumes of the defender's game
    payoffs: PayoffConfig = field(default_factory=lambda: PayoffConfig(alpha_m=30.0))
    rates: DetectorRates = field(default_factory=DetectorRates)
    spacing_tau_s: float = 1.0  # its own filter on the spacing error it observes
    # what it assumes to estimate that error from beacons: the sender's length and the
    # receiver's spacing policy (standstill gap, time gap; PATH's 2 m constant by default)
    vehicle_length_m: float = 4.0
    desired_gap_m: float = 2.0
    time_gap_s: float = 0.0
    seed: int = 0
    # what it does to the beacons: an attack of the catalog and its parameters (the boiling
    # frog's gamma and vmax are the fields above unless given here)
    threat: str = "BoilingFrog"
    params: tuple[tuple[str, float | str], ...] = ()
    all_links: bool = False  # every receiver of the sender's beacons, not only receiver_id
    onset_s: float | None = None  # seconds into the run; with onset_m, whichever comes first

    def __post_init__(self) -> None:
        if not isinstance(self.kind, AttackKind):
            raise ValueError(f"unknown attack kind {self.kind!r}")
        for name in ("gamma", "vmax_mps", "onset_m", "spacing_tau_s", "vehicle_length_m",
                     "desired_gap_m", "time_gap_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)}")
        if not (0.0 < self.gamma <= 1.0):
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.vmax_mps <= 0.0:
            raise ValueError(f"vmax must be > 0, got {self.vmax_mps}")
        if self.onset_m < 0.0:
            raise ValueError(f"onset must be >= 0 m, got {self.onset_m}")
        if self.onset_s is not None and not (math.isfinite(self.onset_s)
                                             and self.onset_s >= 0.0):
            raise ValueError(f"onset must be a time >= 0 s, got {self.onset_s}")
        spec = threat_spec(self.threat)  # refuses an unknown name, listing the catalog
        object.__setattr__(self, "threat", spec.name)
        self.resolved()  # refuses unknown or out-of-range parameters, naming them

    @property
    def spec(self) -> ThreatSpec:
        return threat_spec(self.threat)

    def resolved(self) -> dict[str, float | str]:
        """Every parameter of the attack as it runs (defaults filled in)."""
        given: dict[str, object] = {}
        if self.threat == "BoilingFrog":
            given.update(gamma=self.gamma, vmax=self.vmax_mps)
        given.update(dict(self.params))
        return self.spec.resolve(given)

    def with_params(self, params: Mapping[str, object]) -> AttackConfig:
        """This attack with more parameters set (later ones win)."""
        merged = dict(self.params)
        merged.update({k: v if isinstance(v, str) and not _is_number(v) else float(v)  # type: ignore[arg-type]
                       for k, v in params.items()})
        return _replace_checked(self, params=tuple(sorted(merged.items())))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _replace_checked(cfg: AttackConfig, **changes: object) -> AttackConfig:
    try:
        return replace(cfg, **changes)  # type: ignore[arg-type]
    except ThreatError:
        raise
    except ValueError as err:
        raise ThreatError(str(err)) from err


# eq. 1 on the speed field: the catalog's function (m/s when vmax is)
boiling_frog_offset_mps = boiling_frog_offset


def attack_probability(cfg: AttackConfig, eps_estimate_m: float) -> float:
    """P(a) of the equilibrium the intelligent attacker expects the defender to play."""
    if cfg.kind is AttackKind.GREEDY:
        return 1.0
    if cfg.kind is AttackKind.NONE:
        return 0.0
    u = cfg.payoffs
    profile = solve_paper_cached(u.alpha_d, u.alpha_f, u.alpha_m, u.beta_t,
                                 beta_s(eps_estimate_m, u), cfg.rates.tpr, cfg.rates.fpr)
    return float(profile.p_attack)


def attacks_this_step(cfg: AttackConfig, p_attack: float, step: int) -> bool:
    if p_attack >= 1.0:
        return True
    if p_attack <= 0.0:
        return False
    return uniform(cfg.seed, step, STREAM_ATTACKER) < p_attack
