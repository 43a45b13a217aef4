"""The output guard: the last stage of the cycle. Nothing non-finite or out of range leaves
the core; if anything had to be replaced, the command says FAULT and why (OUTPUT_GUARD).

It is part of the core so that every user of the cycle (the daemon, the virtual-time
simulator, replay) drives what the bus would carry.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from onboard.core.messages import Mode, Reason


class ModeCommand(NamedTuple):
    """What the vehicle is told, each value safe for GUARD_MODE's signals."""

    mode: Mode
    reason: Reason
    p_acc: float  # in [0, 1]
    score: float  # in [0, 1]
    p_attack: float  # in [0, 1]; 0 when no game was solved
    checks: int = 0  # bit i: plausibility check i (onboard.core.checks.CHECK_NAMES) failed


def clamp_unit(value: float) -> tuple[float, bool]:
    """A probability-like output made safe: (value in [0, 1], whether it was finite)."""
    if not math.isfinite(value):
        return 1.0, False
    return min(1.0, max(0.0, value)), True


_new = tuple.__new__  # skips the NamedTuple's Python-level __new__: this runs every cycle


def guard(mode: Mode, reason: Reason, p_acc: float, score: float, p_attack: float,
          checks: int = 0) -> ModeCommand:
    if 0.0 <= p_acc <= 1.0 and 0.0 <= score <= 1.0 and 0.0 <= p_attack <= 1.0:
        return _new(ModeCommand, (mode, reason, p_acc, score, p_attack, checks))  # no NaN
    p_acc, ok_p = clamp_unit(p_acc)
    score, ok_s = clamp_unit(score)
    p_attack, ok_a = clamp_unit(p_attack)
    if not (ok_p and ok_s and ok_a):
        mode, reason = Mode.FAULT, reason | Reason.OUTPUT_GUARD
    return ModeCommand(mode, reason, p_acc, score, p_attack, checks)
