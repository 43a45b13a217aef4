"""The game's payoffs: the paper's utilities (eq. 2-6) and the game they define.

UD = UD1(a, d) + U2(c, d),  UA = UA1(a, d) - U2(c, d), rows acc / cacc:
UD1 = [[ad, -af], [-am, 0]] (cols a, na),  UA1 = [[-ad, 0], [am, 0]],
U2  = [[bt, bs], [bs, bt]]  (cols r, nr).
bs adapts to the radar spacing error (eq. 6): ``int(ks * log2(ku * eps))`` above eps_max,
``-kc`` otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache

from onboard.core.game import FLOAT_TIE_REL, Game, Number, Profile, select, select_float
from onboard.core.schema import require, spec, validate


@dataclass(frozen=True, slots=True)
class PayoffConfig:
    """Eq. 2-6 parameters (TOML ``[game]``). Defaults: the authors' NumericalExample.py.

    ``k_c`` (the reward for CACC when the gap is fine) is never published. It must exceed
    ``alpha_d + alpha_m - beta_t``, or the defender prefers ACC at nr with no spacing error
    at all (docs/design.md); 25 clears that for every alpha_m below 35 with the defaults.
    """

    alpha_d: float = spec(5.0, doc="reward for ACC under attack")
    alpha_f: float = spec(9.0, doc="cost of a false switch to ACC")
    alpha_m: float = spec(12.0, doc="cost of staying in CACC under attack")
    beta_t: float = spec(15.0, doc="reward for following the report")
    k_s: float = spec(6.0, doc="eq. 6 slope")
    k_u: float = spec(10.0, gt=0, doc="eq. 6 scale, 1/m")
    eps_max_m: float = spec(0.1, gt=0, doc="spacing error that starts to count, m")
    k_c: float = spec(25.0, doc="-bs while the spacing error is within eps_max")

    def __post_init__(self) -> None:
        validate(self)
        floor = self.alpha_d + self.alpha_m - self.beta_t
        require(self.k_c > floor,
                f"k_c must exceed alpha_d + alpha_m - beta_t = {floor:g}, got {self.k_c:g}: "
                "else the defender sits in ACC with no spacing error at all")


def beta_s(eps_radar_m: float, cfg: PayoffConfig) -> float:
    """Eq. 6: the adaptive payoff for ACC at nr (and for CACC at r).

    ``eps_radar_m`` is the (filtered) spacing error: desired gap minus radar gap, positive
    when too close. A NaN here is a bug upstream: it is refused, not turned into a number.
    """
    if eps_radar_m != eps_radar_m:
        raise ValueError("spacing error is NaN")
    if eps_radar_m > cfg.eps_max_m:
        return float(int(cfg.k_s * math.log2(cfg.k_u * eps_radar_m)))
    return -cfg.k_c


def paper_game(alpha_d: Number, alpha_f: Number, alpha_m: Number, beta_t: Number,
               beta_s_value: Number, tpr: Number, fpr: Number) -> Game:
    """The leaf payoffs of eq. 2-5 for one value of bs."""
    ad, af, am, bt, bs = alpha_d, alpha_f, alpha_m, beta_t, beta_s_value
    # [attack][report][defence]; defence index 0 = acc, 1 = cacc
    u_def = (((ad + bt, -am + bs), (ad + bs, -am + bt)),
             ((-af + bt, bs), (-af + bs, bt)))
    u_att = (((-ad - bt, am - bs), (-ad - bs, am - bt)),
             ((-bt, -bs), (-bs, -bt)))
    return Game(u_def, u_att, tpr, fpr)


FIGURE1 = {"alpha_d": 5, "alpha_f": 9, "alpha_m": 12, "beta_t": 15, "beta_s": 10,
           "tpr": Fraction(65, 100), "fpr": Fraction(15, 100)}


PaperSolver = Callable[[Number], Profile]


def paper_solver(alpha_d: Number, alpha_f: Number, alpha_m: Number, beta_t: Number,
                 tpr: Number, fpr: Number) -> PaperSolver:
    """The selected equilibrium of eq. 2-5 as a function of bs alone, for one configuration.

    Everything that does not depend on bs is computed once here; a call does only the
    rest. The seven numbers are :func:`onboard.core.game.reduce_game` of eq. 2-5 in closed form:
    only ``delta = bt - bs`` and ``k = ad + am`` matter to the defender's conditions.
    Floats are solved in floats unless a decision is too close to a tie to trust; then the
    game the floats describe is solved exactly.
    """
    ad, af, am, bt = alpha_d, alpha_f, alpha_m, beta_t
    k = ad + am
    not_t, not_f = 1 - tpr, 1 - fpr
    t_minus_f = tpr - fpr
    fixed_scale = abs(ad) + abs(af) + abs(am) + abs(bt)
    floats = isinstance(fixed_scale + tpr + fpr, float)
    new = _new_tuple

    def solve_for(bs: Number) -> Profile:
        tol = FLOAT_TIE_REL * (fixed_scale + abs(bs)) + 1e-300 if floats or isinstance(
            bs, float) else 0.0
        delta = bt - bs
        w_r_a = tpr * (k + delta)
        w_n_a = not_t * (k - delta)
        found = (select_float if tol else select)(
            fpr * (delta - af), w_r_a, not_f * (-af - delta), w_n_a, am + t_minus_f * delta,
            fpr * delta - w_r_a, -(w_n_a + not_f * delta), tol)
        if found is None:  # too close to a tie for floats: solve the same game exactly
            exact = paper_solver(*(Fraction(v) for v in (ad, af, am, bt, tpr, fpr)))(
                Fraction(bs))
            return new(Profile, tuple(None if v is None else float(v) for v in exact))
        p, x_r, x_n = found
        q = 1 - p
        w_ar, w_an = p * tpr, p * not_t
        w_nr, w_nn = q * fpr, q * not_f
        reach_r = w_ar + w_nr
        reach_nr = w_an + w_nn
        # U2 (the report term) enters the defender with + and the attacker with -, so
        # UD + UA = -af * P(acc and no attack).
        u2 = reach_r * (bs + x_r * delta) + reach_nr * (bt - x_n * delta)
        acc_honest = w_nr * x_r + w_nn * x_n
        u_def = k * (w_ar * x_r + w_an * x_n) - am * p - af * acc_honest + u2
        # tuple.__new__ skips the NamedTuple's Python-level __new__: same object, half the
        # cost
        return new(Profile, (p, x_r, x_n, u_def, -af * acc_honest - u_def,
                             w_an / reach_nr if reach_nr > 0 else None,
                             w_ar / reach_r if reach_r > 0 else None))

    return solve_for


def solve_paper(alpha_d: Number, alpha_f: Number, alpha_m: Number, beta_t: Number,
                beta_s_value: Number, tpr: Number, fpr: Number) -> Profile:
    """The selected equilibrium of eq. 2-5, equal to ``solve(paper_game(...))`` but without
    building the tree."""
    return paper_solver(alpha_d, alpha_f, alpha_m, beta_t, tpr, fpr)(beta_s_value)


_new_tuple = tuple.__new__

# The cycle's game changes only through bs, which eq. 6 makes an integer: a small memo of
# this pure function turns most cycles into a dictionary look-up.
solve_paper_cached = lru_cache(maxsize=4096)(solve_paper)
