"""Batches of runs: every baseline of a scenario, over seeds, on all cores."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

from onboard.core.config import DecisionRule, Fallback
from sim_harness.model.result import RunResult
from sim_harness.plan.scenarios import Scenario, defence_for, scenario_for_baseline
from sim_harness.virtual.world import run


@dataclass(frozen=True, slots=True)
class Job:
    scenario: Scenario
    baseline: str
    seed: int
    rule: DecisionRule = DecisionRule.SAMPLE
    acc_dwell_s: float = 0.0
    record: bool = True
    defended: tuple[int, ...] = (3,)
    detector_model: str | None = None  # an ONNX detector instead of the stochastic model
    fallback: Fallback = Fallback.ACC
    chance_rates: str = "card"  # which of the detector's characterised rates the game takes


def run_job(job: Job) -> RunResult:
    sc = scenario_for_baseline(job.scenario, job.baseline)
    defence = defence_for(job.baseline, job.rule, job.acc_dwell_s, seed=job.seed,
                          defended=job.defended, detector_model=job.detector_model,
                          fallback=job.fallback, chance_rates=job.chance_rates)
    return run(sc.world, sc.attack, defence, job.seed, record=job.record)


def run_jobs(jobs: list[Job], progress: Callable[[str], None] | None = None,
             workers: int | None = None) -> list[RunResult]:
    """Results in the order of ``jobs``; in parallel when there are several."""
    if progress is None:
        progress = _stderr_progress
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    results: list[RunResult] = []
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            results.append(run_job(job))
            progress(f"[{i + 1}/{len(jobs)}] {job.scenario.name} {job.baseline} seed {job.seed}")
        return results
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, (job, result) in enumerate(zip(jobs, pool.map(run_job, jobs), strict=True)):
            results.append(result)
            progress(f"[{i + 1}/{len(jobs)}] {job.scenario.name} {job.baseline} seed {job.seed}")
    return results


def _stderr_progress(message: str) -> None:
    if sys.stderr.isatty():
        print(f"\r{message:60s}", end="", file=sys.stderr, flush=True)


def seeds(first: int, count: int) -> Iterable[int]:
    return range(first, first + count)
