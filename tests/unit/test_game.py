"""The solver on the paper's test vector and on the degenerate games docs/design.md lists."""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import pytest

from onboard.core.game import Game, GameError, equilibria, is_equilibrium, solve
from onboard.core.payoffs import (
    FIGURE1,
    PayoffConfig,
    beta_s,
    paper_game,
    solve_paper,
)


def _figure1() -> Game:
    f = FIGURE1
    return paper_game(f["alpha_d"], f["alpha_f"], f["alpha_m"], f["beta_t"], f["beta_s"],
                      f["tpr"], f["fpr"])


def test_figure1_exact() -> None:
    profile = solve(_figure1())
    assert profile.p_attack == Fraction(17, 23)
    assert profile.p_acc_given_nr == Fraction(19, 169)
    assert profile.p_acc_given_r == 1
    assert profile.u_defender == Fraction(1283, 92)
    assert profile.u_attacker == Fraction(-9817, 676)
    assert profile.belief_attack_given_nr == Fraction(7, 13)


def test_figure1_fast_path_matches_and_is_unique() -> None:
    f = FIGURE1
    fast = solve_paper(f["alpha_d"], f["alpha_f"], f["alpha_m"], f["beta_t"], f["beta_s"],
                       f["tpr"], f["fpr"])
    assert fast == solve(_figure1())
    assert len(equilibria(_figure1())) == 1


def test_figure1_in_floats_is_close() -> None:
    profile = solve_paper(5.0, 9.0, 12.0, 15.0, 10.0, 0.65, 0.15)
    assert profile.p_attack == pytest.approx(17 / 23, rel=1e-12)
    assert profile.p_acc_given_nr == pytest.approx(19 / 169, rel=1e-12)
    assert profile.u_defender == pytest.approx(1283 / 92, rel=1e-12)
    assert profile.u_attacker == pytest.approx(-9817 / 676, rel=1e-12)


# (description, ad, af, am, bt, bs, t, f)
DEGENERATE = [
    ("bt - bs = ad + am", 5, 9, 12, 15, 15 - 17, Fraction(65, 100), Fraction(15, 100)),
    ("bt - bs = -af", 5, 9, 12, 15, 24, Fraction(65, 100), Fraction(15, 100)),
    ("t = f", 5, 9, 12, 15, 10, Fraction(1, 2), Fraction(1, 2)),
    ("t = f = 0", 5, 9, 12, 15, 10, Fraction(0), Fraction(0)),
    ("t = f = 1", 5, 9, 12, 15, 10, Fraction(1), Fraction(1)),
    ("t = 1, f = 0", 5, 9, 12, 15, 10, Fraction(1), Fraction(0)),
    ("paper DNN: f = 0", 5, 9, 30, 15, -25, Fraction(34, 100), Fraction(0)),
    ("f = 0, spacing error", 5, 9, 30, 15, 0, Fraction(34, 100), Fraction(0)),
    ("f = 0, large bs", 5, 9, 30, 15, 26, Fraction(34, 100), Fraction(0)),
    ("all zero", 0, 0, 0, 0, 0, Fraction(1, 2), Fraction(1, 3)),
]


@pytest.mark.parametrize("case", DEGENERATE, ids=[c[0] for c in DEGENERATE])
def test_degenerate_games_are_exact_and_consistent(case: tuple) -> None:
    _, ad, af, am, bt, bs, t, f = case
    game = paper_game(ad, af, am, bt, bs, t, f)
    selected = solve(game)
    listed = equilibria(game)
    assert listed, "an equilibrium always exists"
    assert listed[0][:3] == selected[:3]
    for e in listed:
        assert is_equilibrium(game, e.p_attack, e.p_acc_given_r, e.p_acc_given_nr)
        for value in e[:5]:
            assert isinstance(value, int | Fraction)
    assert solve_paper(ad, af, am, bt, bs, t, f) == selected
    # the float path gives the same answer on these exact ties, and no NaN
    floats = solve_paper(*(float(v) for v in (ad, af, am, bt, bs, t, f)))
    assert all(math.isfinite(v) for v in floats[:5])
    assert floats[:3] == pytest.approx([float(v) for v in selected[:3]], abs=1e-9)


