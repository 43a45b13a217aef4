"""Turning the detector's report and the game's equilibrium into a wish for ACC."""

from __future__ import annotations

from onboard.core.config import DecisionRule, DefenderKind, PolicyConfig
from onboard.core.game import Profile
from onboard.core.rng import STREAM_DECISION, uniform


def p_acc_for_report(profile: Profile, report: bool) -> float:
    """The defender's equilibrium probability of ACC at the information set she is in."""
    return float(profile.p_acc_given_r if report else profile.p_acc_given_nr)


def game_wants_acc(p_acc: float, cfg: PolicyConfig, cycle: int) -> bool:
    if cfg.rule is DecisionRule.THRESHOLD:
        return p_acc >= cfg.threshold
    if p_acc <= 0.0:
        return False
    if p_acc >= 1.0:
        return True
    return uniform(cfg.seed, cycle, STREAM_DECISION) < p_acc


def rule_wants_acc(report: bool, now_s: float, last_report_s: float | None,
                   cfg: PolicyConfig) -> bool:
    """The rule-based baseline: ACC on a report, held ``rule_hold_s`` after the last one."""
    if report:
        return True
    return last_report_s is not None and now_s - last_report_s < cfg.rule_hold_s


def wants_acc(cfg: PolicyConfig, report: bool, profile: Profile | None, now_s: float,
              last_report_s: float | None, cycle: int) -> tuple[bool, float]:
    """(wish for ACC, the probability of ACC it came from)."""
    if cfg.defender is DefenderKind.NONE:
        return False, 0.0
    if cfg.defender is DefenderKind.RULE:
        wish = rule_wants_acc(report, now_s, last_report_s, cfg)
        return wish, 1.0 if wish else 0.0
    if profile is None:
        raise ValueError("the game defender needs an equilibrium")
    p_acc = p_acc_for_report(profile, report)
    return game_wants_acc(p_acc, cfg, cycle), p_acc
