"""Solver speed: the closed form per call against pygambit's LCP on the same tree, the
batch solver per game, and the whole cycle core per step.

    python bench/bench_solver.py [--json]

Targets (issue 2): closed form >= 100x faster than pygambit's lcp per call.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import timeit
from collections.abc import Callable

import numpy as np

from onboard.core.config import CycleConfig
from onboard.core.cycle import initial_state, step
from onboard.core.detector import NO_REPORT
from onboard.core.game import solve
from onboard.core.messages import Beacon, CycleInputs, EgoSample, RadarSample
from onboard.core.payoffs import paper_game, paper_solver, solve_paper
from sim_harness.game.batch import solve_paper_batch

# (label, bs): no spacing error (p = 1), the Figure 1 value, a large spacing error
CASES = (("bs=-25 (no spacing error)", -25.0), ("bs=10 (Figure 1)", 10.0),
         ("bs=20 (large error)", 20.0))
GAME = dict(alpha_d=5.0, alpha_f=9.0, alpha_m=12.0, beta_t=15.0)
RATES = (0.65, 0.15)


def per_call_us(fn: Callable[[], object], number: int, repeat: int = 7) -> dict[str, float]:
    times = [t / number * 1e6 for t in timeit.repeat(fn, number=number, repeat=repeat)]
    return {"min_us": min(times), "median_us": statistics.median(times)}


def bench_gambit(bs: float) -> dict[str, dict[str, float]]:
    import pygambit as gbt

    from sim_harness.game.gambit_tree import build_tree

    tree = build_tree(paper_game(*GAME.values(), bs, *RATES))
    return {
        "gambit_lcp_float": per_call_us(lambda: gbt.nash.lcp_solve(tree, rational=False), 100),
        "gambit_lcp_rational": per_call_us(lambda: gbt.nash.lcp_solve(tree, rational=True), 50),
        "gambit_enummixed_rational": per_call_us(
            lambda: gbt.nash.enummixed_solve(tree, rational=True), 20),
    }


def speedup_rounds(solver: Callable[[float], object], bs: float, rounds: int = 7
                   ) -> dict[str, float]:
    """Ours and Gambit's lcp timed back to back, several rounds: the machine is shared and
    noisy, so each ratio compares two timings taken under the same load."""
    import pygambit as gbt

    from sim_harness.game.gambit_tree import build_tree

    tree = build_tree(paper_game(*GAME.values(), bs, *RATES))
    ratios = []
    for _ in range(rounds):
        ours = min(timeit.repeat(lambda: solver(bs), number=20_000, repeat=3)) / 20_000
        lcp = min(timeit.repeat(lambda: gbt.nash.lcp_solve(tree, rational=False), number=50,
                                repeat=3)) / 50
        ratios.append(lcp / ours)
    return {"median": statistics.median(ratios), "min": min(ratios), "max": max(ratios)}


def honest_inputs(n: int, seed: int = 0) -> list[CycleInputs]:
    """``n`` cycles of honest, fresh inputs at 100 Hz: both beacons, radar with noise, ego."""
    t = np.arange(n) * 0.01
    noise = np.random.default_rng(seed).normal(0, 0.3, n)
    return [CycleInputs(float(t[k]), (Beacon(2, k + 1, float(t[k]), 100.0, 25.0, 0.0),
                                      Beacon(1, k + 1, float(t[k]), 200.0, 25.0, 0.0)),
                        RadarSample(2.0 + float(noise[k]), 0.0, True, float(t[k])),
                        EgoSample(25.0, 0.0, float(t[k]))) for k in range(n)]


def bench_cycle() -> dict[str, float]:
    cfg = CycleConfig()
    state = initial_state(0.0)

    class Silent:
        def score(self, features: object, cycle: int) -> object:
            return NO_REPORT

    scorer = Silent()
    inputs = honest_inputs(20_000)
    import time

    durations = []
    for inp in inputs:
        t0 = time.perf_counter_ns()
        state, _ = step(state, inp, cfg, scorer)
        durations.append(time.perf_counter_ns() - t0)
    d = np.asarray(durations[1000:]) / 1e3
    return {"p50_us": float(np.percentile(d, 50)), "p99_us": float(np.percentile(d, 99)),
            "max_us": float(d.max())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    report: dict[str, object] = {"machine": f"{platform.processor() or platform.machine()}, "
                                 f"Python {platform.python_version()}"}
    cases = {}
    for label, bs in CASES:
        game_args = (*GAME.values(), bs, *RATES)  # bound once, as Gambit builds its tree once
        solver = paper_solver(*GAME.values(), *RATES)  # the configuration, bound once
        ours = per_call_us(lambda f=solver, bs=bs: f(bs), 100_000)
        one_off = per_call_us(lambda a=game_args: solve_paper(*a), 100_000)
        game = paper_game(*game_args)
        general = per_call_us(lambda game=game: solve(game), 20_000)
        row = {"closed_form": ours, "closed_form_one_off": one_off,
               "closed_form_from_leaf_payoffs": general}
        try:
            row.update(bench_gambit(bs))
            row["speedup_vs_lcp_float"] = speedup_rounds(solver, bs)
        except ImportError:
            row["gambit"] = "pygambit not installed (pip install -e '.[dev]')"
        cases[label] = row
    report["per_call"] = cases

    rng = np.random.default_rng(1)
    n = 100_000
    bs_int = rng.integers(-25, 30, n).astype(float)  # what eq. 6 produces
    bs_real = rng.uniform(-25.0, 30.0, n)  # every game different
    report["batch_size"] = n
    report["batch_per_game_us"] = {
        name: per_call_us(lambda b=b: solve_paper_batch(*GAME.values(), b, *RATES), 1,
                          repeat=5)["min_us"] / n
        for name, b in (("integer bs (eq. 6)", bs_int), ("continuous bs", bs_real))}
    report["cycle_step"] = bench_cycle()

    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"machine: {report['machine']}")
    print("per call, min of 7 repeats, us; speed-up = pygambit lcp_solve(rational=False) "
          "(the paper's call) / ours, median (range) of 7 back-to-back rounds")
    print(f"{'case':28s} {'ours us':>9s} {'one-off':>8s} {'from leaves':>11s} {'lcp float':>10s} "
          f"{'lcp exact':>10s} {'enummixed':>10s} {'speed-up':>9s}")
    for label, row in cases.items():
        if "gambit_lcp_float" in row:
            print(f"{label:28s} {row['closed_form']['min_us']:9.2f} "
                  f"{row['closed_form_one_off']['min_us']:8.2f} "
                  f"{row['closed_form_from_leaf_payoffs']['min_us']:11.2f} "
                  f"{row['gambit_lcp_float']['min_us']:10.1f} "
                  f"{row['gambit_lcp_rational']['min_us']:10.1f} "
                  f"{row['gambit_enummixed_rational']['min_us']:10.1f} "
                  f"{row['speedup_vs_lcp_float']['median']:6.0f}x "
                  f"({row['speedup_vs_lcp_float']['min']:.0f}-"
                  f"{row['speedup_vs_lcp_float']['max']:.0f})")
        else:
            print(f"{label:28s} {row['closed_form']['min_us']:9.2f}  ({row['gambit']})")
    for name, us in report["batch_per_game_us"].items():
        print(f"batch of {report['batch_size']}, {name}: {us * 1e3:.0f} ns per game")
    c = report["cycle_step"]
    print(f"cycle core step (game defender, memoised solve): p50 {c['p50_us']:.1f} us, "
          f"p99 {c['p99_us']:.1f} us, max {c['max_us']:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