def test_unreached_information_set_has_no_belief() -> None:
    # f = 0 and the selected P(a) = 0: r is never reached, its belief is undefined
    game = paper_game(5, 9, 30, 15, 26, Fraction(34, 100), Fraction(0))
    profile = solve(game)
    assert profile.p_attack == 0
    assert profile.belief_attack_given_r is None
    assert profile.belief_attack_given_nr == 0


def test_continuum_selection_is_the_lexicographic_maximum() -> None:
    # t = f = 0: r never happens, the defender is free there; many equilibria
    game = paper_game(5, 9, 12, 15, 10, Fraction(0), Fraction(0))
    listed = equilibria(game)
    assert len(listed) >= 2
    keys = [(e.p_attack, e.p_acc_given_nr, e.p_acc_given_r) for e in listed]
    assert keys[0] == max(keys)


def test_bad_probabilities_are_refused_with_the_field_named() -> None:
    with pytest.raises(GameError, match="tpr"):
        paper_game(5, 9, 12, 15, 10, 1.5, 0.1)
    with pytest.raises(GameError, match="fpr"):
        paper_game(5, 9, 12, 15, 10, 0.5, float("nan"))
    with pytest.raises(GameError, match="not finite"):
        paper_game(5, 9, 12, 15, float("inf"), 0.5, 0.1)


def test_float_grid_never_fails_or_returns_nan() -> None:
    for bs, t, f in itertools.product(range(-30, 40), (0.0, 0.34, 0.5, 1.0), (0.0, 0.15, 1.0)):
        for am in (10.0, 12.0, 30.0):
            profile = solve_paper(5.0, 9.0, am, 15.0, float(bs), t, f)
            assert 0.0 <= profile.p_attack <= 1.0
            assert 0.0 <= profile.p_acc_given_r <= 1.0
            assert 0.0 <= profile.p_acc_given_nr <= 1.0
            assert math.isfinite(profile.u_defender) and math.isfinite(profile.u_attacker)


# ------------------------------------------------------------------------------ eq. 6


@pytest.mark.parametrize(("eps_m", "expected"), [
    (-1.0, -25.0), (0.0, -25.0), (0.1, -25.0), (0.1001, 0.0), (0.2, 6.0), (0.4, 12.0),
    (0.8, 18.0), (0.15, 3.0),
])
def test_beta_s_eq6(eps_m: float, expected: float) -> None:
    assert beta_s(eps_m, PayoffConfig()) == expected


def test_beta_s_refuses_nan() -> None:
    with pytest.raises(ValueError, match="NaN"):
        beta_s(float("nan"), PayoffConfig())


def test_kc_default_keeps_cacc_with_no_spacing_error() -> None:
    """kc > ad + am - bt: with no spacing error P(acc | nr) = 0 for every am below 35."""
    cfg = PayoffConfig()
    for am in (10.0, 12.0, 30.0, 34.0):
        profile = solve_paper(cfg.alpha_d, cfg.alpha_f, am, cfg.beta_t, beta_s(0.0, cfg),
                              0.34, 0.0)
        assert profile.p_acc_given_nr == 0


def test_kc_at_the_tie_lets_the_defender_mix() -> None:
    """am = 35 makes bt - bs = ad + am exactly: nr is a tie and the selection rule (most
    cautious defence) picks the largest P(acc | nr) the attacker's condition allows."""
    cfg = PayoffConfig()
    profile = solve_paper(cfg.alpha_d, cfg.alpha_f, 35.0, cfg.beta_t, beta_s(0.0, cfg), 0.34, 0.0)
    assert profile.p_attack == 1
    assert 0 < profile.p_acc_given_nr < 1


# ------------------------------------------------------------------------------ batch


