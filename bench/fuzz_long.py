"""The fuzzers' long-run mode: a million hostile CAN frames and a million hostile beacons
through vehicle 3's daemon core (tests/support/fuzz_rig.py), every class, seeded.

    python bench/fuzz_long.py [--frames 1000000] [--beacons 1000000] [--seed 0] [--json]

Reports the rejects counted by reason against the reasons the inputs had to get, any input
that reached the state the mode frame is built from, any mode frame outside the DBC, and
the cost per cycle (20 hostile frames and 20 hostile beacons beside the genuine inputs);
cycles over 10 ms are timed again to tell the input from a host stall. Exit status 1 if any
property failed."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the fuzz rig lives with the tests
from tests.support.fuzz_rig import FuzzReport, run_fuzz


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=1_000_000)
    p.add_argument("--beacons", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    t0 = time.monotonic()

    def progress(r: FuzzReport) -> None:
        print(f"  {r.cycles} cycles, {r.frames} frames, {r.beacons} beacons, "
              f"{time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)

    report = run_fuzz(args.seed, args.frames, args.beacons, progress=progress)
    us = np.asarray(report.cycle_s) * 1e6
    out = {"seed": args.seed, "cycles": report.cycles, "hostile_frames": report.frames,
           "hostile_beacons": report.beacons, "crashes": 0,
           "rejects_expected": dict(sorted(report.expected.items())),
           "rejects_counted": dict(sorted(report.counted.items())),
           "mismatched": report.mismatched, "invalid_input_in_state": len(report.bad_state),
           "mode_frames_outside_dbc": len(report.bad_frames),
           "cycle_us": {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
                        "p9999": float(np.percentile(us, 99.99)), "max": float(us.max())},
           "over_10ms_because_of_input": report.over_budget_input,
           "over_10ms_host_stall": report.over_budget_stall,
           "wall_s": round(time.monotonic() - t0, 1)}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{out['cycles']} cycles: {out['hostile_frames']} hostile frames, "
              f"{out['hostile_beacons']} hostile beacons, {out['wall_s']} s")
        print(f"{'reason':26s} {'must':>9s} {'counted':>9s}")
        for k in sorted(set(report.expected) | set(report.counted)):
            print(f"{k:26s} {report.expected[k]:9d} {report.counted[k]:9d}")
        c = out["cycle_us"]
        print(f"cycle p50 {c['p50']:.0f} us, p99 {c['p99']:.0f} us, p99.99 {c['p9999']:.0f} us, "
              f"max {c['max']:.0f} us; over 10 ms: {out['over_10ms_because_of_input']} "
              f"because of the input, {out['over_10ms_host_stall']} host stalls")
        print(f"invalid input in state: {out['invalid_input_in_state']}, mode frames outside "
              f"the DBC: {out['mode_frames_outside_dbc']}, crashes: 0")
    return 0 if report.ok() else 1


if __name__ == "__main__":
    sys.exit(main())
