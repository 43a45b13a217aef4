"""The daemon under live loopback inputs: per-stage and total latency, wake-up lateness,
deadline misses, RSS, CPU and start-up: with the normal scheduler, with SCHED_FIFO, and with
SCHED_FIFO, the loop pinned to its own CPU (the zenoh threads on the others), memory locked
and the caches warmed 0.5 ms before each deadline (``warm_us``). In the same run, the floor
under any latency figure on this machine: how long it stalls a spinning thread, and how
much slower the same code runs right after a 10 ms sleep than back to back (a guest whose
idle vCPU the host deschedules comes back to cold caches).

    python bench/bench_daemon.py [--cycles 60000] [--json] [--out out/bench_daemon.json]

Targets (issue 4): total p99 <= 0.5 ms, p99.99 <= 2 ms, zero misses with FIFO,
RSS <= 100 MB, first cycle <= 1.5 s after start.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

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


def wake_penalty(samples: int = 600) -> dict[str, float]:
    """The cycle core with the real ONNX detector, and one system call, timed back to back
    and right after a 10 ms sleep (as the daemon runs them)."""
    from dataclasses import replace

    from bench_solver import honest_inputs

    from onboard.core.config import CycleConfig, DetectorRates
    from onboard.core.cycle import initial_state, step
    from onboard.runtime.onnx_scorer import OnnxScorer
    from onboard.runtime.resources import model_path

    scorer = OnnxScorer(model_path())
    cfg = replace(CycleConfig(), rates=DetectorRates(scorer.card.tpr, scorer.card.fpr))
    inputs = iter(honest_inputs(2 * samples))
    state = initial_state(0.0)

    def core() -> None:
        nonlocal state
        state, _ = step(state, next(inputs), cfg, scorer)

    out: dict[str, float] = {}
    for name, fn in (("core", core), ("syscall", os.getppid)):
        for label, sleep_s in (("back_to_back", 0.0), ("after_sleep", 0.01)):
            ns = []
            for _ in range(samples):
                if sleep_s:
                    time.sleep(sleep_s)
                t0 = time.perf_counter_ns()
                fn()
                ns.append(time.perf_counter_ns() - t0)
            out[f"{name}_{label}_p50_us"] = float(np.percentile(ns[50:], 50)) / 1e3
        out[f"{name}_slowdown"] = (out[f"{name}_after_sleep_p50_us"]
                                   / out[f"{name}_back_to_back_p50_us"])
    return out


WARM_US = 500
PLAIN = {"fifo": 0, "cpu": -1, "lock": False, "warm": 0}


def runs(fifo: int) -> dict[str, dict[str, Any]]:
    """The configurations measured, as ``[realtime]`` fields; the pinned one takes the last
    CPU for the loop and leaves the rest to the zenoh threads and the feeder."""
    return {"normal": PLAIN, "sched_fifo": {**PLAIN, "fifo": fifo},
            "sched_fifo_pinned": {"fifo": fifo, "cpu": max(os.sched_getaffinity(0)),
                                  "lock": True, "warm": WARM_US}}


def startup(fifo: int, starts: int = 5) -> dict[str, list[float]]:
    """``onboard run`` from process start to its first cycle (no inputs: the loop starts in
    FAULT as it would in a car), as configured by default and with the realtime options, and
    as the shipped ``configs/vehicle3.toml`` starts alone: connecting to endpoints where
    nothing answers yet (its sessions do not wait for them)."""
    import tempfile

    from onboard.core.schema import to_toml
    from onboard.runtime.daemon_config import RealtimeConfig
    from onboard.runtime.profile import loopback_config
    from onboard.runtime.resources import DEFAULT_MODEL_NAME
    from onboard.runtime.zenoh_config import free_loopback_port

    out: dict[str, list[float]] = {}
    configs = runs(fifo)
    for key, rt in (("default", configs["normal"]), ("realtime", configs["sched_fifo_pinned"])):
        out[key] = []
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(starts):
                config, stats = Path(tmp) / "d.toml", Path(tmp) / "stats.json"
                realtime = RealtimeConfig(sched_fifo_priority=rt["fifo"], cpu=rt["cpu"],
                                          lock_memory=rt["lock"], warm_us=float(rt["warm"]))
                config.write_text(to_toml(loopback_config(
                    DEFAULT_MODEL_NAME, free_loopback_port(), free_loopback_port(), realtime)))
                subprocess.run([sys.executable, "-m", "onboard", "run", "--config",
                                str(config), "--cycles", "5", "--stats-json", str(stats)],
                               check=True, capture_output=True)
                out[key].append(json.loads(stats.read_text())["first_cycle_s"])
    out["no_peer"] = []
    with tempfile.TemporaryDirectory() as tmp:
        # the shipped config as a user runs it: beside the platoon its [auth] names
        from onboard.runtime.pki import make_platoon

        root = Path(__file__).resolve().parents[1]
        (Path(tmp) / "configs").mkdir()
        shipped = Path(tmp) / "configs" / "vehicle3.toml"
        shipped.write_text((root / "configs" / "vehicle3.toml").read_text().replace(
            '"../models/', f'"{root}/models/'))
        make_platoon(Path(tmp) / "pki", (1, 2, 3))
        from onboard.runtime.secoc import write_secoc_keys

        write_secoc_keys(str(Path(tmp) / "pki" / "can-keys.toml"))
        for _ in range(starts):
            stats = Path(tmp) / "stats.json"
            subprocess.run([sys.executable, "-m", "onboard", "run", "--config", str(shipped),
                            "--cycles", "5", "--stats-json", str(stats)],
                           check=True, capture_output=True)
            out["no_peer"].append(json.loads(stats.read_text())["first_cycle_s"])
    return out


def profile(cycles: int, rt: dict[str, Any]) -> dict:
    cmd = [sys.executable, "-m", "onboard", "profile", "--cycles", str(cycles), "--json",
           "--fifo", str(rt["fifo"]), "--cpu", str(rt["cpu"]), "--warm-us", str(rt["warm"])]
    if rt["lock"]:
        cmd.append("--lock-memory")
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cycles", type=int, default=60_000)
    parser.add_argument("--fifo-priority", type=int, default=50)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("out/bench_daemon.json"))
    parser.add_argument("--startup-only", action="store_true",
                        help="measure only the start-up and merge it into --out")
    args = parser.parse_args()
    if args.startup_only:
        report = json.loads(args.out.read_text()) if args.out.exists() else {}
        report["startup"] = startup(args.fifo_priority)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(json.dumps(report["startup"]))
        return 0
    report = {"cycles": args.cycles, "warm_us": WARM_US, "stalls_before": machine_stalls(),
              "wake_penalty": wake_penalty()}
    configs = runs(args.fifo_priority)
    for key, rt in configs.items():
        print(f"bench_daemon: {key}, {args.cycles} cycles ...", file=sys.stderr, flush=True)
        report[key] = profile(args.cycles, rt)
    report["startup"] = startup(args.fifo_priority)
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
    for key, starts in report["startup"].items():
        print(f"onboard run, {key} config: first cycle {min(starts):.2f}-{max(starts):.2f} s "
              f"after start ({len(starts)} starts)")
    w = report["wake_penalty"]
    print(f"machine: the cycle core takes {w['core_back_to_back_p50_us']:.1f} us back to back, "
          f"{w['core_after_sleep_p50_us']:.1f} us after a 10 ms sleep "
          f"({w['core_slowdown']:.1f}x); a system call {w['syscall_slowdown']:.1f}x")
    for key in configs:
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
