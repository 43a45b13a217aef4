"""Exact solver for the fixed-size security game of the paper (section 3).

The tree: the attacker picks *a* (attack) or *na*; chance (the detector) reports *r* with
probability ``tpr`` after *a* and ``fpr`` after *na*; the defender sees only the report, so
she has two information sets, *r* and *nr*, and picks *acc* or *cacc* in each.

A profile is ``(p, x_r, x_n)``: P(a), P(acc | r), P(acc | nr). Because the defender has no
earlier move of her own, behaviour strategies and the agent form coincide, and every
equilibrium condition is linear in one player's variables:

* defender at information set o:  ``D_o(p) = (1 - p) * w_o_na + p * w_o_a``  (acc minus cacc,
  weighted by how likely o is reached; ``D_o`` is identically 0 at an unreached set);
* attacker:  ``A(x) = g0 + g_r * x_r + g_n * x_n``  (attack minus no attack).

``p`` can only sit at 0, 1 or a root of ``D_r`` / ``D_n``; at each such point the defender's
best replies form a box and the attacker's condition cuts it with a line. Everything below is
closed form on those few numbers; it works on ``float`` and, for exact answers, on
``fractions.Fraction`` (no division by zero: every divisor is tested first).

Selection rule (the equilibrium the controller uses), documented in docs/design.md: the
lexicographic maximum of ``(P(a), P(acc|nr), P(acc|r))`` over the whole equilibrium set. It
assumes the strongest attack the equilibrium allows and then the most cautious defence; it
agrees with Gambit's tree LCP when "na" is listed first (the paper's code) on generic games,
and it is well defined on continua of equilibria (the maximum of linear functions over a
polytope is one of its vertices).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from fractions import Fraction
from typing import NamedTuple

Number = float | Fraction

# Leaf index order everywhere: [attack][report][defence]
ATTACK, NO_ATTACK = 0, 1
REPORT, NO_REPORT = 0, 1
ACC, CACC = 0, 1

LeafTable = tuple[tuple[tuple[Number, Number], tuple[Number, Number]],
                  tuple[tuple[Number, Number], tuple[Number, Number]]]


class GameError(ValueError):
    """A game whose parameters cannot describe this tree (probability outside [0, 1], NaN)."""


@dataclass(frozen=True, slots=True)
class Game:
    """The tree with arbitrary leaf payoffs ``u[attack][report][defence]``."""

    u_defender: LeafTable
    u_attacker: LeafTable
    tpr: Number
    fpr: Number

    def __post_init__(self) -> None:
        for name in ("tpr", "fpr"):
            value = getattr(self, name)
            if not 0 <= value <= 1:  # also rejects NaN
                raise GameError(f"{name} must be a probability in [0, 1], got {value}")
        for table_name in ("u_defender", "u_attacker"):
            for s in (0, 1):
                for o in (0, 1):
                    for d in (0, 1):
                        value = getattr(self, table_name)[s][o][d]
                        if value != value or value in (float("inf"), float("-inf")):
                            raise GameError(f"{table_name}[{s}][{o}][{d}] is not finite: {value!r}")


class Profile(NamedTuple):
    """One behaviour profile with both players' expected utilities."""

    p_attack: Number
    p_acc_given_r: Number
    p_acc_given_nr: Number
    u_defender: Number
    u_attacker: Number
    belief_attack_given_nr: Number | None  # None where nr is never reached
    belief_attack_given_r: Number | None  # None where r is never reached


class _Reduced(NamedTuple):
    w_r_na: Number
    w_r_a: Number
    w_n_na: Number
    w_n_a: Number
    g0: Number
    g_r: Number
    g_n: Number


def _report_probabilities(game: Game) -> tuple[tuple[Number, Number], tuple[Number, Number]]:
    """``prob[attack][report]``."""
    one = 1
    return ((game.tpr, one - game.tpr), (game.fpr, one - game.fpr))


def reduce_game(game: Game) -> _Reduced:
    """The seven numbers the equilibrium conditions depend on."""
    prob = _report_probabilities(game)
    ud, ua = game.u_defender, game.u_attacker
    w = [[prob[s][o] * (ud[s][o][ACC] - ud[s][o][CACC]) for s in (ATTACK, NO_ATTACK)]
         for o in (REPORT, NO_REPORT)]
    g0 = sum(prob[ATTACK][o] * ua[ATTACK][o][CACC] - prob[NO_ATTACK][o] * ua[NO_ATTACK][o][CACC]
             for o in (REPORT, NO_REPORT))
    g = [prob[ATTACK][o] * (ua[ATTACK][o][ACC] - ua[ATTACK][o][CACC])
         - prob[NO_ATTACK][o] * (ua[NO_ATTACK][o][ACC] - ua[NO_ATTACK][o][CACC])
         for o in (REPORT, NO_REPORT)]
    return _Reduced(w[REPORT][NO_ATTACK], w[REPORT][ATTACK],
                    w[NO_REPORT][NO_ATTACK], w[NO_REPORT][ATTACK], g0, g[REPORT], g[NO_REPORT])


