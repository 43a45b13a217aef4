"""The daemon under live loopback inputs: per-stage and total latency, wake-up lateness,
deadline misses, RSS and start-up, with and without SCHED_FIFO; and, in the same run, how
long this machine itself stalls a spinning thread (the floor under any latency figure).

    python bench/bench_daemon.py [--cycles 60000] [--json] [--out out/bench_daemon.json]

Targets (issue 4): total p99 <= 0.5 ms, p99.99 <= 2 ms, zero misses with FIFO,
RSS <= 100 MB, first cycle <= 1.5 s after start.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def machine_stalls(seconds: float = 10.0) -> dict[str, float]:
    """Gaps a busy loop sees between two clock reads: time the vCPU was not running."""
    end = time.monotonic_ns() + int(seconds * 1e9)
    last = time.monotonic_ns()
    gaps = []
    while last < end:
        now = time.monotonic_ns()
        if now - last > 100_000:
            gaps.append(now - last)
        last = now
    a = np.asarray(gaps) / 1e3
    return {"seconds": seconds, "stalls_over_100us": len(a),
            "stalls_over_1ms": int((a > 1000).sum()),
            "longest_us": float(a.max()) if len(a) else 0.0}


def profile(cycles: int, fifo: int) -> dict:
    cmd = [sys.executable, "-m", "onboard.cli", "profile", "--cycles", str(cycles), "--json"]
    if fifo:
        cmd += ["--fifo", str(fifo)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cycles", type=int, default=60_000)
    parser.add_argument("--fifo-priority", type=int, default=50)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("out/bench_daemon.json"))
    args = parser.parse_args()
    report = {"cycles": args.cycles, "stalls_before": machine_stalls()}
    report["normal"] = profile(args.cycles, 0)
    report["sched_fifo"] = profile(args.cycles, args.fifo_priority)
    report["stalls_after"] = machine_stalls()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    for key in ("stalls_before", "stalls_after"):
        s = report[key]
        print(f"machine, {key}: {s['stalls_over_1ms']} stalls > 1 ms in {s['seconds']:.0f} s, "
              f"longest {s['longest_us'] / 1e3:.1f} ms")
    for key in ("normal", "sched_fifo"):
        r = report[key]
        t, w = r["total"], r["wake_lateness"]
        print(f"{key:10s}: total p50 {t['p50_us']:.0f} us, p99 {t['p99_us']:.0f} us, p99.99 "
              f"{t['p9999_us']:.0f} us; wake late p99 {w['p99_us']:.0f} us; misses "
              f"{r['deadline_misses']}/{r['cycles']}; RSS {r['rss_mb']} MB; first cycle "
              f"{r['first_cycle_s']:.2f} s")
        for name, row in r["stages"].items():
            print(f"    {name:12s} p50 {row['p50_us']:7.1f}  p99 {row['p99_us']:8.1f}  "
                  f"p99.99 {row['p9999_us']:9.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
