"""Batches of planned runs (every baseline of a scenario, over seeds) on all cores."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from sim_harness.model.result import RunResult
from sim_harness.plan.params import RunPlan, coerce, plan
from sim_harness.virtual.world import run


@dataclass(frozen=True, slots=True)
class Job:
    """One run to make: its plan (:func:`sim_harness.plan.params.plan`), whether to keep
    its step record, and an MCAP file to record every topic to (None: none)."""

    plan: RunPlan
    record: bool = True
    mcap: str | None = None

    @property
    def name(self) -> str:
        return f"{self.plan.scenario.name} {self.plan.defender} seed {self.plan.seed}"


def job(scenario: str, defender: str, seed: int, overrides: dict[str, Any] | None = None,
        record: bool = True) -> Job:
    """The job of a scenario's name, a defender (a baseline), dotted overrides (raw values,
    coerced here) and a seed."""
    coerced = {name: coerce(name, value) for name, value in (overrides or {}).items()}
    return Job(plan(scenario, defender, coerced, seed), record)


def run_job(job: Job) -> RunResult:
    p = job.plan
    if job.mcap is not None:
        from sim_harness.viz.virtual import recorded_run

        return recorded_run(p, job.mcap, job.record)
    return run(p.scenario.world, p.scenario.attack, p.defence, p.seed, record=job.record)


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
            progress(f"[{i + 1}/{len(jobs)}] {job.name}")
        return results
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for i, (job, result) in enumerate(zip(jobs, pool.map(run_job, jobs), strict=True)):
            results.append(result)
            progress(f"[{i + 1}/{len(jobs)}] {job.name}")
    return results


def _stderr_progress(message: str) -> None:
    if sys.stderr.isatty():
        print(f"\r{message:60s}", end="", file=sys.stderr, flush=True)


def seeds(first: int, count: int) -> Iterable[int]:
    return range(first, first + count)
