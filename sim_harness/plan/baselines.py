"""The defenders a run is compared with, one table for every command: which defender,
with which attacker-miss utility alpha_m, and whether the run is attacked at all.

``platoon-sim baselines`` prints it. ``game`` is the game defender at the paper's larger
alpha_m (30), the same baseline as ``game_am30`` under a shorter name: the live demo and
the studies use it, and a study may set the payoffs over it.
"""

from __future__ import annotations

from dataclasses import dataclass

from onboard.core.config import DefenderKind


class BaselineError(ValueError):
    """An unknown baseline."""


@dataclass(frozen=True, slots=True)
class Baseline:
    name: str
    defender: DefenderKind
    alpha_m: float  # the defender's loss when an attack it let through succeeds (eq. 2)
    attacked: bool  # False: the same world without the attack (the ideal reference)
    summary: str
    paper_s1: str  # what the paper reports for it in S1 (section 5)


BASELINES: dict[str, Baseline] = {b.name: b for b in (
    Baseline("ideal", DefenderKind.GAME, 30.0, False,
             "the game defender (alpha_m 30) with no attack at all", "never leaves CACC"),
    Baseline("none", DefenderKind.NONE, 30.0, True,
             "no defender: every follower stays in CACC", "collides 7.6 s after onset"),
    Baseline("rule", DefenderKind.RULE, 30.0, True,
             "ACC while the detector reports, CACC otherwise", "0.58 m"),
    Baseline("game_am10", DefenderKind.GAME, 10.0, True,
             "the game's equilibrium decision, alpha_m 10", "1.1 m"),
    Baseline("game_am30", DefenderKind.GAME, 30.0, True,
             "the game's equilibrium decision, alpha_m 30", "1.6 m"),
)}
ALIASES = {"game": "game_am30"}
# the names a command accepts, the table's then its aliases
NAMES = (*BASELINES, *ALIASES)
# the defenders of an attacked run (the matrix's and the detector tables' columns)
DEFENDED = tuple(name for name, b in BASELINES.items() if b.attacked)
# what a live run (demo, live) takes: game by its alias, then the attacked baselines
LIVE_DEFENDERS = (*ALIASES, *DEFENDED)


def baseline(name: str) -> Baseline:
    """The baseline of a name or an alias, or a BaselineError that lists the known ones."""
    found = BASELINES.get(ALIASES.get(name, name))
    if found is None:
        raise BaselineError(f"unknown baseline {name!r}; known: {', '.join(NAMES)} "
                            "(platoon-sim baselines)")
    return found
