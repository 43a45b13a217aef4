"""What recording costs: the daemon's cycle under live loopback inputs (``onboard profile``)
without recording, with its JSON lines ([recorder] path), with MCAP ([recorder] mcap) and
with both, interleaved so the machine's drift falls on each alike; and a virtual run's CPU
time with and without its MCAP recording.

    python bench/bench_mcap.py [--cycles 3000] [--rounds 3] [--json] [--out FILE]

The cycle's ``total`` is read to the mode frame sent; ``record`` is what recording took
after it, in the same period (the next cycle's deadline is what it could cost).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

CASES = ("none", "jsonl", "mcap", "both")


def profile(case: str, cycles: int, folder: Path) -> dict[str, Any]:
    flags = {"none": [], "jsonl": ["--record", str(folder / "r.jsonl")],
             "mcap": ["--mcap", str(folder / "r.mcap")],
             "both": ["--record", str(folder / "r.jsonl"), "--mcap", str(folder / "r.mcap")]}
    done = subprocess.run([sys.executable, "-m", "onboard", "profile", "--cycles", str(cycles),
                           "--json", *flags[case]], capture_output=True, text=True, check=True)
    out = json.loads(done.stdout)
    out["mcap_bytes"] = (folder / "r.mcap").stat().st_size if "mcap" in " ".join(
        flags[case]) else 0
    return out


def virtual(rounds: int) -> dict[str, Any]:
    """S1 (the paper's world, seed 4711) and S1 on the bursty radio with production
    sensors: CPU seconds of the run alone and recorded, best of ``rounds``."""
    code = """
import json, sys, time, tempfile, os
from sim_harness.experiments.pool import job, run_job
from sim_harness.viz.virtual import recorded_run
j = job("S1", "game_am30", 4711, json.loads(sys.argv[1]))
t = time.process_time(); run_job(j); plain = time.process_time() - t
path = os.path.join(tempfile.mkdtemp(), "r.mcap")
t = time.process_time(); r = recorded_run(j.plan, path); rec = time.process_time() - t
print(json.dumps({"plain_s": plain, "recorded_s": rec, "bytes": os.path.getsize(path),
                  "steps": len(r.trace.t_s)}))
"""
    out = {}
    for name, overrides in (("S1", {}), ("S1 bursty production", {
            "channel.profile": "bursty", "sensors.profile": "production"})):
        runs = [json.loads(subprocess.run([sys.executable, "-c", code, json.dumps(overrides)],
                                          capture_output=True, text=True, check=True).stdout)
                for _ in range(rounds)]
        best = min(runs, key=lambda r: r["recorded_s"])
        plain = min(r["plain_s"] for r in runs)
        out[name] = {"plain_cpu_s": round(plain, 3),
                     "recorded_cpu_s": round(best["recorded_s"], 3),
                     "factor": round(best["recorded_s"] / plain, 2),
                     "us_per_step": round(1e6 * (best["recorded_s"] - plain) / best["steps"], 1),
                     "mcap_mb": round(best["bytes"] / 1e6, 2), "steps": best["steps"]}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    loops: dict[str, list[dict[str, Any]]] = {c: [] for c in CASES}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for case in CASES if r % 2 == 0 else CASES[::-1]:
                print(f"round {r + 1}/{args.rounds}: onboard profile, recording {case} "
                      f"({args.cycles} cycles)", file=sys.stderr, flush=True)
                loops[case].append(profile(case, args.cycles, Path(tmp)))
    cycle = {}
    for case, runs in loops.items():
        def med(get: Any, rs: list[dict[str, Any]] = runs) -> float:
            return round(statistics.median(get(x) for x in rs), 1)

        cycle[case] = {
            "total_p50_us": med(lambda x: x["total"]["p50_us"]),
            "total_p99_us": med(lambda x: x["total"]["p99_us"]),
            "record_p50_us": med(lambda x: (x["record"] or {"p50_us": 0.0})["p50_us"]),
            "record_p99_us": med(lambda x: (x["record"] or {"p99_us": 0.0})["p99_us"]),
            "wake_lateness_p99_us": med(lambda x: x["wake_lateness"]["p99_us"]),
            "deadline_misses": sum(x["deadline_misses"] for x in runs),
            "cpu_percent": med(lambda x: x["cpu_percent"]),
            "mcap_bytes_per_cycle": round(statistics.median(
                x["mcap_bytes"] for x in runs) / args.cycles, 1)}
    print("virtual runs, recorded and not", file=sys.stderr, flush=True)
    t0 = time.monotonic()
    sim = virtual(args.rounds)
    result = {"cycle": cycle, "virtual": sim, "cycles": args.cycles, "rounds": args.rounds,
              "virtual_wall_s": round(time.monotonic() - t0, 1)}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print("daemon cycle, ecdsa + SecOC inputs (median of rounds; us)")
    print("  recording  total p50  total p99  record p50  record p99  lateness p99  misses"
          "  MCAP B/cycle")
    for case, row in cycle.items():
        print(f"  {case:9s}  {row['total_p50_us']:9.1f}  {row['total_p99_us']:9.1f}  "
              f"{row['record_p50_us']:10.1f}  {row['record_p99_us']:10.1f}  "
              f"{row['wake_lateness_p99_us']:12.1f}  {row['deadline_misses']:6d}  "
              f"{row['mcap_bytes_per_cycle']:12.1f}")
    print("virtual run (CPU s, best of rounds)")
    for name, row in sim.items():
        print(f"  {name:22s} plain {row['plain_cpu_s']:.2f}  recorded "
              f"{row['recorded_cpu_s']:.2f}  x{row['factor']:.2f}  "
              f"{row['us_per_step']:.0f} us a step  {row['mcap_mb']:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
