"""The road's goals (the guard on a lossy radio with real sensors), measured in virtual time:
the ``road`` scenario (trucks) and S1/S3 on ``production`` sensors with ``--guard road`` (the
paper's car at its 2 m gap), each on the ``plexe``, ``lossy`` and ``bursty`` radios.

    python bench/road_goals.py [--seeds 20] [--attack-seeds 5] [--workers 2]
                               [--detector stochastic] [--out docs/road_goals.json]

Without attack (the game defender, alpha_m 30, ``--detector``, seeds 0..N-1): collisions,
the target's time out of CACC by cause (``loss``: no fresh beacon, the fail-safe; ``hold``:
the return hold after a fallback, RETURN_HOLD; ``guard``: the policy's choice or its
dwell; ``fault``), and the most mode switches of any follower in a run. Under every attack
of the catalog (the game defender and ``--detector``, seeds 0..M-1): collisions and the
least gap of every pair (the matrix's cells). Prints markdown tables (docs/results.md,
"On the road: the guard").
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from onboard.core.messages import Mode, Reason
from sim_harness.experiments.matrix import MatrixSpec, run_matrix
from sim_harness.plan.params import coerce, plan
from sim_harness.virtual.world import run

WORLDS: dict[str, tuple[str, dict[str, Any]]] = {
    "road (trucks)": ("road", {}),
    "S1 production": ("S1", {"sensors.profile": "production", "guard.profile": "road"}),
    "S3 production": ("S3", {"sensors.profile": "production", "guard.profile": "road"}),
}
CHANNELS = ("plexe", "lossy", "bursty")
LOSS, HOLD, GUARD = int(Reason.BEACON_LOSS), int(Reason.RETURN_HOLD), \
    int(Reason.POLICY | Reason.DWELL)


def benign(task: tuple[str, dict[str, Any], str, int, str]) -> dict[str, Any]:
    """One run without attack, reduced to its goals' figures."""
    scenario, overrides, channel, seed, detector = task
    params = {name: coerce(name, value) for name, value in
              {**overrides, "channel.profile": channel, "attack.kind": "none",
               "detector.model": detector}.items()}
    p = plan(scenario, "game_am30", params, seed)
    r = run(p.scenario.world, p.scenario.attack, p.defence, seed, record=True)
    trace = r.trace
    assert trace is not None
    out_of_cacc = np.asarray(trace.target_mode) != int(Mode.CACC)
    reason = np.asarray(trace.reason, dtype=np.int64)
    n = len(reason)
    loss = out_of_cacc & ((reason & LOSS) != 0)
    hold = out_of_cacc & ~loss & ((reason & HOLD) != 0)
    guard = out_of_cacc & ~loss & ~hold & ((reason & GUARD) != 0)
    return {"collided": r.collided, "min_gap_m": r.min_gap_m,
            "loss": float(loss.sum()) / n, "hold": float(hold.sum()) / n,
            "guard": float(guard.sum()) / n, "out": float(out_of_cacc.sum()) / n,
            "max_switches": max(r.mode_switches_by_vehicle.values())}


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def stats(key: str) -> dict[str, float]:
        values = [row[key] for row in rows]
        return {"mean": round(statistics.fmean(values), 5), "max": round(max(values), 5)}

    return {"runs": len(rows), "collided": sum(row["collided"] for row in rows),
            "min_gap_m": round(min(row["min_gap_m"] for row in rows), 3),
            "loss": stats("loss"), "hold": stats("hold"), "guard": stats("guard"),
            "max_switches": max(row["max_switches"] for row in rows),
            "runs_over_5_switches": sum(row["max_switches"] > 5 for row in rows),
            "runs_guard_over_0.1%": sum(row["guard"] > 0.001 for row in rows),
            "runs_guard_or_hold_over_0.1%": sum(row["guard"] + row["hold"] > 0.001
                                                for row in rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--attack-seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--detector", default="stochastic")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    out: dict[str, Any] = {"seeds": args.seeds, "attack_seeds": args.attack_seeds,
                           "detector": args.detector, "benign": {}, "attacks": {}}
    t0 = time.monotonic()
    tasks = [(sc, ov, ch, seed, args.detector) for sc, ov in WORLDS.values()
             for ch in CHANNELS for seed in range(args.seeds)]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(benign, tasks, chunksize=2))
    grouped: dict[str, list[dict[str, Any]]] = {}
    names = {sc_ov[0]: w for w, sc_ov in WORLDS.items()}
    for (sc, _, ch, _, _), row in zip(tasks, rows, strict=True):
        grouped.setdefault(f"{names[sc]} | {ch}", []).append(row)
    out["benign"] = {key: summarise(rs) for key, rs in grouped.items()}
    print(f"benign: {len(tasks)} runs in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    print("| world | radio | collided | min gap m | loss % (max) | hold % (max) | "
          "guard % (max) | most switches | runs > 5 switches |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key, c in out["benign"].items():
        world, ch = key.split(" | ")
        print(f"| {world} | {ch} | {c['collided']}/{c['runs']} | {c['min_gap_m']:.2f} | "
              f"{100 * c['loss']['mean']:.3f} ({100 * c['loss']['max']:.3f}) | "
              f"{100 * c['hold']['mean']:.3f} ({100 * c['hold']['max']:.3f}) | "
              f"{100 * c['guard']['mean']:.3f} ({100 * c['guard']['max']:.3f}) | "
              f"{c['max_switches']} | {c['runs_over_5_switches']} |")
    if args.attack_seeds:
        t1 = time.monotonic()
        model = None if args.detector == "stochastic" else args.detector
        print()
        print("| world | radio | attacks with a collision | collided runs | least gap m "
              "(attack) | BoilingFrog least gap m |")
        print("|---|---|---|---|---|---|")
        for world, (sc, ov) in WORLDS.items():
            for ch in CHANNELS:
                spec = MatrixSpec(sc, defenders=("game_am30",), seeds=args.attack_seeds,
                                  detector_model=model,
                                  overrides={**ov, "channel.profile": ch})
                matrix = run_matrix(spec, lambda _: None, args.workers)
                cells = {a: by["game_am30"] for a, by in matrix.items() if a != "none"}
                out["attacks"][f"{world} | {ch}"] = {
                    a: {"collided": c["collided"], "runs": c["runs"],
                        "min_gap_m": c["min_gap_m"]} for a, c in cells.items()}
                hit = sorted(a for a, c in cells.items() if c["collided"])
                worst = min(cells, key=lambda a: cells[a]["min_gap_m"])
                print(f"| {world} | {ch} | {', '.join(hit) or '-'} | "
                      f"{sum(c['collided'] for c in cells.values())}/"
                      f"{sum(c['runs'] for c in cells.values())} | "
                      f"{cells[worst]['min_gap_m']:.2f} ({worst}) | "
                      f"{cells['BoilingFrog']['min_gap_m']:.2f} |", flush=True)
        print(f"attacks: {time.monotonic() - t1:.0f} s", file=sys.stderr)
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
