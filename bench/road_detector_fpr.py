"""How often each shipped detector reports where nothing is wrong, on the road: the first
figure a detector retrained or re-thresholded for the road must move.

    python bench/road_detector_fpr.py [--seeds 3] [--workers 2] [--out FILE.json] [--road]
    python bench/road_detector_fpr.py --table FILE.json

For each detector (the ONNX models and the core's checks) in the ``road`` world (four
trucks, production sensors) and S3 with the paper's cars on production sensors (``--guard
road``), on Plexe's three radios, without attack and with the defender ``none`` (the
target's detector scores every cycle it can, nobody acts on it: what ``platoon-sim
detector characterise`` measures): the false-alarm rate per scored cycle, the runs with
any, and the paper's world's own rate beside it (S1, the ideal radio and the paper's
sensors) for reference. Prints a markdown table. ``--road``: the detectors for the road
(``<name>_road``, platoon-sim detector build-road) beside the paper's; their seeds (0 up) are
none of the runs they were trained, calibrated or tested on (10,000 up).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from sim_harness.plan.params import coerce, plan
from sim_harness.virtual.world import run

DETECTORS = ("residual_cusum", "residual_cusum_all", "paper_dnn", "paper_dnn_cacc", "legacy",
             "catch")
# each retrained or re-thresholded on the road's runs (platoon-sim detector build-road)
ROAD_DETECTORS = tuple(f"{name}_road" for name in DETECTORS)
WORLDS: dict[str, tuple[str, dict[str, Any]]] = {
    "paper's world (S1)": ("S1", {}),
    "road (trucks)": ("road", {}),
    "S3 production": ("S3", {"sensors.profile": "production", "guard.profile": "road"}),
}
CHANNELS = ("plexe", "lossy", "bursty")


def one(task: tuple[str, str, dict[str, Any], str, int]) -> dict[str, Any]:
    detector, scenario, overrides, channel, seed = task
    params = {name: coerce(name, value) for name, value in
              {**overrides, "channel.profile": channel, "attack.kind": "none",
               "detector.model": detector}.items()}
    p = plan(scenario, "none", params, seed)
    r = run(p.scenario.world, p.scenario.attack, p.defence, seed)
    counts = r.detection_counts
    return {"fp": counts.get("fp", 0), "tn": counts.get("tn", 0)}


def render(table: dict[str, dict[str, Any]]) -> str:
    """Markdown: a row per detector, a column per world and radio; each cell the false
    alarms per scored cycle and the runs with any."""
    columns = list(next(iter(table.values())))
    lines = ["| detector | " + " | ".join(c.replace(" | ", ", ") for c in columns) + " |",
             "|---|" + "---|" * len(columns)]
    for detector, cells in table.items():
        out = []
        for column in columns:
            c = cells[column]
            rate = c["fp"] / c["cycles"] if c["cycles"] else float("nan")
            out.append(f"{100 * rate:.2f} % ({c['runs_with_fp']}/{c['runs']})")
        lines.append(f"| {detector} | " + " | ".join(out) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--table", type=Path, metavar="JSON", help="print the table of an earlier "
                    "--out and stop")
    ap.add_argument("--road", action="store_true", help="the detectors for the road too")
    args = ap.parse_args()
    if args.table is not None:
        print(render(json.loads(args.table.read_text())["table"]))
        return 0
    tasks = []
    for detector in DETECTORS + (ROAD_DETECTORS if args.road else ()):
        for scenario, overrides in WORLDS.values():
            channels = ("ideal",) if scenario == "S1" else CHANNELS
            tasks += [(detector, scenario, overrides, ch, seed) for ch in channels
                      for seed in range(args.seeds)]
    t0 = time.monotonic()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(one, tasks, chunksize=1))
    print(f"{len(tasks)} runs in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    names = {scenario: world for world, (scenario, _) in WORLDS.items()}
    table: dict[str, dict[str, Any]] = {}
    for (detector, scenario, _, ch, _), row in zip(tasks, rows, strict=True):
        cell = table.setdefault(detector, {}).setdefault(f"{names[scenario]} | {ch}",
                                                         {"fp": 0, "cycles": 0, "runs": 0,
                                                          "runs_with_fp": 0})
        cell["fp"] += row["fp"]
        cell["cycles"] += row["fp"] + row["tn"]
        cell["runs"] += 1
        cell["runs_with_fp"] += row["fp"] > 0
    print(render(table))
    if args.out is not None:
        args.out.write_text(json.dumps({"seeds": args.seeds, "table": table}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