def _root(w_na: Number, w_a: Number) -> Number | None:
    """Root of ``(1-p) w_na + p w_a`` strictly inside (0, 1), if any."""
    if (w_na > 0 and w_a < 0) or (w_na < 0 and w_a > 0):
        return w_na / (w_na - w_a)
    return None


def _box_side(w_na: Number, w_a: Number, p: Number, is_root: bool) -> tuple[int, int]:
    """The defender's best replies ``[lo, hi]`` at one information set, given p."""
    if is_root:
        return (0, 1)
    value = w_na + p * (w_a - w_na)
    if value > 0:
        return (1, 1)
    if value < 0:
        return (0, 0)
    return (0, 1)


# The attacker's condition at p: A(x) <= 0 at p = 0, >= 0 at p = 1, == 0 inside.
_LE, _GE, _EQ = -1, 1, 0


def _max_on_segment(lo: Number, hi: Number, coef: Number, const: Number, cond: int
                    ) -> Number | None:
    """Largest y in [lo, hi] with ``cond(const + coef * y)``, or None if there is none."""
    if cond == _EQ:
        if coef == 0:
            return hi if const == 0 else None
        y = -const / coef
        return y if lo <= y <= hi else None
    sign = 1 if cond == _GE else -1
    at_hi = sign * (const + coef * hi)
    if at_hi >= 0:
        return hi
    at_lo = sign * (const + coef * lo)
    if at_lo < 0:
        return None
    return -const / coef  # coef != 0 here, since at_lo >= 0 > at_hi


def _lexmax_x(red: _Reduced, box_r: tuple[int, int], box_n: tuple[int, int], cond: int
              ) -> tuple[Number, Number] | None:
    """Lexicographic max of (x_n, x_r) over the box cut by the attacker's condition."""
    lo_r, hi_r = box_r
    lo_n, hi_n = box_n
    g0, g_r, g_n = red.g0, red.g_r, red.g_n
    a_lo_r, a_hi_r = g_r * lo_r, g_r * hi_r
    best_r, worst_r = (a_hi_r, a_lo_r) if a_hi_r >= a_lo_r else (a_lo_r, a_hi_r)
    if cond == _GE:
        x_n = _max_on_segment(lo_n, hi_n, g_n, g0 + best_r, _GE)
    elif cond == _LE:
        x_n = _max_on_segment(lo_n, hi_n, g_n, g0 + worst_r, _LE)
    else:
        # some x_r gives A = 0  <=>  g0 + g_n x_n + worst_r <= 0 <= g0 + g_n x_n + best_r
        x_n = _max_on_two_sided(lo_n, hi_n, g_n, g0 + worst_r, g0 + best_r)
    if x_n is None:
        return None
    return _second_stage(lo_r, hi_r, g_r, g0 + g_n * x_n, cond), x_n


def _second_stage(lo: Number, hi: Number, coef: Number, const: Number, cond: int) -> Number:
    """Largest x_r for the x_n already chosen; a solution exists by construction, so in
    float arithmetic a root that rounds just outside [lo, hi] is clamped back in."""
    if lo == hi:
        return lo
    if cond != _EQ and (const + coef * hi) * cond >= 0:
        return hi
    if coef == 0:
        return hi
    y = -const / coef
    return lo if y < lo else hi if y > hi else y


def _max_on_two_sided(lo: Number, hi: Number, coef: Number, low_const: Number,
                      high_const: Number) -> Number | None:
    """Largest y in [lo, hi] with ``low_const + coef*y <= 0 <= high_const + coef*y``."""
    if coef == 0:
        return hi if low_const <= 0 <= high_const else None
    # each inequality bounds y on one side
    a = -low_const / coef
    b = -high_const / coef
    y_min, y_max = (b, a) if coef > 0 else (a, b)
    y_min = max(y_min, lo)
    y_max = min(y_max, hi)
    return y_max if y_min <= y_max else None


