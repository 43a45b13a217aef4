"""Runs several test modules share, made once a session: S1 with every baseline over the
seeds the scenario tests read (seed 0 is the plots')."""

from __future__ import annotations

import functools

from sim_harness.experiments.pool import job, run_jobs
from sim_harness.model.result import RunResult
from sim_harness.plan.baselines import BASELINES

S1_SEEDS = (0, 1, 2)


@functools.cache
def s1_runs() -> dict[str, tuple[RunResult, ...]]:
    """Every baseline of S1 (stochastic detector, the paper's settings), per seed of
    ``S1_SEEDS``, with their traces."""
    jobs = [job("S1", b, seed) for b in BASELINES for seed in S1_SEEDS]
    results = run_jobs(jobs, progress=lambda _: None)
    out: dict[str, list[RunResult]] = {}
    for planned, result in zip(jobs, results, strict=True):
        out.setdefault(planned.plan.defender, []).append(result)
    return {name: tuple(rs) for name, rs in out.items()}
