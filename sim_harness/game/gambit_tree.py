"""The same game as a pygambit extensive-form tree: the reference the solver is checked
against. pygambit is a `dev` extra, never a runtime dependency, so import it lazily."""

from __future__ import annotations

from fractions import Fraction
from typing import Any

from onboard.core.game import ACC, ATTACK, CACC, NO_ATTACK, NO_REPORT, REPORT, Game

ATTACKER, DEFENDER = "Attacker", "Defender"


def _exact(value: Any) -> Any:
    if isinstance(value, Fraction):
        return value
    if isinstance(value, int):
        return Fraction(value)
    return value


def build_tree(game: Game, na_first: bool = True) -> Any:
    """Attacker -> detector (chance) -> defender with information sets r and nr.

    ``na_first`` lists "na" before "a" at the root, as the paper's code does; Gambit's
    tree LCP then returns the equilibrium with the largest P(a).
    """
    import pygambit as gbt

    g = gbt.Game.new_tree(players=[ATTACKER, DEFENDER], title="platoon security game")
    labels = ["na", "a"] if na_first else ["a", "na"]
    g.append_move(g.root, ATTACKER, labels)
    attack_node = {lab: g.root.children[lab] for lab in labels}
    infosets: dict[int, Any] = {}
    count = 0
    for s, lab in ((ATTACK, "a"), (NO_ATTACK, "na")):
        node = attack_node[lab]
        g.append_move(node, g.players.chance, ["r", "nr"])
        rate = game.tpr if s == ATTACK else game.fpr
        rate = _exact(rate)
        g.set_chance_probs(node.infoset, [rate, 1 - rate])
        for o in (REPORT, NO_REPORT):
            child = node.children["r" if o == REPORT else "nr"]
            if o not in infosets:
                g.append_move(child, DEFENDER, ["acc", "cacc"])
                infosets[o] = child.infoset
                infosets[o].label = "r" if o == REPORT else "nr"
            else:
                g.append_infoset(child, infosets[o])
            for d in (ACC, CACC):
                count += 1
                outcome = g.add_outcome(f"o{count}", [_exact(game.u_attacker[s][o][d]),
                                                      _exact(game.u_defender[s][o][d])])
                g.set_outcome(child.children["acc" if d == ACC else "cacc"], outcome)
    return g


def behaviour_of(profile: Any) -> tuple[Any, Any, Any]:
    """(P(a), P(acc|r), P(acc|nr)) of a Gambit mixed-strategy or behaviour profile."""
    behaviour = profile.as_behavior() if hasattr(profile, "as_behavior") else profile
    game = behaviour.game
    attacker = game.players[ATTACKER]
    defender = game.players[DEFENDER]
    root_set = next(iter(attacker.infosets))
    p_attack = behaviour[root_set.actions["a"]]
    sets = {s.label: s for s in defender.infosets}
    return (p_attack, behaviour[sets["r"].actions["acc"]], behaviour[sets["nr"].actions["acc"]])


def behaviour_from_mixed(profile: Any) -> tuple[Fraction, Fraction, Fraction]:
    """(P(a), P(acc|r), P(acc|nr)) of a mixed-strategy profile, read off the strategies.

    Done by hand rather than with ``as_behavior`` so that an information set the other
    players never let the defender reach still gets the probability her plan assigns it.
    """
    game = profile.game
    attacker = game.players[ATTACKER]
    defender = game.players[DEFENDER]
    p_attack = sum((Fraction(str(profile[s])) for s in attacker.strategies
                    if s.action(next(iter(attacker.infosets))).label == "a"), Fraction(0))
    sets = {s.label: s for s in defender.infosets}
    acc = {}
    for name in ("r", "nr"):
        acc[name] = sum((Fraction(str(profile[s])) for s in defender.strategies
                         if s.action(sets[name]).label == "acc"), Fraction(0))
    return p_attack, acc["r"], acc["nr"]


def behaviour_profile(tree: Any, p_attack: Any, p_acc_given_r: Any, p_acc_given_nr: Any
                      ) -> Any:
    """A rational Gambit behaviour profile with the given probabilities."""
    import pygambit as gbt

    profile = tree.mixed_behavior_profile(rational=True)
    attacker_set = next(iter(tree.players[ATTACKER].infosets))
    sets = {s.label: s for s in tree.players[DEFENDER].infosets}

    def q(x: Any) -> Any:
        f = Fraction(x)
        return gbt.Rational(f.numerator, f.denominator)

    profile[attacker_set.actions["a"]] = q(p_attack)
    profile[attacker_set.actions["na"]] = q(1 - Fraction(p_attack))
    for name, x in (("r", p_acc_given_r), ("nr", p_acc_given_nr)):
        profile[sets[name].actions["acc"]] = q(x)
        profile[sets[name].actions["cacc"]] = q(1 - Fraction(x))
    return profile