def _candidates(red: _Reduced) -> list[tuple[Number, bool, bool, int]]:
    """(p, is root of D_r, is root of D_n, attacker condition), p descending."""
    root_r = _root(red.w_r_na, red.w_r_a)
    root_n = _root(red.w_n_na, red.w_n_a)
    inner: list[tuple[Number, bool, bool, int]] = []
    if root_r is not None and root_n is not None and root_r == root_n:
        inner.append((root_r, True, True, _EQ))
    else:
        if root_r is not None:
            inner.append((root_r, True, False, _EQ))
        if root_n is not None:
            inner.append((root_n, False, True, _EQ))
        inner.sort(key=lambda c: c[0], reverse=True)
    return [(1, False, False, _GE), *inner, (0, False, False, _LE)]


def expected_utilities(game: Game, p: Number, x_r: Number, x_n: Number) -> tuple[Number, Number]:
    """(defender, attacker) expected utility of the profile."""
    prob = _report_probabilities(game)
    ps = (p, 1 - p)
    xs = (x_r, x_n)
    ud = ua = 0
    for s in (ATTACK, NO_ATTACK):
        for o in (REPORT, NO_REPORT):
            weight = ps[s] * prob[s][o]
            if weight == 0:
                continue
            acc, cacc = xs[o], 1 - xs[o]
            ud += weight * (acc * game.u_defender[s][o][ACC] + cacc * game.u_defender[s][o][CACC])
            ua += weight * (acc * game.u_attacker[s][o][ACC] + cacc * game.u_attacker[s][o][CACC])
    return ud, ua


def _profile(game: Game, p: Number, x_r: Number, x_n: Number) -> Profile:
    ud, ua = expected_utilities(game, p, x_r, x_n)
    reach_nr_a = p * (1 - game.tpr)
    reach_nr = reach_nr_a + (1 - p) * (1 - game.fpr)
    reach_r_a = p * game.tpr
    reach_r = reach_r_a + (1 - p) * game.fpr
    belief_nr = reach_nr_a / reach_nr if reach_nr > 0 else None
    belief_r = reach_r_a / reach_r if reach_r > 0 else None
    return Profile(p, x_r, x_n, ud, ua, belief_nr, belief_r)


# A float decision closer to zero than this, relative to the size of the game's numbers, may
# be an exact tie that rounding has pushed to one side: it is settled in exact arithmetic.
FLOAT_TIE_REL = 1e-12
# Probabilities computed in floats this close to 0, 1 or to each other: the same.
FLOAT_TIE_PROB = 1e-12


def select(w_r_na: Number, w_r_a: Number, w_n_na: Number, w_n_a: Number, g0: Number,
           g_r: Number, g_n: Number, tol: float = 0.0) -> tuple[Number, Number, Number] | None:
    """(p, x_r, x_n) of the selected equilibrium of a reduced game.

    The largest p first: p is 1, a root of D_r or D_n, or 0 (the upper end of any interval
    of equilibria in p is one of these), and at the first p that admits an equilibrium the
    lexicographic max of (x_n, x_r) over the feasible box is taken.

    ``tol`` = 0: exact arithmetic (ints, Fractions), always an answer. ``tol`` > 0: float
    arithmetic (:func:`select_float`), which returns None rather than decide anything
    within ``tol`` of a tie; the caller then solves the same game exactly.
    """
    if tol:
        return select_float(w_r_na, w_r_a, w_n_na, w_n_a, g0, g_r, g_n, tol)
    # p = 1 with pure best replies (the common case with no spacing error).
    if w_r_a != 0 and w_n_a != 0:
        x_r = 1 if w_r_a > 0 else 0
        x_n = 1 if w_n_a > 0 else 0
        if g0 + g_r * x_r + g_n * x_n >= 0:
            return 1, x_r, x_n
    red = _Reduced(w_r_na, w_r_a, w_n_na, w_n_a, g0, g_r, g_n)
    for p, free_r, free_n, cond in _candidates(red):
        box_r = _box_side(w_r_na, w_r_a, p, free_r)
        box_n = _box_side(w_n_na, w_n_a, p, free_n)
        x = _lexmax_x(red, box_r, box_n, cond)
        if x is not None:
            return p, x[0], x[1]
    # A finite game always has an equilibrium, and in exact arithmetic this finds one.
    raise GameError(f"no equilibrium found for {red!r}")  # pragma: no cover - a bug


