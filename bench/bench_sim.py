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

from onboard.core.cycle import step
from sim_harness.experiments.pool import job, run_jobs
from sim_harness.plan.scenarios import scenario
from sim_harness.virtual import world as world_module
from sim_harness.virtual.world import run


def one_run(name: str, baseline: str, seed: int, record: bool, channel: str = "ideal",
            defended: tuple[int, ...] = (3,)) -> dict[str, float]:
    p = job(name, baseline, seed, {"channel.profile": channel, "defended": list(defended)},
            record).plan
    t0 = time.perf_counter()
    result = run(p.scenario.world, p.scenario.attack, p.defence, seed, record=record)
    wall = time.perf_counter() - t0
    return {"sim_s": result.end_time_s, "wall_s": wall,
            "real_time_factor": result.end_time_s / wall}


def cpu_name() -> str:
    """The processor's model name (Linux), for telling machines apart in the figures."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "processor unknown"


def split(seeds: int, rounds: int = 2) -> dict[str, object]:
    """Wall time per 10 ms step of S3 without attack on Plexe's channel (the same
    trajectory whoever is defended) with no defender, the game on vehicle 3, and on every
    follower, the three interleaved seed by seed so that the machine's drift falls on all
    alike; and what each defended follower's cycle core adds. 250x real time allows 40 us
    a step."""
    step_s = scenario("S3").world.dt_s  # the world's step (10 ms)
    cases = {"world alone": (), "game on vehicle 3": (3,), "game on every follower": (2, 3, 4)}
    per_step: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for seed in range(seeds):
            for name, defended in cases.items():
                r = one_run("S3", "ideal", seed, False, "plexe", defended)
                per_step[name].append(r["wall_s"] / r["sim_s"] * step_s * 1e6)
    us = {name: statistics.median(v) for name, v in per_step.items()}
    return {"scenario": "S3 without attack, plexe channel",
            "step_us_at_250x": step_s / 250 * 1e6,
            "step_us": us,
            "real_time_factor": {name: step_s * 1e6 / u for name, u in us.items()},
            "core_us_per_follower": (us["game on every follower"] - us["world alone"]) / 3,
            "cycle_step_alone_us": cycle_step_alone_us(rounds=3)}


def cycle_step_alone_us(rounds: int) -> float:
    """The cycle function alone: ``step`` called again on the states and inputs vehicle 3's
    core took in one S3 run (plexe channel, no attack), median over rounds, in us a call."""
    taken: list[tuple[object, ...]] = []

    def taking(state, inputs, cfg, scorer, probe=None):  # type: ignore[no-untyped-def]
        taken.append((state, inputs, cfg, scorer))
        return step(state, inputs, cfg, scorer)

    world_module.step = taking  # type: ignore[assignment]
    try:
        one_run("S3", "ideal", 0, False, "plexe", (3,))
    finally:
        world_module.step = step
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for args in taken:
            step(*args)  # type: ignore[arg-type]
        times.append((time.perf_counter() - t0) / len(taken) * 1e6)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    report: dict[str, object] = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                                 f"Python {platform.python_version()}, {cpu_name()}",
                                 "measured": time.strftime("%Y-%m-%d")}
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
    report["where_the_time_goes"] = split(args.seeds)

    jobs = [job("S3", "game_am30", seed, record=False)
            for seed in range(4 * (os.cpu_count() or 1))]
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
    w = report["where_the_time_goes"]
    print(f"where the time goes ({w['scenario']}; 250x allows "
          f"{w['step_us_at_250x']:.0f} us a step):")
    for name, us in w["step_us"].items():
        print(f"  {name:28s} {us:6.1f} us a step ({w['real_time_factor'][name]:.0f}x)")
    print(f"  each defended follower's core adds {w['core_us_per_follower']:.1f} us a step, "
          f"of which the cycle function alone {w['cycle_step_alone_us']:.1f} us")
    a = report["all_cores"]
    print(f"S3 game_am30 x {a['runs']} seeds on all cores: "
          f"{a['seed_seconds_per_wall_second']:.0f} simulated s per wall s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
