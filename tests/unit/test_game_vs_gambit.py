"""The closed-form solver against Gambit on thousands of random games, in exact arithmetic.

For every game: Gambit's ``enummixed_solve(rational=True)`` on the same tree lists the
extreme equilibria; the selected one of ours is among them (mapped to behaviour strategies)
and equals the lexicographic max of Gambit's list; every equilibrium we list is one by
Gambit's own regret; and on generic games the two lists are the same set.
"""

from __future__ import annotations

import random
from fractions import Fraction

import pytest

gbt = pytest.importorskip("pygambit")

from onboard.core.game import Game, equilibria, is_equilibrium, solve  # noqa: E402
from onboard.core.payoffs import paper_game, solve_paper  # noqa: E402
from sim_harness.game.gambit_tree import (  # noqa: E402
    behaviour_from_mixed,
    behaviour_of,
    behaviour_profile,
    build_tree,
)

N_GAMES = 2000

# one seed in the quick run, all four in the full one (each is ~500 games against pygambit)
SEEDS = [0, *(pytest.param(seed, marks=pytest.mark.slow) for seed in range(1, 4))]


def _continuous(rng: random.Random) -> Game:
    def u() -> Fraction:
        return Fraction(rng.randint(-40_000, 40_000), 1000)

    def prob() -> Fraction:
        return Fraction(rng.randint(1, 9_999), 10_000)

    return paper_game(abs(u()), abs(u()), abs(u()), u(), u(), prob(), prob())


def _random_leaves(rng: random.Random) -> Game:
    def table() -> tuple:
        return tuple(tuple(tuple(Fraction(rng.randint(-10_000, 10_000), 100) for _ in range(2))
                           for _ in range(2)) for _ in range(2))

    return Game(table(), table(), Fraction(rng.randint(0, 100), 100),
                Fraction(rng.randint(0, 100), 100))


def _integer(rng: random.Random) -> Game:
    """Small integers and percentages: ties, t = f, t or f in {0, 1} are all common."""

    def percent() -> Fraction:
        roll = rng.random()
        if roll < 0.2:
            return Fraction(0)
        if roll < 0.3:
            return Fraction(1)
        return Fraction(rng.randint(0, 100), 100)

    tpr = percent()
    fpr = tpr if rng.random() < 0.1 else percent()
    ad, af, am = rng.randint(0, 15), rng.randint(0, 15), rng.randint(0, 35)
    bt = rng.randint(-5, 20)
    bs = bt - (ad + am) if rng.random() < 0.1 else (bt + af if rng.random() < 0.05
                                                     else rng.randint(-30, 30))
    return paper_game(ad, af, am, bt, bs, tpr, fpr)


def _gambit_points(game: Game) -> set[tuple[Fraction, Fraction, Fraction]]:
    tree = build_tree(game)
    result = gbt.nash.enummixed_solve(tree, rational=True)
    return {behaviour_from_mixed(eq) for eq in result.equilibria}


def _point(profile) -> tuple[Fraction, Fraction, Fraction]:
    return (Fraction(profile.p_attack), Fraction(profile.p_acc_given_r),
            Fraction(profile.p_acc_given_nr))


def _lexmax(points: set[tuple[Fraction, Fraction, Fraction]]) -> tuple:
    return max(points, key=lambda q: (q[0], q[2], q[1]))


def _check(game: Game, generic: bool) -> None:
    gambit = _gambit_points(game)
    assert gambit, "Gambit found no equilibrium"
    selected = _point(solve(game))
    assert selected in gambit, f"selected {selected} not among Gambit's {gambit} for {game}"
    assert selected == _lexmax(gambit)
    ours = {_point(e) for e in equilibria(game)}
    assert selected == _point(equilibria(game)[0])
    tree = build_tree(game)
    for point in ours:
        assert is_equilibrium(game, *point)
        assert behaviour_profile(tree, *point).max_regret() == 0, point
    for point in gambit:
        assert is_equilibrium(game, *point), point
    if generic:
        assert ours == gambit


@pytest.mark.parametrize("seed", SEEDS)
def test_continuous_utilities(seed: int) -> None:
    rng = random.Random(1000 + seed)
    for _ in range(N_GAMES // 4):
        game = _continuous(rng)
        _check(game, generic=True)
        args = _paper_args(game)
        assert _point(solve_paper(*args)) == _point(solve(game))


@pytest.mark.parametrize("seed", SEEDS)
def test_random_leaf_payoffs(seed: int) -> None:
    rng = random.Random(2000 + seed)
    for _ in range(N_GAMES // 4):
        game = _random_leaves(rng)
        generic = 0 < game.tpr < 1 and 0 < game.fpr < 1 and game.tpr != game.fpr
        _check(game, generic=generic)


@pytest.mark.parametrize("seed", SEEDS)
def test_integer_utilities_percent_probabilities(seed: int) -> None:
    rng = random.Random(3000 + seed)
    for _ in range(N_GAMES // 4):
        game = _integer(rng)
        _check(game, generic=False)
        assert _point(solve_paper(*_paper_args(game))) == _point(solve(game))


def _paper_args(game: Game) -> tuple:
    """Recover (ad, af, am, bt, bs, t, f) from the leaves of a paper game."""
    ud = game.u_defender
    bs = ud[1][0][1]  # na, r, cacc -> bs
    bt = ud[1][1][1]  # na, nr, cacc -> bt
    af = bt - ud[1][0][0]  # na, r, acc -> -af + bt
    ad = ud[0][0][0] - bt  # a, r, acc -> ad + bt
    am = bt - ud[0][1][1]  # a, nr, cacc -> -am + bt
    return ad, af, am, bt, bs, game.tpr, game.fpr


def test_lcp_with_na_first_is_the_selected_equilibrium_on_generic_games() -> None:
    """The paper's code: Gambit's tree LCP with "na" listed first."""
    rng = random.Random(7)
    for _ in range(300):
        game = _continuous(rng)
        tree = build_tree(game, na_first=True)
        lcp = gbt.nash.lcp_solve(tree, rational=True).equilibria[0]
        assert tuple(Fraction(str(v)) for v in behaviour_of(lcp)) == _point(solve(game))