def select_float(w_r_na: float, w_r_a: float, w_n_na: float, w_n_a: float, g0: float,
                  g_r: float, g_n: float, tol: float) -> tuple[float, float, float] | None:
    """:func:`select` in floats for generic games: the same candidates in the same order,
    where at each interior one exactly one side of the box is free. None as soon as a sign,
    an order or a bound it needs is within the tie margins, or the game is degenerate."""
    if not ((w_r_a > tol or w_r_a < -tol) and (w_n_a > tol or w_n_a < -tol)):
        return None
    x_r = 1 if w_r_a > 0 else 0
    x_n = 1 if w_n_a > 0 else 0
    a_at_1 = g0 + g_r * x_r + g_n * x_n
    if a_at_1 > tol:
        return 1, x_r, x_n
    if a_at_1 >= -tol:
        return None
    p_r = w_r_na / (w_r_na - w_r_a) if w_r_na * w_r_a < 0 else -1.0  # -1: no root
    p_n = w_n_na / (w_n_na - w_n_a) if w_n_na * w_n_a < 0 else -1.0
    if p_r >= 0 and p_n >= 0 and abs(p_r - p_n) <= FLOAT_TIE_PROB:
        return None
    if p_n > p_r:
        # D_n's root first, the common case under attack: inlined (this runs every cycle)
        d_r = w_r_na + p_n * (w_r_a - w_r_na)
        if -tol <= d_r <= tol or -tol <= g_n <= tol:
            return None
        x_r = 1 if d_r > 0 else 0
        x_n = -(g0 + g_r * x_r) / g_n
        if FLOAT_TIE_PROB < x_n < 1 - FLOAT_TIE_PROB:
            return p_n, x_r, x_n
        if -FLOAT_TIE_PROB <= x_n <= 1 + FLOAT_TIE_PROB:
            return None
        order = ((p_r, True),)
    else:
        order = ((p_r, True), (p_n, False))
    red = (w_r_na, w_r_a, w_n_na, w_n_a, g0, g_r, g_n)
    for p, at_root_r in order:
        if p < 0:
            break
        found = _mixed_at_root(p, at_root_r, red, tol)
        if found is not _INFEASIBLE:
            return found  # type: ignore[return-value]
    if not ((w_r_na > tol or w_r_na < -tol) and (w_n_na > tol or w_n_na < -tol)):
        return None
    x_r = 1 if w_r_na > 0 else 0
    x_n = 1 if w_n_na > 0 else 0
    if g0 + g_r * x_r + g_n * x_n < -tol:
        return 0, x_r, x_n
    return None


_INFEASIBLE = object()


def _mixed_at_root(p: float, at_root_r: bool, red: tuple[float, ...], tol: float
                   ) -> tuple[float, float, float] | object | None:
    """At p = a root of D_r (x_r mixes) or of D_n (x_n mixes), the other side pure: the
    equilibrium there, None where a margin is too thin, or _INFEASIBLE (try the next p)."""
    w_r_na, w_r_a, w_n_na, w_n_a, g0, g_r, g_n = red
    if at_root_r:
        d_n = w_n_na + p * (w_n_a - w_n_na)
        if -tol <= d_n <= tol or -tol <= g_r <= tol:
            return None
        x_n = 1 if d_n > 0 else 0
        x_r = free = -(g0 + g_n * x_n) / g_r
    else:
        d_r = w_r_na + p * (w_r_a - w_r_na)
        if -tol <= d_r <= tol or -tol <= g_n <= tol:
            return None
        x_r = 1 if d_r > 0 else 0
        x_n = free = -(g0 + g_r * x_r) / g_n
    if FLOAT_TIE_PROB < free < 1 - FLOAT_TIE_PROB:
        return p, x_r, x_n
    if -FLOAT_TIE_PROB <= free <= 1 + FLOAT_TIE_PROB:
        return None
    return _INFEASIBLE


def float_tolerance(*magnitudes: Number) -> float:
    """The ``tol`` for :func:`select` when any number is a float, else 0 (exact)."""
    total = sum(abs(m) for m in magnitudes)
    if not isinstance(total, float):
        return 0.0
    return max(FLOAT_TIE_REL * total, 1e-300)


def solve(game: Game) -> Profile:
    """The selected equilibrium: lexicographic max of (P(a), P(acc|nr), P(acc|r)).

    Float games are solved in floats unless a decision is too close to a tie to trust; then
    the game the floats describe is solved exactly (every float is a rational)."""
    leaves = [v for table in (game.u_defender, game.u_attacker) for row in table
              for pair in row for v in pair]
    tol = float_tolerance(*leaves, game.tpr, game.fpr)
    found = select(*reduce_game(game), tol=tol)
    if found is None:
        exact = solve(_exact_game(game))
        return Profile(*(None if v is None else float(v) for v in exact))
    return _profile(game, *found)


