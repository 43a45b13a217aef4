"""Simulator speed: simulated seconds per wall second for the 4-vehicle platoon with the
game defender running the full cycle core every 10 ms step.

    python bench/bench_sim.py [--json] [--seeds N]

Targets: >= 200x real time for one run on one core (the paper's ideal radio, the defender on
vehicle 3); >= 250x with the plexe channel and the game defender on every follower.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import replace

from sim_harness.channel import PROFILES
from sim_harness.experiments import Job, run_jobs
from sim_harness.scenarios import defence_for, scenario, with_overrides
from sim_harness.world import run


def one_run(name: str, baseline: str, seed: int, record: bool, channel: str = "ideal",
            defended: tuple[int, ...] = (3,)) -> dict[str, float]:
    sc = scenario(name)
    if baseline == "ideal":
        sc = with_overrides(sc, no_attack=True)
    sc = replace(sc, world=replace(sc.world, channel=PROFILES[channel]))
    defence = defence_for(baseline, seed=seed, defended=defended)
    t0 = time.perf_counter()
    result = run(sc.world, sc.attack, defence, seed, record=record)
    wall = time.perf_counter() - t0
    return {"sim_s": result.end_time_s, "wall_s": wall,
            "real_time_factor": result.end_time_s / wall}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    report: dict[str, object] = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                                 f"Python {platform.python_version()}"}
    single = {}
    for name, baseline in (("S1", "game_am30"), ("S3", "ideal"), ("S3", "game_am30")):
        for record in (False, True):
            runs = [one_run(name, baseline, seed, record) for seed in range(args.seeds)]
            key = f"{name} {baseline} {'recording' if record else 'metrics only'}"
            single[key] = {"real_time_factor_median": statistics.median(
                r["real_time_factor"] for r in runs), "sim_s": runs[0]["sim_s"]}
    for name in ("S1", "S3"):  # the field's radio, a defender on every follower
        runs = [one_run(name, "game_am30", seed, False, "plexe", (2, 3, 4))
                for seed in range(args.seeds)]
        single[f"{name} game_am30 plexe, every follower"] = {
            "real_time_factor_median": statistics.median(r["real_time_factor"] for r in runs),
            "sim_s": runs[0]["sim_s"]}
    report["single_run"] = single

    sc = scenario("S3")
    jobs = [Job(sc, "game_am30", seed, record=False) for seed in range(4 * (os.cpu_count() or 1))]
    t0 = time.perf_counter()
    results = run_jobs(jobs, progress=lambda _: None)
    wall = time.perf_counter() - t0
    report["all_cores"] = {"runs": len(jobs), "sim_s_total": sum(r.end_time_s for r in results),
                           "wall_s": wall,
                           "seed_seconds_per_wall_second": sum(r.end_time_s for r in results)
                           / wall}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"machine: {report['machine']}")
    for key, row in single.items():
        print(f"{key:40s} {row['real_time_factor_median']:7.0f}x real time "
              f"({row['sim_s']:.0f} s simulated)")
    a = report["all_cores"]
    print(f"S3 game_am30 x {a['runs']} seeds on all cores: "
          f"{a['seed_seconds_per_wall_second']:.0f} simulated s per wall s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
