"""``platoon-sim game``: solve one game from given parameters."""

from __future__ import annotations

import argparse
import json
from fractions import Fraction

from onboard.core.game import GameError, Profile, equilibria, solve
from onboard.core.payoffs import paper_game
from onboard.runtime.cliutil import UsageError

KEYS = ("p_attack", "p_acc_given_r", "p_acc_given_nr", "u_defender", "u_attacker",
        "belief_attack_given_nr")


def _number(text: str) -> Fraction:
    """Read exactly (0.65 is 13/20); what a float cannot hold (1e400) is refused, since every
    result is printed as a float beside its fraction."""
    try:
        value = Fraction(text)
    except (ValueError, ZeroDivisionError) as err:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from err
    try:
        float(value)
    except OverflowError:
        raise argparse.ArgumentTypeError(f"must be a finite number a float can hold, got "
                                         f"{text}") from None
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("game", help="solve one security game (eq. 2-5) exactly",
                       description="Solve the security game for one set of utilities. "
                       "Numbers are read exactly (0.65 is 13/20).")
    for flag, default, text in (
            ("--alpha-d", Fraction(5), "reward for ACC under attack"),
            ("--alpha-f", Fraction(9), "cost of a false switch to ACC"),
            ("--alpha-m", Fraction(12), "cost of CACC under attack"),
            ("--beta-t", Fraction(15), "reward for following the report"),
            ("--beta-s", Fraction(10), "the eq. 6 term"),
            ("--tpr", Fraction(65, 100), "P(report | attack)"),
            ("--fpr", Fraction(15, 100), "P(report | no attack)")):
        p.add_argument(flag, type=_number, default=default,
                       help=f"{text} (default {default}, the paper's Figure 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=main)


def _as_dict(profile: Profile) -> dict[str, object]:
    out: dict[str, object] = {}
    exact: dict[str, str | None] = {}
    for key in KEYS:
        value = getattr(profile, key)
        out[key] = None if value is None else float(value)
        exact[key] = None if value is None else str(Fraction(value))
    out["exact"] = exact
    return out


def main(args: argparse.Namespace) -> int:
    try:
        game = paper_game(args.alpha_d, args.alpha_f, args.alpha_m, args.beta_t, args.beta_s,
                          args.tpr, args.fpr)
    except GameError as err:
        raise UsageError(f"game: {err}") from err
    selected = solve(game)
    every = equilibria(game)
    if args.json:
        result = _as_dict(selected)
        result["equilibria"] = [_as_dict(e) for e in every]
        print(json.dumps(result, indent=2))
        return 0
    print("selected equilibrium (lexicographic max of P(a), P(acc|nr), P(acc|r)):")
    for key in KEYS:
        value = getattr(selected, key)
        shown = ("undefined (unreached)" if value is None
                 else f"{float(value):.6f}  ({Fraction(value)})")
        print(f"  {key:24s} {shown}")
    print(f"{len(every)} extreme equilibri{'um' if len(every) == 1 else 'a'} in all")
    if len(every) > 1:
        for e in every:
            print("  P(a)=%.4f P(acc|r)=%.4f P(acc|nr)=%.4f UD=%.4f UA=%.4f" % tuple(
                float(v) for v in e[:5]))
    return 0