def _exact_game(game: Game) -> Game:
    def q(table: LeafTable) -> LeafTable:
        return tuple(tuple(tuple(Fraction(v) for v in pair) for pair in row)  # type: ignore[return-value]
                     for row in table)

    return Game(q(game.u_defender), q(game.u_attacker), Fraction(game.tpr), Fraction(game.fpr))


# ---------------------------------------------------------------- all extreme equilibria


def _segment_points(lo: Number, hi: Number) -> list[Number]:
    return [lo] if lo == hi else [lo, hi]


def _box_vertices(red: _Reduced, box_r: tuple[int, int], box_n: tuple[int, int], cond: int
                  ) -> list[tuple[Number, Number]]:
    """Vertices of {x in box : cond(A(x))}."""

    def attacker(x: tuple[Number, Number]) -> Number:
        return red.g0 + red.g_r * x[0] + red.g_n * x[1]

    def holds(value: Number) -> bool:
        return value == 0 if cond == _EQ else (value * cond >= 0)

    corners = [(xr, xn) for xr in _segment_points(*box_r) for xn in _segment_points(*box_n)]
    if len(corners) == 4:
        order = [(0, 0), (0, 1), (1, 1), (1, 0)]
        corners = [(box_r[i], box_n[j]) for i, j in order]
        edges = [(corners[k], corners[(k + 1) % 4]) for k in range(4)]
    elif len(corners) == 2:
        edges = [(corners[0], corners[1])]
    else:
        edges = []
    out = [c for c in corners if holds(attacker(c))]
    for start, end in edges:
        a0, a1 = attacker(start), attacker(end)
        if (a0 < 0 < a1) or (a1 < 0 < a0):
            s = a0 / (a0 - a1)
            out.append((start[0] + s * (end[0] - start[0]), start[1] + s * (end[1] - start[1])))
    return out


def _midpoint(hi: Number, lo: Number) -> Number:
    """Between two candidate p values, in the arithmetic of the game: exact for ints and
    Fractions (``(1 + 0) / 2`` would be the float 0.5, and signs of tiny exact payoffs taken
    against it would round to zero), float for floats."""
    if isinstance(hi, float) or isinstance(lo, float):
        return (hi + lo) / 2
    return (Fraction(hi) + Fraction(lo)) / 2


def equilibria(game: Game) -> list[Profile]:
    """Every extreme point of the equilibrium set, in behaviour strategies.

    The set is a finite union of products (p-interval) x (polygon in x); this returns the
    vertices of those pieces, sorted by the selection order (the selected one first).
    """
    red = reduce_game(game)
    cands = _candidates(red)
    points: set[tuple[Number, Number, Number]] = set()
    for p, free_r, free_n, cond in cands:
        box_r = _box_side(red.w_r_na, red.w_r_a, p, free_r)
        box_n = _box_side(red.w_n_na, red.w_n_a, p, free_n)
        for x_r, x_n in _box_vertices(red, box_r, box_n, cond):
            points.add((p, x_r, x_n))
    # open intervals between consecutive candidate p values: pure best replies, A(x) == 0
    ps = [c[0] for c in cands]
    for hi, lo in itertools.pairwise(ps):
        if hi == lo:
            continue
        mid = _midpoint(hi, lo)
        box_r = _box_side(red.w_r_na, red.w_r_a, mid, False)
        box_n = _box_side(red.w_n_na, red.w_n_a, mid, False)
        for x_r, x_n in _box_vertices(red, box_r, box_n, _EQ):
            points.add((hi, x_r, x_n))
            points.add((lo, x_r, x_n))
    ordered = sorted(points, key=lambda q: (q[0], q[2], q[1]), reverse=True)
    return [_profile(game, *q) for q in ordered]


def is_equilibrium(game: Game, p: Number, x_r: Number, x_n: Number, tol: float = 0.0) -> bool:
    """Best-reply check of a behaviour profile (``tol`` = 0 for exact arithmetic)."""
    red = reduce_game(game)
    for x, (w_na, w_a) in ((x_r, (red.w_r_na, red.w_r_a)), (x_n, (red.w_n_na, red.w_n_a))):
        d = w_na + p * (w_a - w_na)
        if (x > 0 and d < -tol) or (x < 1 and d > tol):
            return False
    a = red.g0 + red.g_r * x_r + red.g_n * x_n
    return not ((p > 0 and a < -tol) or (p < 1 and a > tol))
