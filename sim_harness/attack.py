"""The attacker on one V2V link: boiling frog (eq. 1), greedy or intelligent."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from onboard.core.config import DetectorRates
from onboard.core.payoffs import PayoffConfig, beta_s, solve_paper_cached
from onboard.core.rng import STREAM_ATTACKER, uniform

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
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.kind, AttackKind):
            raise ValueError(f"unknown attack kind {self.kind!r}")
        for name in ("gamma", "vmax_mps", "onset_m", "spacing_tau_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)}")
        if not (0.0 < self.gamma <= 1.0):
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.vmax_mps <= 0.0:
            raise ValueError(f"vmax must be > 0, got {self.vmax_mps}")
        if self.onset_m < 0.0:
            raise ValueError(f"onset must be >= 0 m, got {self.onset_m}")


def boiling_frog_offset_mps(steps_attacked: int, gamma: float, vmax_mps: float) -> float:
    """Eq. 1 with ``min``: the offset grows by gamma * Vmax a step and is capped at Vmax."""
    return min(steps_attacked * gamma * vmax_mps, vmax_mps)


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