def test_batch_equals_scalar_row_for_row() -> None:
    import numpy as np

    from sim_harness.game.batch import solve_paper_batch

    rng = np.random.default_rng(0)
    n = 3000
    bs = rng.integers(-30, 40, n).astype(float)
    tpr = rng.choice([0.0, 0.34, 0.5, 0.65, 1.0], n)
    fpr = rng.choice([0.0, 0.15, 0.5, 1.0], n)
    tpr[:200] = fpr[:200]  # t = f
    p, x_r, x_n = solve_paper_batch(5.0, 9.0, 30.0, 15.0, bs, tpr, fpr)
    for i in range(n):
        scalar = solve_paper(5.0, 9.0, 30.0, 15.0, bs[i], tpr[i], fpr[i])
        assert (p[i], x_r[i], x_n[i]) == tuple(float(v) for v in scalar[:3])


def test_float_ties_agree_with_exact_arithmetic() -> None:
    """Percentages as floats (0.07 is not 7/100) on integer games full of exact ties: the
    float answer is the exact answer of the game the floats describe, never an error."""
    import random

    rng = random.Random(11)
    for _ in range(3000):
        t = rng.choice([0, 0.07, 0.1, 0.2, 0.3, 0.34, 0.5, 0.65, 1.0])
        f = t if rng.random() < 0.3 else rng.choice([0, 0.1, 0.15, 0.3, 1.0])
        ad, af, am, bt = (float(rng.randint(0, 15)) for _ in range(4))
        bs = bt - ad - am if rng.random() < 0.3 else float(rng.randint(-30, 30))
        fast = solve_paper(ad, af, am, bt, bs, t, f)
        exact = solve(paper_game(*(Fraction(v) for v in (ad, af, am, bt, bs, t, f))))
        assert [float(v) for v in fast[:3]] == pytest.approx([float(v) for v in exact[:3]],
                                                             abs=1e-9)


def test_float_path_matches_exact_on_continuous_games() -> None:
    """Generic float games stay in floats and agree with the exact answer to rounding;
    the general tree solver agrees too."""
    import random

    from onboard.core.game import reduce_game, select_float

    rng = random.Random(12)
    stayed_in_floats = 0
    for _ in range(3000):
        ad, af, am = (rng.uniform(0, 40) for _ in range(3))
        bt, bs = rng.uniform(-40, 40), rng.uniform(-40, 40)
        t, f = rng.uniform(0.01, 0.99), rng.uniform(0.01, 0.99)
        params = (ad, af, am, bt, bs, t, f)
        exact = solve(paper_game(*(Fraction(v) for v in params)))
        expected = [float(v) for v in exact[:5]]
        assert list(solve_paper(*params)[:5]) == pytest.approx(expected, rel=1e-9, abs=1e-9)
        assert list(solve(paper_game(*params))[:5]) == pytest.approx(expected, rel=1e-9,
                                                                     abs=1e-9)
        stayed_in_floats += select_float(*reduce_game(paper_game(*params)), 1e-12) is not None
    assert stayed_in_floats > 2900  # the exact fallback is for ties, not the common case


def test_equilibria_stay_exact_on_tiny_fraction_payoffs() -> None:
    """Scaling every payoff by a positive constant changes no equilibrium. At 1e-400 a
    float midpoint between two candidate P(a) values rounds the payoffs' signs to zero and
    lists profiles that are not equilibria; in exact arithmetic nothing changes."""
    import random

    rng = random.Random(1)
    tiny = Fraction(1, 10**400)
    for _ in range(200):
        ints = [rng.randint(-20, 20) for _ in range(16)]

        def tables(scale: Fraction, ints: list[int] = ints) -> tuple:
            v = [Fraction(i) * scale for i in ints]
            return ((((v[0], v[1]), (v[2], v[3])), ((v[4], v[5]), (v[6], v[7]))),
                    (((v[8], v[9]), (v[10], v[11])), ((v[12], v[13]), (v[14], v[15]))))

        t, f = Fraction(rng.randint(0, 100), 100), Fraction(rng.randint(0, 100), 100)
        plain = Game(*tables(Fraction(1)), t, f)
        scaled = Game(*tables(tiny), t, f)
        found = equilibria(scaled)
        for e in found:
            assert is_equilibrium(scaled, e.p_attack, e.p_acc_given_r, e.p_acc_given_nr)
        assert [e[:3] for e in found] == [e[:3] for e in equilibria(plain)]
